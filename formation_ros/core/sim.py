"""Moved to :mod:`formation_ros.sim.single` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.sim import single as _moved

sys.modules[__name__] = _moved
