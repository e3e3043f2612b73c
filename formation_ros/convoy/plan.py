"""The convoy plan: which nodes a convoy runs and with which parameters, for both
``launch/convoy.launch.py`` and the ``convoy`` runner (ROS-free, no launch import).

:func:`convoy_plan` turns (params file, trajectory, robots, sim, simulated time and its
clock, lab options such as ``waypoints_file``) into the node list: each node's executable,
name and own parameters, the parameters every node gets on top of the params file, and the
participant count for the Fast DDS profile. The per-trajectory defaults live here only:
the lemniscate's ``delay_a = 5`` (the paper's; ``config/convoy.yaml`` has the circle's 3)
and the example waypoint file for ``trajectory:=waypoints``. :func:`make_plan` adds what
only the runner needs (its :class:`Plan`: the clock paused and paced on its monitor).
"""
from __future__ import annotations

import math
import os
import random
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from formation_ros import contract
# robot_node_name: nodes/robot_host.py imports it from here too, until it takes the contract's
from formation_ros.contract import ROBOT_EXES, robot_exe, robot_node_name
from formation_ros.core.reference import make_trajectory
from formation_ros.sim.single import default_layout

from . import dds
from . import lab as lab_streams

PACKAGE = 'formation_ros'
PACKAGE_ROOT = Path(__file__).resolve().parents[2]   # the folder holding formation_ros/
#: the paper's delay gain a_j per trajectory, where it differs from config/convoy.yaml's
TRAJECTORY_DEFAULTS: dict[str, dict[str, Any]] = {'lemniscate': {'delay_a': 5.0}}
#: the sim_clock pace stream of the reference (``type:topic``)
REFERENCE_PACE = f'{contract.MULTI_DOF_TRAJECTORY}:{contract.REFERENCE_TOPIC}'


@dataclass
class NodeSpec:
    name: str            # also its node name
    exe: str             # console-script name
    params: dict = field(default_factory=dict)   # its own, over the common ones
    group: str = 'node'  # stop order: "node" first, then "sim", then "clock"


@dataclass
class ClockOptions:
    """The ``sim_clock`` of a convoy on simulated time. ``pace``: lock step, the clock does
    not run ahead of any robot's control steps or of the reference by more than
    :func:`pace_lag` (a busy machine slows simulated time down instead of making the
    convoy's inputs look stale); ``extra_pace`` / ``extra_subscribers``: further streams to
    pace on and /clock subscribers to wait for (the runner's monitor)."""

    speed: float = 1.0
    step: float | None = None            # default: the control period
    paused: bool = False
    pace: bool = True
    pace_lag: float | None = None
    silent_after: float | None = None    # default: sim_clock's (the lab streams' with lab)
    latency: float = 0.0                 # the simulated mocap's, which the lag must allow
    dropout: float = 0.0
    extra_pace: list[str] = field(default_factory=list)
    extra_subscribers: int = 0


@dataclass
class ConvoyPlan:
    robots: list[str]
    trajectory: str
    params_file: str | None              # given to every node but the clock, first
    common: dict                         # every node but the clock, over the params file
    nodes: list[NodeSpec]
    initial: list[tuple[float, float, float]]
    merged: dict                         # every node's parameters, as far as known
    observers: int = 0                   # other participants of the domain (a monitor)

    def parameters(self, node: NodeSpec) -> dict:
        """What ``node`` gets on top of the params file."""
        return dict(node.params) if node.exe == 'sim_clock' else {**self.common, **node.params}

    @property
    def participants(self) -> int:
        return len(self.nodes) + self.observers

    def extra_env(self, environ: Mapping[str, str]) -> dict[str, str]:
        """Environment every node needs beyond ``environ``: the Fast DDS profile past 32
        participants on LOCALHOST (:mod:`formation_ros.convoy.dds`)."""
        env = dict(environ)
        profile = dds.localhost_profile_env(env, participants=self.participants)
        return {dds.PROFILE_VARS[0]: profile} if profile else {}


def robot_nodes(nodes: list[NodeSpec]) -> list[tuple[str, int, NodeSpec]]:
    """(node name, index, the process's spec) of every robot node of ``nodes``, in its
    own process or hosted by a ``robot_host``."""
    out = []
    for n in nodes:
        if n.exe in ROBOT_EXES:
            out.append((n.name, int(n.params['index']), n))
        elif n.exe == 'robot_host':
            out += [(robot_node_name(j), int(j), n) for j in n.params['indices']]
    return out


def file_params(path: str | None) -> dict:
    """The ``ros__parameters`` that apply to every node in a params file (``/**`` and
    the bare wildcard form)."""
    if not path:
        return {}
    with open(path, encoding='utf-8') as f:
        data = yaml.safe_load(f) or {}
    out: dict = {}
    for key, val in data.items():
        if key in ('/**', '**') and isinstance(val, dict):
            out.update(val.get('ros__parameters', {}) or {})
    return out


