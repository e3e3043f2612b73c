"""A recorder run on one simulated host (``ip netns exec <ns> python _mh_observer.py OUT``).

Records, with this host's receive time (CLOCK_MONOTONIC, which every namespace shares
with the test), each robot's commands, own |x~|, status and true (simulated mocap)
position (with its stamp) as they reach this host, and the robot nodes' newest
/diagnostics; writes them as JSON to OUT on SIGINT/SIGTERM. Prints ``ready`` once it
spins.
"""
from __future__ import annotations

import json
import signal
import sys
import time

import rclpy
from rclpy.experimental import EventsExecutor
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseStamped, Twist, Vector3Stamped

from formation_ros.contract import DEFAULT_ROBOTS, mocap_topic
from formation_ros.contract import RELIABLE_QOS, SENSOR_QOS


def main(out: str) -> None:
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node('mh_observer', start_parameter_services=False)
    rec = {'cmd': {}, 'status': {}, 'pos': {}, 'err': {}}
    diag = rec['diag'] = {}       # node name -> its newest /diagnostics values
    for r in DEFAULT_ROBOTS:
        for key in rec:
            rec[key][r] = []
        node.create_subscription(Twist, f'/{r}/cmd_vel', lambda m, r=r: rec['cmd'][r].append(
            (time.monotonic(), m.linear.x, m.angular.z)), RELIABLE_QOS)
        node.create_subscription(DiagnosticStatus, f'/{r}/status',
                                 lambda m, r=r: rec['status'][r].append(
                                     (time.monotonic(), ord(m.level) if isinstance(m.level, bytes)
                                      else int(m.level), m.message)), RELIABLE_QOS)
        node.create_subscription(Vector3Stamped, f'/{r}/tracking_error',
                                 lambda m, r=r: rec['err'][r].append((time.monotonic(),
                                                                      m.vector.z)), RELIABLE_QOS)
        node.create_subscription(PoseStamped, mocap_topic(r), lambda m, r=r: rec['pos'][r].append(
            (time.monotonic(), m.pose.position.x, m.pose.position.y,
             m.header.stamp.sec + m.header.stamp.nanosec * 1e-9)), SENSOR_QOS)

    least = rec['least_age'] = {}  # node name -> its smallest own_pose.stamp_age reported

    def on_diag(m):
        for st in m.status:
            name = st.name.lstrip('/')
            diag[name] = {kv.key: kv.value for kv in st.values}
            age = diag[name].get('own_pose.stamp_age')
            if age is not None and age != 'nan':
                least[name] = min(least.get(name, float('inf')), float(age))

    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, RELIABLE_QOS)
    # the EventsExecutor: receive times are what the tests check, at ~600 messages a second
    ex = EventsExecutor()
    ex.add_node(node)
    print('ready', flush=True)
    while not stop:
        ex.spin_once(timeout_sec=0.05)
    with open(out, 'w') as f:
        json.dump(rec, f)
    node.destroy_node()
    rclpy.try_shutdown()


if __name__ == '__main__':
    main(sys.argv[1])
