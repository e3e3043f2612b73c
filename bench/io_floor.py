"""The follower I/O floor: per robot exactly the DDS traffic a robot node of ``robot_host``
has (``host --lean`` settings), with no computation: what the method's inputs and outputs
alone cost a Python/rclpy process.

    python bench/io_floor.py --role robots|sims --n N (--t0 EPOCH --t1 EPOCH | --go FILE)
        --out FILE.json

``robots``: one node; per robot j the entities of a hosted RobotNode (nodes/robot/wiring.py,
StepOutputs, EstopRelay), on the contract's topic names and QoS, every message serialized
(``raw=True`` in, ``publish(bytes)`` out):

- in: the own mocap pose (50 Hz), the reference (10 Hz, shared), the e-stop command and
  state (silent); a follower also the predecessor's mocap pose (50 Hz), its delay chain
  ``JointState`` (50 Hz, from the same process) and its status (1 Hz, latched);
- out: on each own pose the ``Twist`` command, then the delay chain ``JointState`` (bytes
  from ``nodes.cdr``'s writer); every second the latched status and ``/diagnostics``;
  the estimated/desired pose and tracking-error publishers exist (nobody subscribes, so the
  nodes do not publish them either);
- one shared control-rate timer (empty), as ``robot_host``'s SharedTicks.

``--shared``: a follower without the predecessor's pose and delay subscriptions (what
handing them over inside the process, not through DDS, would leave).

Callbacks other than the own pose do nothing. ``sims``: per robot a reliable mocap
``PoseStamped`` publisher (as ``khepera_sim``), all published in one burst every 20 ms,
stamped with the system time; a ``Twist`` subscription; ``/diagnostics`` at 1 Hz; and
the reference ``MultiDOFJointTrajectory`` at 10 Hz (as the trajectory node). Lateness and
the output file as ``floor_relay.py``.
"""
from __future__ import annotations

import argparse
import struct
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Transform, Twist, Vector3Stamped
from rclpy.experimental import EventsExecutor
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint

from formation_ros import contract
from formation_ros.nodes.cdr import DelayWriter, TwistWriter
from floor_relay import PERIOD, finish, wait_for_go, window_result  # noqa: I100 - bench/, beside this

REF_PERIOD = 0.1
_STAMP = struct.Struct('<iI')      # after the 4-byte CDR encapsulation header


def name_of(j: int) -> str:
    return f'khepera{j}'


def status_bytes(j: int) -> bytes:
    """A running robot's latched status, the size the nodes' is."""
    return serialize_message(DiagnosticStatus(
        level=DiagnosticStatus.OK, name=f'/{contract.robot_node_name(j)}', message='running',
        hardware_id=name_of(j), values=[KeyValue(key='estop', value='released'),
                                        KeyValue(key='estop_generation', value='0')]))


def diag_bytes(name: str, entries: int) -> bytes:
    st = DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message='running',
                          values=[KeyValue(key=f'key_{k}', value='0.000')
                                  for k in range(entries)])
    return serialize_message(DiagnosticArray(status=[st]))


def robots_role(node, n: int, lat: list, shared: bool = False) -> list:
    topic, q = contract.robot_topic, contract
    keep = []
    tw = TwistWriter(False, 'base_link').encode(0, 0, 0.0, 0.0)
    delay_enc = DelayWriter().encode
    now = time.time

    def noop(_raw) -> None:
        return None

    status_pubs = []
    for j in range(n):
        name = name_of(j)
        cmd = node.create_publisher(Twist, topic(contract.CMD_VEL_TOPIC, name), q.RELIABLE_QOS)
        delay = node.create_publisher(JointState, topic(contract.DELAY_TOPIC, name),
                                      q.RELIABLE_QOS)
        for t, typ in ((contract.ESTIMATED_POSE_TOPIC, PoseStamped),
                       (contract.DESIRED_POSE_TOPIC, PoseStamped),
                       (contract.TRACKING_ERROR_TOPIC, Vector3Stamped)):
            keep.append(node.create_publisher(typ, topic(t, name), q.RELIABLE_QOS))
        st = node.create_publisher(DiagnosticStatus, topic(contract.STATUS_TOPIC, name),
                                   q.LATCHED_QOS)
        dg = node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, q.RELIABLE_QOS)
        status_pubs.append((st, status_bytes(j), dg, diag_bytes(f'/{name}', 40)))
        st.publish(status_pubs[-1][1])

        def own(b: bytes, cmd=cmd, delay=delay) -> None:
            s, ns = _STAMP.unpack_from(b, 4)
            cmd.publish(tw)
            delay.publish(delay_enc(s, ns, 0.0, 0.0, 0.0, 0.0))
            st = s + ns * 1e-9
            lat.append((st, now() - st))
        keep.append(node.create_subscription(PoseStamped, contract.mocap_topic(name), own,
                                             q.SENSOR_QOS, raw=True))
        keep.append(node.create_subscription(MultiDOFJointTrajectory, contract.REFERENCE_TOPIC,
                                             noop, q.REFERENCE_QOS, raw=True))
        keep.append(node.create_subscription(DiagnosticStatus, contract.ESTOP_STATE_TOPIC, noop,
                                             q.LATCHED_SUB_QOS, raw=True))
        keep.append(node.create_subscription(Bool, contract.ESTOP_TOPIC, noop,
                                             q.RELIABLE_QOS, raw=True))
        if j > 0 and not shared:
            pred = name_of(j - 1)
            keep.append(node.create_subscription(PoseStamped, contract.mocap_topic(pred), noop,
                                                 q.SENSOR_QOS, raw=True))
            keep.append(node.create_subscription(JointState, topic(contract.DELAY_TOPIC, pred),
                                                 noop, q.RELIABLE_QOS, raw=True))
        if j > 0:
            pred = name_of(j - 1)
            keep.append(node.create_subscription(DiagnosticStatus,
                                                 topic(contract.STATUS_TOPIC, pred), noop,
                                                 q.RELIABLE_QOS, raw=True))

    def every_second() -> None:
        for st, sb, dg, db in status_pubs:
            st.publish(sb)
            dg.publish(db)
    keep.append(node.create_timer(1.0, every_second))
    keep.append(node.create_timer(PERIOD, lambda: None))      # the shared control tick
    return keep