def robots_in(path: str) -> list[str]:
    """The ``robots`` list of a ROS 2 params file (any node section, ``/**`` first)."""
    with open(path, encoding='utf-8') as f:
        sections: dict[str, Any] = yaml.safe_load(f) or {}
    ordered = sorted(sections.items(), key=lambda item: item[0] != '/**')
    for _, section in ordered:
        robots = ((section or {}).get('ros__parameters') or {}).get('robots')
        if robots:
            return [str(name) for name in robots]
    raise ValueError(f'{path}: no ros__parameters.robots list')


def default_params_file() -> str | None:
    """The package's ``config/convoy.yaml`` (colcon share, pip prefix or the source tree),
    else None: the nodes' defaults are the same Table 1 values."""
    try:
        from ..paths import config_file
        return str(config_file('convoy.yaml'))
    except Exception:  # noqa: BLE001 - ImportError or FileNotFoundError
        p = PACKAGE_ROOT / 'config' / 'convoy.yaml'
        return str(p) if p.is_file() else None


def example_waypoints() -> str:
    try:
        from ..paths import config_file
        return str(config_file('waypoints_example.yaml'))
    except Exception:  # noqa: BLE001
        return str(PACKAGE_ROOT / 'config' / 'waypoints_example.yaml')


def _same_file(a: str | None, b: str | None) -> bool:
    return bool(a and b) and os.path.realpath(a) == os.path.realpath(b)


def pace_lag(control_period: float, reference_rate: float, step: float,
             latency: float = 0.0, dropout: float = 0.0) -> float:
    """The sim_clock's ``max_lag`` in lock step: the clock does not publish the next tick
    until every robot has stepped at the current control instant (and the trajectory has
    published its sample), so a busy machine slows the run down instead of changing it.
    That is a lag of one control period less one clock tick, plus what the simulated mocap
    delays its samples by; with dropouts a lost sample would stall the clock, so three
    control periods are allowed instead."""
    period = max(control_period, 1.0 / reference_rate)
    if dropout:
        return 3.0 * period
    # a robot steps at its grid instant once the clock has got there; a sample delayed by
    # the latency comes out at the first tick after its instant + latency
    ticks_late = max(0, math.ceil(latency / step - 1e-9))
    return max(0.001, period - step + 0.001 + ticks_late * step)


