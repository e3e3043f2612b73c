"""Moved to :mod:`formation_ros.nodes.robot.node` (this alias goes with the redesign's last commit)."""
import sys

from formation_ros.nodes.robot import node as _moved

if __name__ == '__main__':
    sys.exit(_moved.main())
sys.modules[__name__] = _moved
