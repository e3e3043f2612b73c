"""Moved to :mod:`formation_ros.contract` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros import contract as _moved

sys.modules[__name__] = _moved
