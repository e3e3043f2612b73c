"""Moved to :mod:`formation_ros.analysis.series` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.analysis import series as _moved

sys.modules[__name__] = _moved
