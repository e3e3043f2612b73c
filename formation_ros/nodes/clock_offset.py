"""Moved to :mod:`formation_ros.nodes.robot.clock_offset` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.nodes.robot import clock_offset as _moved

sys.modules[__name__] = _moved
