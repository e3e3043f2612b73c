"""What ``replay`` publishes and when: topic selection, conversion to plain values, timing.

No rclpy here, so every rule (which topics, remaps, start offset, rate, loops, /clock ticks)
is tested without DDS; ``replay.py`` only turns the planned items into rclpy messages.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass, field
from typing import Iterator, Sequence

from formation_ros import contract
from formation_ros.contract import COMMAND_TYPES, POSE_TYPES, TWIST, TWIST_STAMPED
from formation_ros.convert import NS, stamp_ns

from .decode import pose_sample
from .errors import BagError
from .open import Bag

DEFAULT_MOCAP_PATTERN = contract.mocap_topic('*')
DEFAULT_COMMAND_PATTERN = contract.robot_topic(contract.CMD_VEL_TOPIC, '*')


@dataclass(frozen=True)
class Item:
    """One message to publish, as plain values (no ROS objects).

    ``kind`` is ``'pose'`` (payload: stamp_ns, frame, x, y, z, qx, qy, qz, qw),
    ``'twist'`` (nu_x, nu_y, nu_z, w_x, w_y, w_z) or ``'twist_stamped'`` (stamp_ns, frame,
    then the six twist values). ``t_ns`` is the bag's receive time.
    """

    t_ns: int
    topic: str  # output topic (after remapping)
    kind: str
    payload: tuple


@dataclass
class Plan:
    items: list[Item]
    outputs: dict[str, str]  # output topic -> kind
    sources: dict[str, str]  # input topic -> output topic
    t_first_ns: int = 0  # first message time of the selection, before the start offset
    notes: list[str] = field(default_factory=list)

    @property
    def span_ns(self) -> int:
        return self.items[-1].t_ns - self.items[0].t_ns if self.items else 0


def parse_remaps(pairs: Sequence[str]) -> dict[str, str]:
    """``['/a:=/b', ...]`` -> ``{'/a': '/b'}``; BagError for a malformed pair."""
    out: dict[str, str] = {}
    for pair in pairs:
        src, sep, dst = pair.partition(':=')
        if not sep or not src or not dst:
            raise BagError(f'bad remap {pair!r}: write FROM:=TO, e.g. /Robot_1/pose:=/vrpn_mocap/khepera0/pose')
        if src in out and out[src] != dst:
            raise BagError(f'{src} is remapped twice ({out[src]} and {dst})')
        out[src] = dst
    return out


def _select(bag: Bag, topics: Sequence[str], remaps: dict[str, str], commands: bool) -> dict[str, str]:
    """Input topic -> type of the topics to replay."""
    chosen: dict[str, str] = {}
    allowed = POSE_TYPES + COMMAND_TYPES
    for name in topics:
        chosen[name] = bag.require(name, allowed if commands else POSE_TYPES)
    for name in remaps:
        chosen[name] = bag.require(name, allowed if commands else POSE_TYPES)
    if not topics:
        for name, typ in bag.topics.items():
            if typ in POSE_TYPES and fnmatch.fnmatchcase(name, DEFAULT_MOCAP_PATTERN):
                chosen[name] = typ
    if commands:
        for name, typ in bag.topics.items():
            if typ in COMMAND_TYPES and fnmatch.fnmatchcase(name, DEFAULT_COMMAND_PATTERN):
                chosen.setdefault(name, typ)
        if not any(t in COMMAND_TYPES for t in chosen.values()):
            raise BagError(f'--commands: no Twist/TwistStamped */cmd_vel topic in {bag.path}; it has: {bag.describe_topics()}')
    if not any(t in POSE_TYPES for t in chosen.values()):
        poses = [f'{n} ({t})' for n, t in sorted(bag.topics.items()) if t in POSE_TYPES]
        if poses:
            raise BagError(
                f'no mocap topic ({DEFAULT_MOCAP_PATTERN}) in {bag.path}: name one with --topics or '
                f'--remap FROM:=TO; its pose topics: {", ".join(poses)}')
        raise BagError(f'{bag.path} has no pose topic (PoseStamped, Pose2D, Odometry); it has: {bag.describe_topics()}')
    return chosen


def _twist(tw) -> tuple[float, ...]:
    """A Twist's six values: linear x, y, z, angular x, y, z."""
    return tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z


