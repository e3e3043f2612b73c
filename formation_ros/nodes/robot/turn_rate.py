"""A robot node's measured turn rate and heading estimator choice.

Parameters (read only, in the robot node's table):

- ``omega_topic``: the robot's ``nav_msgs/Odometry`` (``twist.twist.angular.z``) or
  ``sensor_msgs/Imu`` (``angular_velocity.z``); ``{name}`` = robot name; empty = the
  commanded ω, as in the paper;
- ``omega_type``: ``auto`` (the type the graph shows for the topic, looked up until the
  topic appears), ``odometry`` or ``imu``;
- ``position_offset``: the pivot's lever arm ``[x, y]`` in the robot frame [m] when known
  (the agent then controls the axle centre ``p − R(θ̂) d`` and the robust estimator does not
  estimate ``d``); empty = the pivot is taken as the axle (paper) or estimated (robust);
- ``attitude_observer``: ``paper`` (observers (8), (28) as published) or ``robust``
  (``core.heading``), passed to the core agent;
- ``speed_law``: ``aligned`` ``ν = ‖u‖ max(0, cos(θ_d − θ̂))`` (the default,
  ``core.controller.ROBOT_SPEED_LAW``) or ``paper`` (17) ``ν = ‖u‖``;
- ``heading_from_motion``: θ̂ from the first motion (``core.observers.HEADING_FROM_MOTION``).

One clock: the robot stamps its odometry with its own clock, the mocap PC its poses with
another. Both offsets ``receive − stamp`` against this node's clock are measured
(``core.streams.ClockAligner``: the median over the first messages), logged once each, and a
turn rate goes to the agent at ``stamp + offset_ω − offset_mocap``, i.e. on the mocap clock
the agent's positions use. A rate arriving before any pose is counted and dropped (no
offset to put it on yet); NaN/inf is rejected and counted.
"""
from __future__ import annotations

import math
from typing import Any, Callable

from nav_msgs.msg import Odometry
from sensor_msgs.msg import Imu

from ... import contract
from ...contract import IMU, ODOMETRY
from ...convert import stamp_to_sec
from ...core.agent import ATTITUDE_OBSERVERS
from ...core.controller import ROBOT_SPEED_LAW, SPEED_LAWS
from ...core.observers import HEADING_FROM_MOTION
from ...core.streams import ClockAligner
from ..params import Param, non_negative, one_of

OMEGA_TYPES = {'odometry': (ODOMETRY, Odometry), 'imu': (IMU, Imu)}


def lever_arm(v: Any) -> list[float]:
    """Empty, or two finite numbers [x, y] in metres."""
    vals = [float(x) for x in v] if not isinstance(v, (str, bytes)) else None
    if vals is None or len(vals) not in (0, 2) or not all(math.isfinite(x) for x in vals):
        raise ValueError(f'must be empty (estimated) or [x, y] in metres, got {v!r}')
    return vals


def turn_rate_params() -> list[Param]:
    return [
        Param('attitude_observer', 'paper', 'heading estimator: paper = observers (8) and '
              '(28) as published; robust = core.heading (real mocap streams, docs/heading.md)',
              one_of(*ATTITUDE_OBSERVERS), read_only=True),
        Param('omega_topic', '', 'measured turn rate, nav_msgs/Odometry or sensor_msgs/Imu '
              '({name} = robot name); empty = the commanded omega, as in the paper',
              read_only=True),
        Param('omega_type', 'auto', 'type of omega_topic: auto = as the graph shows it',
              one_of('auto', *OMEGA_TYPES), read_only=True),
        Param('position_offset', [], "the mocap pivot's lever arm [x, y] in the robot frame "
              '[m] when known (the axle centre is controlled); empty = estimated by the '
              "robust estimator, on the axle for the paper's", lever_arm, read_only=True),
        Param('speed_law', ROBOT_SPEED_LAW, 'forward speed: aligned = |u| max(0, cos(theta_d - '
              'theta_hat)), turn before driving when the desired heading is behind; paper = '
              '(17) nu = |u|, which can drive a robot started facing away off for good',
              one_of(*SPEED_LAWS), read_only=True),
        Param('heading_from_motion', HEADING_FROM_MOTION, 'paper observer: theta_hat set to '
              'the direction of travel the first time the robot is commanded to move faster '
              'than this [m/s]; 0 = theta_hat(0) = init_heading, as in the paper',
              non_negative, lo=0.0, hi=10.0, read_only=True),
    ]


