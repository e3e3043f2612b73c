"""``estop``: engage (or ``--release``) the convoy e-stop and wait until every robot says so.

Publishes the command on the latched e-stop state topic (``/formation/estop_state``, see
:mod:`formation_ros.nodes.estop`), so every node gets it, however late it matches, and
passes it on; then waits until each robot of the convoy reports the state in its
``/<robot>/status``. Exit 0 when all did; 1 naming the robots that did not, once no further
robot has acknowledged for ``--timeout`` s (a deadline that extends while robots answer:
a new process first has to discover each robot, which takes seconds on a loaded
machine); 2 for bad arguments.

The robots: ``--robots a b c`` (or ``a,b,c``), else ``--ros-args -p robots:=[a,b,c]``,
else the contract's default (``formation_ros.contract.DEFAULT_ROBOTS``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from formation_ros.contract import DEFAULT_ROBOTS, ESTOP_STATE_TOPIC

EXIT_OK = 0
EXIT_MISSING = 1
EXIT_USAGE = 2


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros = argv[:i], argv[i:]
    else:
        ros = []
    ap = argparse.ArgumentParser(prog='estop', description=__doc__.split('\n\n')[0].replace('``', ''))
    ap.add_argument('--release', action='store_true', help='release the e-stop')
    ap.add_argument('--robots', nargs='+', default=None,
                    help="the convoy's robots (default: -p robots:=[...] or "
                         + ','.join(DEFAULT_ROBOTS) + ')')
    ap.add_argument('--timeout', type=float, default=5.0,
                    help='give up when no further robot has acknowledged for this many '
                         'seconds (default 5)')
    ap.add_argument('--state-topic', default=ESTOP_STATE_TOPIC, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.robots is not None:
        a.robots = [r for item in a.robots for r in item.split(',') if r]
    if a.timeout <= 0:
        ap.error('--timeout must be > 0')
    return a, ros


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        a, ros = parse_args(argv)
    except SystemExit as e:
        return EXIT_OK if e.code == 0 else EXIT_USAGE
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from formation_ros.nodes.params import name_list
    from formation_ros.nodes.estop import EstopCommander, wait_text

    try:
        rclpy.init(args=['estop'] + ros, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:   # noqa: BLE001 - bad --ros-args: rcl says why
        print(f'estop: cannot start: {e}'.splitlines()[0], file=sys.stderr)
        return EXIT_USAGE
    node = rclpy.create_node(f'estop_{os.getpid()}', start_parameter_services=False)
    try:
        robots = a.robots or node.declare_parameter('robots', list(DEFAULT_ROBOTS)).value
        try:
            robots = name_list(robots)
        except ValueError as e:
            print(f'estop: robots: {e}', file=sys.stderr)
            return EXIT_USAGE
        cmdr = EstopCommander(node, robots, a.state_topic)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        cmd = cmdr.send(not a.release)
        missing = cmdr.missing(cmd)
        deadline = time.monotonic() + a.timeout
        while missing and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
            now_missing = cmdr.missing(cmd)
            if len(now_missing) < len(missing):
                deadline = time.monotonic() + a.timeout     # progress: wait on
            missing = now_missing
        text = wait_text(cmd.engaged, missing, a.timeout)
        print(text, file=sys.stderr if missing else sys.stdout)
        return EXIT_MISSING if missing else EXIT_OK
    except KeyboardInterrupt:
        return EXIT_MISSING
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