def make_plan(
    bag: Bag,
    *,
    topics: Sequence[str] = (),
    remaps: dict[str, str] | None = None,
    commands: bool = False,
    start: float = 0.0,
    frame: str = 'world',
) -> Plan:
    """Select, remap and convert the messages to replay (in receive-time order).

    ``start`` [s] skips that much of the selection's beginning. Pose2D becomes a pose
    stamped with its receive time in ``frame``; Odometry its pose with its own header.
    """
    remaps = dict(remaps or {})
    if start < 0:
        raise BagError(f'start offset must be >= 0 s, got {start}')
    chosen = _select(bag, topics, remaps, commands)
    sources = {name: remaps.get(name, name) for name in chosen}
    outputs: dict[str, str] = {}
    for name, out in sources.items():
        typ = chosen[name]
        kind = 'pose' if typ in POSE_TYPES else ('twist' if typ == TWIST else 'twist_stamped')
        if out in outputs:
            other = [n for n, o in sources.items() if o == out and n != name]
            raise BagError(f'{name} and {other[0]} would both be published on {out}')
        outputs[out] = kind
    items: list[Item] = []
    for m in bag.messages(list(chosen)):
        out = sources[m.topic]
        if m.msgtype in POSE_TYPES:
            s = pose_sample(m.msgtype, m.msg, m.t_ns, frame)
            items.append(Item(m.t_ns, out, 'pose', (s.stamp_ns, s.frame_id or frame, *s.position, *s.orientation)))
        elif m.msgtype == TWIST:
            items.append(Item(m.t_ns, out, 'twist', _twist(m.msg)))
        elif m.msgtype == TWIST_STAMPED:
            header = m.msg.header
            items.append(Item(m.t_ns, out, 'twist_stamped',
                              (stamp_ns(header.stamp), header.frame_id, *_twist(m.msg.twist))))
    if not items:
        raise BagError(f'the selected topics of {bag.path} hold no message: {", ".join(sorted(chosen))}')
    t_first = items[0].t_ns
    if start > 0:
        cut = t_first + int(round(start * 1e9))
        kept = [it for it in items if it.t_ns >= cut]
        if not kept:
            raise BagError(f'start offset {start} s is past the end of the selection ({(items[-1].t_ns - t_first) * 1e-9:.3f} s long)')
        items = kept
    plan = Plan(items, outputs, sources, t_first)
    plan.notes.extend(bag.warnings)
    return plan


# --------------------------------------------------------------------------- timing


@dataclass(frozen=True)
class Event:
    """A publication on the replay timeline.

    ``vt_ns`` is the bag time of this publication (shifted by whole loops so it only grows);
    ``due_s`` the wall time after the start at which it is due; ``item`` None for a /clock tick.
    """

    vt_ns: int
    due_s: float
    item: Item | None
    loop: int
    shift_ns: int  # added to this loop's times (stamps and clock), 0 in the first pass


def loop_period_ns(items: Sequence[Item]) -> int:
    """Bag time between two passes of a loop: the span plus one sample period.

    The sample period is the largest per-topic median step (at least 1 ms), so that the
    first sample of a pass follows the last one of the previous pass as the next sample
    of a stream would.
    """
    if len(items) < 2:
        return NS
    by_topic: dict[str, list[int]] = {}
    for it in items:
        by_topic.setdefault(it.topic, []).append(it.t_ns)
    step = 1_000_000
    for times in by_topic.values():
        steps = sorted(b - a for a, b in zip(times, times[1:]))
        if steps:
            step = max(step, steps[len(steps) // 2])
    return items[-1].t_ns - items[0].t_ns + step


def timeline(
    items: Sequence[Item],
    *,
    rate: float = 1.0,
    loop: bool = False,
    clock_hz: float = 0.0,
    max_loops: int | None = None,
) -> Iterator[Event]:
    """Publication events in order: every item at ``(t - t0) / rate`` s, plus /clock ticks.

    Ticks come every ``1/clock_hz`` s of bag time (none if ``clock_hz`` is 0), starting at
    the first message's time; a tick due at the same time as a message comes first, so
    nodes under ``use_sim_time`` see the clock reach a stamp no later than the message.
    With ``loop`` the passes repeat, each shifted by :func:`loop_period_ns`, until
    ``max_loops`` passes (forever if None).
    """
    if not rate > 0:
        raise BagError(f'rate must be > 0, got {rate}')
    if not items:
        return
    t0 = items[0].t_ns
    period = loop_period_ns(items)
    tick = int(round(1e9 / clock_hz)) if clock_hz > 0 else 0
    next_tick = t0
    k = 0
    while True:
        shift = k * period
        for it in items:
            vt = it.t_ns + shift
            while tick and next_tick <= vt:
                yield Event(next_tick, (next_tick - t0) / 1e9 / rate, None, k, shift)
                next_tick += tick
            yield Event(vt, (vt - t0) / 1e9 / rate, it, k, shift)
        k += 1
        if not loop or (max_loops is not None and k >= max_loops):
            return
