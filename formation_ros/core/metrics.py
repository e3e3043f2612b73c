"""Moved to :mod:`formation_ros.analysis.metrics` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.analysis import metrics as _moved

sys.modules[__name__] = _moved