def convoy_plan(*, params_file: str | None = None, trajectory: str | None = None,
                robots: int | list[str] | None = None, sim: bool = True,
                use_sim_time: bool = False, clock: ClockOptions | None = None,
                waypoints_file: str | None = None, spacing: float = 0.2, seed: int = 0,
                sim_options: Mapping[str, Any] | None = None,
                common: Mapping[str, Any] | None = None, observers: int = 0,
                default_robots: Sequence[str] | None = None, lab: bool = False,
                host: bool = False) -> ConvoyPlan:
    """The convoy's nodes: ``sim_clock`` (if ``clock``), ``trajectory``, ``leader``,
    ``follower_<j>`` and, with ``sim``, ``khepera_sim_<j>`` placed by
    :func:`~formation_ros.sim.single.default_layout` (``spacing``, ``seed``).

    ``params_file``: None = the package's ``config/convoy.yaml``. ``robots``: a list, a
    count (the file's first names, else ``khepera<j>``) or None = the file's list (else
    ``default_robots``; neither: ValueError). ``trajectory``/``waypoints_file``: None = the
    file's. ``sim_options``: further parameters of every simulator (noise, latency...);
    ``common``: further parameters of every node (they win); ``observers``: participants
    besides these nodes (for the DDS profile and the clock's subscriber count); ``lab``:
    real-lab streams (:mod:`formation_ros.convoy.lab`) on the simulators and the robots;
    ``host``: every robot node in one ``robot_host`` process (:mod:`..nodes.robot_host`)
    instead of one process each, with the same node names and parameters."""
    base = params_file or default_params_file()
    user = file_params(base)
    if isinstance(robots, list):
        names = [str(r) for r in robots]
    else:
        try:
            listed = robots_in(base) if base else []
        except ValueError:
            listed = []
        if robots is None:
            names = listed or list(default_robots or [])
            if not names:
                raise ValueError(f'{base}: no ros__parameters.robots list')
        else:
            names = listed[:robots] if len(listed) >= robots else [f'khepera{j}' for j in range(robots)]
    traj = trajectory or user.get('trajectory') or 'circle'
    shared: dict[str, Any] = {'robots': names, 'trajectory': traj, 'use_sim_time': bool(use_sim_time)}
    # a trajectory's own defaults, unless the user's params file sets them
    given = {} if _same_file(base, default_params_file()) else user
    for key, value in TRAJECTORY_DEFAULTS.get(traj, {}).items():
        if key not in given:
            shared[key] = value
    wp = ''
    if traj == 'waypoints':
        wp = waypoints_file or user.get('waypoints_file') or example_waypoints()
        shared['waypoints_file'] = str(Path(wp).resolve())
        wp = shared['waypoints_file']
    elif waypoints_file:
        shared['waypoints_file'] = str(Path(waypoints_file).resolve())
    shared.update(common or {})
    merged = {**user, **shared}

    nodes = [NodeSpec('trajectory', 'trajectory')]
    robot_lab = dict(lab_streams.ROBOT_PARAMS) if lab else {}
    nodes += [NodeSpec(robot_node_name(j), robot_exe(j), {'index': j, **robot_lab})
              for j in range(len(names))]
    initial: list[tuple[float, float, float]] = []
    if sim:
        ref = make_trajectory(traj, wp)
        initial = [tuple(map(float, p)) for p in
                   default_layout(ref, len(names), spacing, random.Random(seed))]
        for j, (x, y, th) in enumerate(initial):
            p = {'index': j, 'x': x, 'y': y, 'theta': th, 'seed': int(seed)}
            p.update(sim_options or {})
            if lab:
                p.update(lab_streams.SIM_PARAMS)
            nodes.append(NodeSpec(f'khepera_sim_{j}', 'khepera_sim', p, group='sim'))
    opts = sim_options or {}
    taken: list[str] = []       # the robots whose simulator acknowledges each command
    if clock is not None and clock.pace and not (lab or clock.latency or clock.dropout
                                                 or opts.get('latency') or opts.get('dropout')):
        # lock step: each command takes effect at its step's instant, as offline
        for n in nodes:
            if n.exe == 'khepera_sim':
                n.params['lock_step_period'] = float(merged.get('control_period', 0.02))
                taken.append(names[n.params['index']])
    clock_subscribers = len(nodes)          # a /clock subscription per node, hosted or not
    if host:
        robot_specs = [n for n in nodes if n.exe in ROBOT_EXES]
        nodes = [n for n in nodes if n.exe not in ROBOT_EXES]
        nodes.insert(1, NodeSpec('robot_host', 'robot_host', {
            'indices': [n.params['index'] for n in robot_specs], **robot_lab}))
    if clock is not None:
        nodes.insert(0, _clock_node(clock, names, merged,
                                    clock_subscribers + clock.extra_subscribers, lab, taken))
    return ConvoyPlan(names, traj, base, shared, nodes, initial, merged, observers)


def _clock_node(c: ClockOptions, robots: list[str], merged: dict, subscribers: int,
                lab: bool = False, taken: Sequence[str] = ()) -> NodeSpec:
    """The clock, paced in lock step on every robot's step (its desired pose) and on
    each simulator's acknowledgement of the command (``taken``)."""
    period = float(merged.get('control_period', 0.02))
    step = float(c.step if c.step is not None else period)
    p: dict[str, Any] = {'use_sim_time': False, 'speed': float(c.speed), 'paused': bool(c.paused),
                         'step': step, 'max_rate': 10000.0}
    if c.pace:
        p['pace_topics'] = ([f'{contract.POSE_STAMPED}:'
                             f'{contract.robot_topic(contract.DESIRED_POSE_TOPIC, r)}'
                             for r in robots]
                            + [f'{contract.HEADER}:{contract.robot_topic(contract.CMD_TAKEN_TOPIC, r)}'
                               f':{contract.robot_topic(contract.DESIRED_POSE_TOPIC, r)}'
                               for r in taken] + [REFERENCE_PACE] + list(c.extra_pace))
        p['wait_for_first'] = True      # every robot starts together
        if c.pace_lag is not None:
            p['max_lag'] = c.pace_lag
        elif lab:
            p['max_lag'] = lab_streams.pace_lag(
                max(period, 1.0 / float(merged.get('publish_rate', 50.0))), step)
            # a lab stream's delivery gap (1-5 s) silences its robot by design: let go sooner
            p['silent_after'] = lab_streams.SILENT_AFTER
        else:
            p['max_lag'] = pace_lag(period, float(merged.get('publish_rate', 50.0)), step,
                                    c.latency, c.dropout)
        if c.silent_after is not None:
            p['silent_after'] = float(c.silent_after)
    # hold until the clock's publisher has matched every node's /clock subscription
    p['min_subscribers'] = subscribers
    return NodeSpec('sim_clock', 'sim_clock', p, group='clock')


# --------------------------------------------------------------------------- the runner's plan
#: simulated seconds the clock may run ahead of the runner's monitor: a few steps, so its
#: latency is off the robots' critical path, yet fewer samples than the publishers keep
#: (depth 10 of the reliable profile: 3 steps, 6 mocap samples), so a sample the monitor
#: lacks (a lost datagram) is still there to resend
MONITOR_LAG = 0.06
#: the same with --lab or --dropout, where robots skip instants (no sample, no step) and
#: the progress follows the tracking errors only: a gap then holds the clock no longer
#: than this lag behind the robots' newest steps
LOOSE_MONITOR_LAG = 0.5


