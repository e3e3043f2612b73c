"""Moved to :mod:`formation_ros.convoy.plan` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.convoy import plan as _moved

sys.modules[__name__] = _moved
