"""Test fixture: bags made the way other labs' tools do, with rosbags' own writers.

No rclpy. Messages are rosbags message objects built from a typestore, so the bytes in
these bags are what rosbags (and therefore ROS) serializes, not something of our own.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from formation_ros.contract import ODOMETRY, POSE_2D, POSE_STAMPED, TWIST


def ros2_store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def ros1_store() -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def _time(ts: Any, t_ns: int) -> Any:
    return ts.types['builtin_interfaces/msg/Time'](sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def _header(ts: Any, t_ns: int, frame: str) -> Any:
    H = ts.types['std_msgs/msg/Header']
    if 'seq' in H.__dataclass_fields__:  # ROS 1
        return H(seq=0, stamp=_time(ts, t_ns), frame_id=frame)
    return H(stamp=_time(ts, t_ns), frame_id=frame)


def _pose(ts: Any, x: float, y: float, yaw: float, z: float = 0.0) -> Any:
    T = ts.types
    q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))
    return T['geometry_msgs/msg/Pose'](position=T['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=float(z)), orientation=q)


def pose_stamped(ts: Any, t_ns: int, x: float, y: float, yaw: float, frame: str = 'world') -> Any:
    return ts.types[POSE_STAMPED](header=_header(ts, t_ns, frame), pose=_pose(ts, x, y, yaw))


def pose_2d(ts: Any, x: float, y: float, theta: float) -> Any:
    return ts.types[POSE_2D](x=float(x), y=float(y), theta=float(theta))


def _vec3(ts: Any, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return ts.types['geometry_msgs/msg/Vector3'](x=float(x), y=float(y), z=float(z))


def twist(ts: Any, nu: float, omega: float) -> Any:
    return ts.types[TWIST](linear=_vec3(ts, nu), angular=_vec3(ts, 0.0, 0.0, omega))


def odometry(ts: Any, t_ns: int, x: float, y: float, yaw: float, nu: float, omega: float,
             frame: str = 'odom', child: str = 'base_link') -> Any:
    T = ts.types
    cov = np.zeros(36, dtype=np.float64)
    return T[ODOMETRY](
        header=_header(ts, t_ns, frame), child_frame_id=child,
        pose=T['geometry_msgs/msg/PoseWithCovariance'](pose=_pose(ts, x, y, yaw), covariance=cov),
        twist=T['geometry_msgs/msg/TwistWithCovariance'](twist=twist(ts, nu, omega), covariance=cov.copy()),
    )


def bursty_times(n: int, rng: np.random.Generator, *, t0: float = 0.0, burst_fraction: float = 0.65,
                 max_gap: float = 1.0) -> np.ndarray:
    """Receive times like real OptiTrack logs: most samples < 1 ms apart, gaps up to ``max_gap`` s.

    ``burst_fraction`` of the steps are in (0.05, 0.95) ms; most others 5–50 ms; one step
    in 25 is a long gap in (0.1 s, max_gap), and the largest gap is exactly ``max_gap``.
    """
    kind = rng.random(n - 1)
    dt = np.where(kind < burst_fraction, rng.uniform(0.05e-3, 0.95e-3, n - 1), rng.uniform(5e-3, 50e-3, n - 1))
    long = kind > 1.0 - (1.0 - burst_fraction) * 0.12
    dt[long] = rng.uniform(0.1, max_gap, int(long.sum()))
    if n > 2:
        dt[int(np.argmax(dt))] = max_gap
    return t0 + np.concatenate([[0.0], np.cumsum(dt)])


def write_ros1_bag(path: str | Path, topics: dict[str, str],
                   messages: Iterable[tuple[str, int, Any]]) -> Path:
    """A ROS 1 ``.bag`` via ``rosbags.rosbag1.Writer``; messages are (topic, t_ns, ROS 1 object)."""
    from rosbags.rosbag1 import Writer

    ts = ros1_store()
    path = Path(path)
    with Writer(path) as w:
        conns = {name: w.add_connection(name, typ, typestore=ts) for name, typ in topics.items()}
        for topic, t_ns, msg in messages:
            w.write(conns[topic], int(t_ns), ts.serialize_ros1(msg, topics[topic]))
    return path


def write_rosbag2(path: str | Path, topics: dict[str, str], messages: Iterable[tuple[str, int, Any]],
                  *, storage: str = 'sqlite3') -> Path:
    """A rosbag2 folder via ``rosbags.rosbag2.Writer`` (``storage`` 'sqlite3' or 'mcap')."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = ros2_store()
    plugin = {'sqlite3': StoragePlugin.SQLITE3, 'mcap': StoragePlugin.MCAP}[storage]
    path = Path(path)
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {name: w.add_connection(name, typ, typestore=ts) for name, typ in topics.items()}
        for topic, t_ns, msg in messages:
            w.write(conns[topic], int(t_ns), ts.serialize_cdr(msg, topics[topic]))
    return path