@dataclass
class Plan:
    """What the ``convoy`` runner starts: the shared plan's nodes as child processes."""

    robots: list[str]
    trajectory: str
    duration: float
    speed: float
    sim_time: bool
    children: list[NodeSpec]
    params_files: list[str]
    initial: list[tuple[float, float, float]]
    merged: dict = field(default_factory=dict)    # every node's parameters, as far as known
    prefix: dict = field(default_factory=dict)    # child name -> command run in front of it

    def paces_on(self, topic: str) -> bool:
        """The clock waits for ``topic`` (a pace stream of its lock step)."""
        return any(topic in item for c in self.children if c.exe == 'sim_clock'
                   for item in c.params.get('pace_topics', []))

    def paces_monitor(self) -> bool:
        """The clock waits for the monitor's progress (lock step on simulated time)."""
        return self.paces_on(contract.PROGRESS_TOPIC)


def runner_plan(a) -> ConvoyPlan:
    """The shared convoy plan of the runner's arguments ``a`` with what only the runner
    adds: every node on simulated time with a paused clock that it starts, paced also on
    its monitor (or, with ``--wall-clock``, a trajectory that it starts and a latched
    e-stop that holds the robots until then), telemetry of every step, the simulators'
    noise options and ``--set``."""
    extra: dict = {'telemetry_rate': 0.0}   # the monitor scores every robot's every step
    if a.wall_clock:
        # the runner's latched e-stop holds the robots until the trajectory starts; a robot
        # whose inputs arrive before it has discovered the runner must not move meanwhile
        extra['estop_required'] = True
    for item in a.set or []:
        key, _, val = item.partition(':=')
        extra[key] = yaml.safe_load(val)
    sim_options: dict = {}
    if a.noise:
        sim_options['mocap_noise'] = float(a.noise)
    if a.random_orientation:
        sim_options['random_orientation'] = True
    if a.latency:
        sim_options['latency'] = float(a.latency)
    if a.dropout:
        sim_options['dropout'] = float(a.dropout)
    clock = None
    skips = bool(a.lab or a.dropout)          # robots skip instants: no complete steps
    if not a.wall_clock:
        # the clock also waits for the monitor (one that fell behind would score a run whose
        # end it has not received) and for a recorder, whose receive times are then the stamps
        header = contract.HEADER
        lag = LOOSE_MONITOR_LAG if skips else MONITOR_LAG
        pace = [f'{header}:{contract.PROGRESS_TOPIC}:{lag:g}']
        if a.record:
            pace.append(f'{header}:{contract.RECORD_PROGRESS_TOPIC}')
        clock = ClockOptions(speed=float(a.speed), step=a.clock_step, paused=True,
                             pace=not a.no_pace, pace_lag=a.pace_lag,
                             silent_after=a.pace_silent, latency=a.latency,
                             dropout=a.dropout, extra_subscribers=1, extra_pace=pace)
    plan = convoy_plan(params_file=a.params_file, trajectory=a.trajectory, robots=a.robots,
                       sim=True, use_sim_time=not a.wall_clock, clock=clock,
                       waypoints_file=a.waypoints, spacing=a.spacing, seed=a.seed,
                       sim_options=sim_options, common=extra, observers=1,
                       default_robots=contract.DEFAULT_ROBOTS, lab=a.lab, host=a.host)
    if a.wall_clock:
        plan.nodes[0].params['autostart'] = False
    return plan


def make_plan(a, workdir: Path) -> Plan:
    """The runner's :class:`Plan` of its arguments ``a``; the parameters every node gets on
    top of the params file go to ``workdir/convoy_overrides.yaml``. Sets ``a.clock_step``."""
    shared = runner_plan(a)
    overrides = workdir / 'convoy_overrides.yaml'
    overrides.write_text(yaml.safe_dump({'/**': {'ros__parameters': shared.common}}))
    files = ([shared.params_file] if shared.params_file else []) + [str(overrides)]
    children = shared.nodes
    if children[0].exe == 'sim_clock':
        a.clock_step = children[0].params['step']
    elif a.clock_step is None:
        a.clock_step = float(shared.merged.get('control_period', 0.02))
    prefix = dict(getattr(a, 'prefix', None) or {})
    unknown = sorted(set(prefix) - {c.name for c in children})
    if unknown:
        raise ValueError(f"--prefix for {unknown}: this convoy's processes are "
                         f'{[c.name for c in children]}')
    return Plan(shared.robots, shared.trajectory, a.duration, a.speed, not a.wall_clock,
                children, files, shared.initial, shared.merged, prefix)
