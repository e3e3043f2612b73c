"""Moved to :mod:`formation_ros.convoy.cli` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.convoy import cli as _moved

if __name__ == '__main__':      # python -m formation_ros.tools.convoy
    sys.exit(_moved.main())
sys.modules[__name__] = _moved
