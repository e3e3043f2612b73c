"""Moved to :mod:`formation_ros.nodes.trajectory` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.nodes import trajectory as _moved

if __name__ == '__main__':
    sys.exit(_moved.main())
sys.modules[__name__] = _moved
