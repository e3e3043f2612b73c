"""Moved to :mod:`formation_ros.nodes.robot.source_watch` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.nodes.robot import source_watch as _moved

sys.modules[__name__] = _moved
