"""Seeded lab streams written as bags, the shapes real recordings have (issue 13).

The stream itself (bursts, gaps, pivot lever arm, noise, glitches, ω on the robot's clock)
is ``core.streams``' model and manoeuvres; this module only writes one ``StreamRun`` the
way the lab's tools record it:

* the pose topic as mocap_optitrack's ``Pose2D`` (no header: receive times only) or
  vrpn_mocap's ``PoseStamped`` (header = capture time, optionally on another clock);
* the rigid body's yaw turned by ``yaw_offset`` from the robot's forward axis;
* the robot's turn rate as ``nav_msgs/Odometry`` or ``sensor_msgs/Imu``, stamped by the
  robot's clock (the model's ``clock_offset`` away from the recorder's);
* bag receive times on the recorder's clock, from ``origin``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import _synth as synth
from formation_ros.contract import IMU, ODOMETRY, POSE_2D, POSE_STAMPED

ORIGIN_NS = 1_600_000_000 * 1_000_000_000


@dataclass(frozen=True)
class Written:
    path: Path
    pose_topic: str
    omega_topic: str | None
    yaw_offset: float
    lever_arm: tuple[float, float]
    omega_offset: float        # receive − stamp of the turn-rate topic [s]
    pose_offset: float         # receive − stamp of a PoseStamped topic (median) [s]
    nan_poses: int
    nan_omegas: int


def _ns(t: float) -> int:
    return ORIGIN_NS + int(round(t * 1e9))


def _imu(ts, stamp_ns: int, omega: float):
    T = ts.types
    cov = np.zeros(9, dtype=np.float64)
    q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)
    return T[IMU](header=synth._header(ts, stamp_ns, 'imu'), orientation=q, orientation_covariance=cov,
                  angular_velocity=synth._vec3(ts, 0.0, 0.0, omega), angular_velocity_covariance=cov.copy(),
                  linear_acceleration=synth._vec3(ts), linear_acceleration_covariance=cov.copy())


def write_stream_bag(path: str | Path, run, *, pose: str = 'pose2d', omega: str | None = 'odometry',
                     yaw_offset: float = 0.4, robot: str = 'Robot_1', pose_stamp_offset: float = 0.0,
                     omega_clock_step: float = 0.0, omega_until: float = math.inf, nan_every: int = 0,
                     storage: str = 'mcap') -> Written:
    """Write ``run`` (a ``core.streams.StreamRun``) as a bag (module docstring).

    ``pose``: 'pose2d' or 'posestamped' (then ``pose_stamp_offset`` is added to the stamps:
    a mocap PC on its own clock); ``omega``: 'odometry', 'imu' or None; ``omega_clock_step``:
    the robot's clock jumps by this much half way (a clock that cannot be aligned);
    ``omega_until``: the turn rate was recorded only until this time of the run;
    ``nan_every``: every n-th pose and turn-rate message carries a NaN.
    """
    ts = synth.ros2_store()
    pose_topic = f'/{robot}/ground_pose' if pose == 'pose2d' else f'/{robot}/pose'
    omega_topic = None if omega is None else (f'/{robot}/odom' if omega == 'odometry' else f'/{robot}/imu')
    msgs = []
    nan_p = nan_w = 0
    for k, s in enumerate(run.samples):
        x, y = s.x, s.y
        if nan_every and k % nan_every == nan_every - 1:
            x, nan_p = math.nan, nan_p + 1
        yaw = s.yaw + yaw_offset
        if pose == 'pose2d':
            msg = synth.pose_2d(ts, x, y, yaw)
        else:
            msg = synth.pose_stamped(ts, _ns(s.stamp + pose_stamp_offset), x, y, yaw)
        msgs.append((pose_topic, _ns(s.t_recv), msg))
    topics = {pose_topic: POSE_2D if pose == 'pose2d' else POSE_STAMPED}
    if omega_topic:
        topics[omega_topic] = ODOMETRY if omega == 'odometry' else IMU
        t_half = 0.5 * (run.t[0] + run.t[-1])
        for k, w in enumerate(w for w in run.omega if w.t_recv <= omega_until):
            stamp = w.stamp + (omega_clock_step if w.t_recv > t_half else 0.0)
            value = w.omega
            if nan_every and k % nan_every == nan_every - 1:
                value, nan_w = math.nan, nan_w + 1
            if omega == 'odometry':
                nu = float(np.interp(w.t_recv, run.t, run.nu_cmd))
                msg = synth.odometry(ts, _ns(stamp), 0.0, 0.0, 0.0, nu, value)
            else:
                msg = _imu(ts, _ns(stamp), value)
            msgs.append((omega_topic, _ns(w.t_recv), msg))
    msgs.sort(key=lambda m: m[1])
    out = synth.write_rosbag2(path, topics, msgs, storage=storage)
    pose_off = float(np.median([s.t_recv - s.stamp - pose_stamp_offset for s in run.samples])) if pose != 'pose2d' else 0.0
    return Written(out, pose_topic, omega_topic, yaw_offset, tuple(run.model.lever_arm),
                   -run.model.clock_offset, pose_off, nan_p, nan_w)


_NUM = r'([-+]?\d+(?:\.\d+)?)'


def parse_foreign(text: str) -> dict[str, dict]:
    """The figures ``report`` prints for each pose topic of a foreign bag, by topic."""
    import re

    out: dict[str, dict] = {}
    cur: dict = {}
    for line in text.splitlines():
        m = re.match(r'^(/\S+) \((\w+), (\d+) samples, (\d+) rejected NaN/inf\): (.*)$', line)
        if m:
            cur = out.setdefault(m.group(1), {'type': m.group(2), 'samples': int(m.group(3)),
                                              'rejected': int(m.group(4)), 'scores': {}})
            c = re.search(rf'header stamp {_NUM} s', m.group(5))
            cur['clock'] = float(c.group(1)) if c else None
            continue
        m = re.match(r'^  omega (\S+) \((\w+), (\d+) samples, (\d+) rejected NaN/inf\): (.*)$', line)
        if m:
            c = re.search(rf'header stamp {_NUM} s', m.group(5))
            cur.update(omega_topic=m.group(1), omega_rejected=int(m.group(4)),
                       omega_clock=float(c.group(1)) if c else None)
            continue
        m = re.match(rf'^  yaw offset {_NUM} rad', line)
        if m:
            cur['yaw_offset'] = float(m.group(1))
            lv = re.search(rf'lever arm \[{_NUM}, {_NUM}\] m', line)
            cur['lever_arm'] = (float(lv.group(1)), float(lv.group(2))) if lv else None
            continue
        m = re.match(r'^  heading unobservable, not scored: (.*)$', line)
        if m:
            cur['unobservable'] = m.group(1)
            continue
        m = re.match(rf'^  (\S.*?)\s+{_NUM}\s+{_NUM}$', line)
        if m and 'scores' in cur:
            cur['scores'][m.group(1)] = (float(m.group(2)), float(m.group(3)))
    return out