def circle_path(t: Sequence[float] | np.ndarray, *, radius: float = 0.3, period: float = 30.0,
                yaw_offset: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y, heading of a robot driving the paper's circle (27) counter-clockwise.

    ``yaw_offset`` is added to the heading, as a mocap rigid body not aligned with the
    robot's forward axis would report it.
    """
    t = np.asarray(t, dtype=float)
    w = 2.0 * math.pi / period
    x = radius * np.cos(w * t)
    y = radius * np.sin(w * t)
    heading = w * t + 0.5 * math.pi
    yaw = np.arctan2(np.sin(heading + yaw_offset), np.cos(heading + yaw_offset))
    return x, y, yaw


def write_convoy_bag(path: str | Path, series: Sequence[Any], names: Sequence[str], *,
                     origin_ns: int = 1_700_000_000 * 1_000_000_000, recv_lag_ns: int = 300_000) -> Path:
    """A convoy run in the contract's topics, from ``analysis.metrics.RobotSeries`` (e.g. the core's sim).

    At each control tick t of robot N: ``/vrpn_mocap/N/pose`` (true pose), ``/N/estimated_pose``
    (position, θ̂), ``/N/desired_pose`` (x_d(t − τ), θ_d), ``/N/tracking_error``, ``/N/cmd_vel``
    (ν, ω), ``/N/delay`` (τ; the series has no s, written as NaN); plus the leader's
    ``/formation/reference`` with ``time_from_start`` = t. Stamps are ``origin_ns + t``, receive
    times ``recv_lag_ns`` later. Written with :class:`~formation_ros.bag.writer.BagWriter`.
    """
    from formation_ros.bag.writer import BagWriter
    from formation_ros.contract import JOINT_STATE, MULTI_DOF_TRAJECTORY, POSE_STAMPED, TWIST, VECTOR3_STAMPED, mocap_topic

    ts = ros2_store()
    T = ts.types
    out = Path(path)
    events: list[tuple[int, str, Any]] = []
    for s, name in zip(series, names):
        for k in range(len(s.t)):
            t = origin_ns + int(round(float(s.t[k]) * 1e9))
            r = t + recv_lag_ns
            events.append((r, mocap_topic(name), pose_stamped(ts, t, s.x[k], s.y[k], s.theta[k])))
            events.append((r + 1000, f'/{name}/estimated_pose', pose_stamped(ts, t, s.x[k], s.y[k], s.theta_hat[k])))
            events.append((r + 2000, f'/{name}/desired_pose', pose_stamped(ts, t, s.ref_x[k], s.ref_y[k], s.theta_d[k])))
            ex, ey = s.ref_x[k] - s.x[k], s.ref_y[k] - s.y[k]
            events.append((r + 3000, f'/{name}/tracking_error', T[VECTOR3_STAMPED](
                header=_header(ts, t, 'world'), vector=_vec3(ts, ex, ey, math.hypot(ex, ey)))))
            events.append((r + 4000, f'/{name}/cmd_vel', twist(ts, s.nu[k], s.omega[k])))
            events.append((r + 5000, f'/{name}/delay', T[JOINT_STATE](
                header=_header(ts, t, ''), name=['tau', 's'], position=np.array([s.tau[k], math.nan]),
                velocity=np.array([math.nan, math.nan]), effort=np.array([], dtype=float))))
    lead = series[0]
    for k in range(len(lead.t)):
        t = origin_ns + int(round(float(lead.t[k]) * 1e9))
        q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
        tf = T['geometry_msgs/msg/Transform'](translation=_vec3(ts, lead.ref_x[k], lead.ref_y[k]), rotation=q)
        zero = T['geometry_msgs/msg/Twist'](linear=_vec3(ts), angular=_vec3(ts))
        pt = T['trajectory_msgs/msg/MultiDOFJointTrajectoryPoint'](
            transforms=[tf], velocities=[zero], accelerations=[zero],
            time_from_start=T['builtin_interfaces/msg/Duration'](sec=int((t - origin_ns) // 1_000_000_000),
                                                                 nanosec=int((t - origin_ns) % 1_000_000_000)))
        events.append((t + 100, '/formation/reference', T[MULTI_DOF_TRAJECTORY](
            header=_header(ts, t, 'world'), joint_names=['x_d'], points=[pt])))
    events.sort(key=lambda e: e[0])
    with BagWriter(out, custom_data={'formation_ros.robots': ','.join(names), 'formation_ros.source': 'simulated'}) as w:
        for name in names:
            w.add_topic(mocap_topic(name), POSE_STAMPED)
            for suffix, typ in (('estimated_pose', POSE_STAMPED), ('desired_pose', POSE_STAMPED),
                                ('tracking_error', VECTOR3_STAMPED), ('cmd_vel', TWIST), ('delay', JOINT_STATE)):
                w.add_topic(f'/{name}/{suffix}', typ)
        w.add_topic('/formation/reference', MULTI_DOF_TRAJECTORY)
        for t_ns, topic, msg in events:
            w.write(topic, t_ns, msg)
    return out