def sims_role(node, n: int) -> list:
    q = contract
    keep = []
    pubs = [node.create_publisher(PoseStamped, contract.mocap_topic(name_of(j)), q.RELIABLE_QOS)
            for j in range(n)]
    keep += [node.create_subscription(Twist, contract.robot_topic(contract.CMD_VEL_TOPIC,
                                                                  name_of(j)),
                                      lambda b: None, q.RELIABLE_QOS, raw=True)
             for j in range(n)]
    diag = [node.create_publisher(DiagnosticArray, contract.DIAGNOSTICS_TOPIC, q.RELIABLE_QOS)
            for _ in range(n + 1)]
    diag_b = diag_bytes('/khepera_sim', 12)
    ref_pub = node.create_publisher(MultiDOFJointTrajectory, contract.REFERENCE_TOPIC,
                                    q.REFERENCE_QOS)
    ref = MultiDOFJointTrajectory()
    ref.header.frame_id = 'world'
    ref.joint_names = [contract.robot_node_name(0)]
    pt = MultiDOFJointTrajectoryPoint(transforms=[Transform()], velocities=[Twist()],
                                      accelerations=[Twist()])
    ref.points = [pt]
    msg = PoseStamped()
    msg.header.frame_id = 'world'
    now = time.time

    def stamp(m) -> None:
        t = now()
        m.header.stamp.sec = int(t)
        m.header.stamp.nanosec = int((t - int(t)) * 1e9)

    def burst() -> None:
        stamp(msg)
        out = serialize_message(msg)
        for p in pubs:
            p.publish(out)

    def reference() -> None:
        stamp(ref)
        ref_pub.publish(serialize_message(ref))
    keep.append(node.create_timer(PERIOD, burst))
    keep.append(node.create_timer(REF_PERIOD, reference))
    keep.append(node.create_timer(1.0, lambda: [d.publish(diag_b) for d in diag]))
    return keep


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument('--role', choices=('robots', 'sims'), required=True)
    ap.add_argument('--n', type=int, required=True)
    ap.add_argument('--t0', type=float, default=None)
    ap.add_argument('--t1', type=float, default=None)
    ap.add_argument('--go', default=None, help="file that will hold 't0 t1' (epoch seconds)")
    ap.add_argument('--linger', type=float, default=2.0, help='seconds to serve after t1')
    ap.add_argument('--out', required=True)
    ap.add_argument('--shared', action='store_true', help='robots: no subscription to the '
                    "predecessor's pose and delay (as if the host handed them over in-process)")
    a = ap.parse_args()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'io_floor_{a.role}', start_parameter_services=False,
                             enable_rosout=False)
    ex = EventsExecutor()
    ex.add_node(node)
    lat: list = []
    keep = (robots_role(node, a.n, lat, a.shared) if a.role == 'robots'
            else sims_role(node, a.n))
    print(f'floor: io {a.role} n={a.n} up ({len(keep)} entities kept)', flush=True)
    wait_for_go(ex, a)
    now = time.time
    while now() < a.t1 + a.linger:
        ex.spin_once(timeout_sec=0.05)
    res = {'role': a.role, 'n': a.n}
    if a.role == 'robots':
        res.update(window_result(lat, a.n, a.t0, a.t1))
    return finish(ex, node, a.out, res)


if __name__ == '__main__':
    raise SystemExit(main())
