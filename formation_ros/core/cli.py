"""Moved to :mod:`formation_ros.sim.cli` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.sim import cli as _moved

sys.modules[__name__] = _moved