def agent_options(values: dict) -> dict:
    """The core agent's heading estimator and known pivot offset, from the parameters."""
    off = values['position_offset']
    return {'attitude_observer': values['attitude_observer'],
            'position_offset': (off[0], off[1]) if off else None,
            'speed_law': values['speed_law'],
            'heading_from_motion': values['heading_from_motion'] or None}


class TurnRateInput:
    """Subscribes to ``topic`` and hands ``deliver(t, omega)`` each rate on the mocap clock."""

    def __init__(self, node: Any, topic: str, omega_type: str,
                 deliver: Callable[[float, float], Any], now: Callable[[], float]):
        self.node, self.topic, self.deliver, self.now = node, topic, deliver, now
        self.log = node.get_logger()
        self.pose_clock = ClockAligner()
        self.omega_clock = ClockAligner()
        self.counts = {'received': 0, 'delivered': 0, 'rejected_nonfinite': 0, 'before_pose': 0}
        self.last_t = math.nan          # the newest rate's time on the mocap clock
        self.msgtype = ''
        self._sub = None
        self._logged = set()
        self._timer = None
        if omega_type == 'auto':
            self._timer = node.create_timer(0.5, self._detect)
            self._detect()
        else:
            self._subscribe(omega_type)

    def _detect(self) -> None:
        types = dict(self.node.get_topic_names_and_types()).get(self.topic)
        if not types:
            self._once('wait', f'omega_topic {self.topic}: not in the graph yet; its type is '
                               'detected when it appears (or set omega_type)')
            return
        kind = next((k for k, (name, _) in OMEGA_TYPES.items() if name in types), None)
        if kind is None:
            self._once('type', f"omega_topic {self.topic} has type {', '.join(types)}; "
                               f'supported: {ODOMETRY}, {IMU}', error=True)
            return
        self.node.destroy_timer(self._timer)
        self._timer = None
        self._subscribe(kind)

    def _subscribe(self, kind: str) -> None:
        self.msgtype, cls = OMEGA_TYPES[kind]
        self._sub = self.node.create_subscription(cls, self.topic, self._on_msg, contract.SENSOR_QOS)
        self.log.info(f'omega_topic {self.topic} ({self.msgtype}): measured turn rate, '
                      'aligned to the mocap clock by measured offsets')

    def _once(self, key: str, text: str, error: bool = False) -> None:
        if key not in self._logged:
            self._logged.add(key)
            (self.log.error if error else self.log.info)(text)

    def on_pose(self, stamp: float, now: float) -> None:
        """An accepted own mocap sample: its stamp against this node's clock."""
        n = len(self.pose_clock.diffs)
        self.pose_clock.local(stamp, now)
        if n + 1 == self.pose_clock.window:
            self._log_offsets('mocap')

    def _log_offsets(self, which: str) -> None:
        o, p = self.omega_clock.offset, self.pose_clock.offset
        if o is not None and p is not None:
            self.log.info(f'clock offsets (receive − stamp, median of {self.pose_clock.window}): '
                          f'{self.topic} {o:+.4f} s, mocap {p:+.4f} s; turn rates go to the '
                          f'estimator at stamp {o - p:+.4f} s')
        else:
            self.log.info(f'clock offset (receive − stamp) of the {which} stamps: '
                          f"{(o if which == 'omega' else p):+.4f} s")

    def _on_msg(self, msg: Any) -> None:
        now = self.now()
        self.counts['received'] += 1
        w = msg.twist.twist.angular.z if self.msgtype == ODOMETRY else msg.angular_velocity.z
        stamp = stamp_to_sec(msg.header.stamp)
        if not (math.isfinite(w) and math.isfinite(stamp)):
            self.counts['rejected_nonfinite'] += 1
            self._once('nan', f'omega_topic {self.topic}: rejected a NaN/inf turn rate; further '
                              'ones are only counted in /diagnostics')
            return
        n = len(self.omega_clock.diffs)
        t_node = self.omega_clock.local(stamp, now)
        if n + 1 == self.omega_clock.window:
            self._log_offsets('omega')
        if self.pose_clock.offset is None:
            self.counts['before_pose'] += 1
            return
        self.last_t = t_node - self.pose_clock.offset
        self.deliver(self.last_t, float(w))
        self.counts['delivered'] += 1

    def diagnostic_values(self) -> dict[str, str]:
        v = {f'omega.{k}': str(c) for k, c in self.counts.items()}
        v['omega.last_stamp_on_mocap_clock'] = f'{self.last_t:.6f}'
        for key, clk in (('omega.clock_offset', self.omega_clock), ('mocap.clock_offset', self.pose_clock)):
            v[key] = '' if clk.offset is None else f'{clk.offset:.6f}'
        return v
