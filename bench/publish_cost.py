"""Per-call cost of ``Publisher.publish``: a typed ``Twist`` against its serialized bytes
(``nodes.cdr.TwistWriter``), with no subscriber or with one in another process.

    python bench/publish_cost.py pub 0                 # no subscriber
    python bench/publish_cost.py sub 60 & python bench/publish_cost.py pub 1

``sub S``: a reliable ``Twist`` subscriber for S seconds; ``pub K``: wait for K
subscribers, then 20 interleaved blocks of 500 publishes of each kind, paced (2 ms sleep
every 10) so that the reliable writer never backs up; prints the median of the block
medians [µs]. Figures in BENCHMARKS.md (robot_host py-spy section).
"""
import statistics
import sys
import time

import rclpy
from geometry_msgs.msg import Twist
from formation_ros import contract
from formation_ros.nodes.cdr import TwistWriter

rclpy.init()
node = rclpy.create_node(f'pubbench_{sys.argv[1]}')
if sys.argv[1] == 'sub':
    got = [0]
    node.create_subscription(Twist, '/pubbench/cmd', lambda m: got.__setitem__(0, got[0] + 1),
                             contract.RELIABLE_QOS)
    end = time.time() + float(sys.argv[2])
    while time.time() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    print('sub got', got[0])
    sys.exit(0)
pub = node.create_publisher(Twist, '/pubbench/cmd', contract.RELIABLE_QOS)
want = int(sys.argv[2])
end = time.time() + 20
while pub.get_subscription_count() < want and time.time() < end:
    time.sleep(0.05)
time.sleep(1.0)
enc = TwistWriter().encode
msg = Twist()
res = {'typed': [], 'raw': []}
for block in range(20):
    for kind in ('typed', 'raw'):
        t = []
        for k in range(500):
            x = k * 1e-3
            t0 = time.perf_counter_ns()
            if kind == 'typed':
                msg.linear.x = x
                msg.angular.z = -x
                pub.publish(msg)
            else:
                pub.publish(enc(0, 0, x, -x))
            t.append(time.perf_counter_ns() - t0)
            if k % 10 == 9:
                time.sleep(0.002)      # paced, as a control loop: no backlog on reliable
        res[kind].append(statistics.median(t) / 1000)
print(f'subscribers {pub.get_subscription_count()}: median of block medians: typed '
      f'{statistics.median(res["typed"]):.1f} us, raw {statistics.median(res["raw"]):.1f} us')
