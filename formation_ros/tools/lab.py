"""Moved to :mod:`formation_ros.convoy.lab` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.convoy import lab as _moved

sys.modules[__name__] = _moved
