"""Moved to :mod:`formation_ros.nodes.robot.turn_rate` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.nodes.robot import turn_rate as _moved

sys.modules[__name__] = _moved
