"""``host``: many robot nodes (and their simulators, and the trajectory) in ONE process.

    python bench/host.py --robots N [--with-sim] [--duration S]

Each robot is a :class:`~formation_ros.nodes.robot.node.RobotNode` with its own
``parameter_overrides`` (``robots``, ``index``, ``use_sim_time``, ...), each simulator a
:class:`~formation_ros.nodes.khepera_sim.KheperaSim`, the trajectory a
:class:`~formation_ros.nodes.trajectory.TrajectoryNode`; all of them are added to one
executor (:func:`formation_ros.nodes.runtime.make_executor`; ``--executor``, default
``single``) spun by one Python thread. The same nodes
and code as the one-process-per-node executables; only the process boundary is gone.

Shutdown (the Jazzy idiom of :func:`formation_ros.nodes.runtime.run`, for many nodes):
rclpy starts without its signal handlers; SIGINT/SIGTERM only ask the spin loop to stop;
then every robot node's ``on_shutdown()`` sends its zero command (and its ERROR status)
while the context, and the simulators, are still alive; then every node is destroyed and
the context shut down. Exit 0, or 1 if a shutdown hook failed.

Load: every node pays Python callbacks per message. What this process has to handle per
robot is set by existing parameters only (see ``--lean``): the mocap rate of the
simulators, ``guard_ahead`` (each robot ahead watched is one more pose subscription), the
reference ``publish_rate``, and per-node parameter/type-description services (entities the
executor scans on every wait). ``--meter FILE`` records, for every command, the lateness
(system time after the own-pose callback that produced it minus the header stamp of that
mocap sample) and ‖x̃‖, for ``bench/bench_scale.py``.

:func:`run_host` is the programmatic entry (a bench script or a test can call it with a
:class:`HostConfig`). A bench harness, not part of the installed package; the tick meter is
in ``host_meter.py``.
"""
from __future__ import annotations

import argparse
import math
import os
import random
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import yaml

from host_meter import TickMeter, save_meters  # bench/, this script's folder

from formation_ros.contract import robot_node_name
from formation_ros.convert import NS

#: Settings that cut the per-robot message load without touching the node code (all are
#: existing parameters): 50 Hz mocap (one sample per 20 ms control period), the proximity
#: guard on the predecessor only (no extra pose subscriptions), the reference at 10 Hz
#: (Hermite-interpolated in each robot's history), no per-node parameter services, and
#: each robot's visualisation topics (estimated and desired pose, tracking error) at 10 Hz
#: instead of every step (the command and the delay chain still go out every step).
LEAN = {'mocap_rate': 50.0, 'guard_ahead': 1, 'publish_rate': 10.0,
        'param_services': False, 'telemetry_rate': 10.0}


def circle_waypoints(path: str | Path, radius: float, speed: float, points: int = 72) -> Path:
    """A closed circle of ``radius`` [m] about the origin as a waypoint file for
    ``trajectory:=waypoints`` (the trajectory node has no radius parameter); it starts at
    ``(radius, 0)`` and runs counter-clockwise at ``speed`` m/s."""
    pts = [[round(radius * math.cos(2 * math.pi * k / points), 6),
            round(radius * math.sin(2 * math.pi * k / points), 6)] for k in range(points)]
    pts.append(pts[0])
    p = Path(path)
    p.write_text(yaml.safe_dump({'speed': float(speed), 'loop': True, 'waypoints': pts},
                                default_flow_style=None))
    return p


def parse_indices(spec: str | None, n: int) -> list[int]:
    """``"0,3-5"`` -> ``[0, 3, 4, 5]``; None = all of ``range(n)``."""
    if spec is None or spec == 'all':
        return list(range(n))
    if spec == 'none':
        return []
    out: list[int] = []
    for part in spec.split(','):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition('-')
        rng = range(int(lo), int(hi) + 1) if sep else [int(lo)]
        for i in rng:
            if not 0 <= i < n:
                raise ValueError(f'index {i} not in 0..{n - 1}')
            if i not in out:
                out.append(i)
    return sorted(out)


@dataclass
class HostConfig:
    robots: list[str]
    robot_indices: list[int]              # robot nodes in this process
    sim_indices: list[int]                # khepera_sim nodes in this process
    trajectory: bool = True               # a trajectory node in this process
    params_file: str | None = None        # gains etc., applied to every node (rcl args)
    common: dict = field(default_factory=dict)       # every node
    robot_params: dict = field(default_factory=dict)
    sim_params: dict = field(default_factory=dict)
    traj_params: dict = field(default_factory=dict)
    initial: list[tuple[float, float, float]] | None = None   # per robot (sims)
    seed: int = 0
    param_services: bool = True
    executor: str = 'single'              # single | events
    meter: bool = False
    robot_host: bool = False              # robot nodes as the robot_host executable makes them


class Host:
    """The nodes of one :class:`HostConfig` in one context and one executor."""

    def __init__(self, cfg: HostConfig):
        import rclpy
        from rclpy.parameter import Parameter

        from formation_ros.core.reference import make_trajectory
        from formation_ros.sim.single import default_layout
        from formation_ros.nodes.khepera_sim import KheperaSim
        from formation_ros.nodes.robot.node import FOLLOWER, LEADER, RobotNode
        from formation_ros.nodes.trajectory import TrajectoryNode
        from formation_ros.nodes.runtime import make_executor

        self.cfg = cfg
        self.rclpy = rclpy
        robots = cfg.robots
        n = len(robots)
        kw = {}
        if not cfg.param_services:
            kw['start_parameter_services'] = False

        def overrides(*dicts) -> list:
            merged = {}
            for d in dicts:
                merged.update(d)
            if not cfg.param_services:
                merged.setdefault('start_type_description_service', False)
            return [Parameter(k, value=v) for k, v in merged.items()]

        base = {'robots': list(robots), **cfg.common}
        self.trajectory_node = None
        self.robot_nodes: list = []
        self.sim_nodes: list = []
        self.meters: dict[str, TickMeter] = {}
        try:
            if cfg.trajectory:
                self.trajectory_node = TrajectoryNode(
                    'trajectory', parameter_overrides=overrides(base, cfg.traj_params), **kw)
            initial = cfg.initial
            if cfg.sim_indices and initial is None:
                t = base.get('trajectory', 'circle')
                ref = make_trajectory(t, base.get('waypoints_file', ''))
                initial = default_layout(ref, n, 0.2, random.Random(cfg.seed))
            for j in cfg.sim_indices:
                x, y, th = initial[j]
                self.sim_nodes.append(KheperaSim(
                    f'khepera_sim_{j}', parameter_overrides=overrides(
                        base, {'index': j, 'x': float(x), 'y': float(y), 'theta': float(th),
                               'seed': int(cfg.seed)}, cfg.sim_params), **kw))
            self.host_node = None
            if cfg.robot_host and cfg.robot_indices:
                # formation_ros.nodes.robot_host's classes: guarded robots, one shared
                # control-rate timer on the robot_host node
                from formation_ros.nodes.robot_host import HostedRobot, RobotHostNode
                self.host_node = RobotHostNode(parameter_overrides=overrides(
                    {'robots': list(robots), 'indices': list(cfg.robot_indices),
                     'use_sim_time': bool(cfg.common.get('use_sim_time', False))}), **kw)
            for j in cfg.robot_indices:
                role = LEADER if j == 0 else FOLLOWER
                name = robot_node_name(j)
                po = overrides(base, {'index': j}, cfg.robot_params)
                if self.host_node is not None:
                    node = HostedRobot(role, name, parameter_overrides=po,
                                       ticks=self.host_node.ticks, **kw)
                    self.host_node.hosted.append(node)
                else:
                    node = RobotNode(role, name, parameter_overrides=po, **kw)
                self.robot_nodes.append(node)
                if cfg.meter:
                    self.meters[robots[j]] = TickMeter(node)
        except BaseException:
            self.destroy()
            raise
        self.nodes = ([self.trajectory_node] if self.trajectory_node else []) + \
            self.sim_nodes + self.robot_nodes + ([self.host_node] if self.host_node else [])
        self.executor = make_executor(cfg.executor)
        for nd in self.nodes:
            self.executor.add_node(nd)

    def spin(self, until: Callable[[], bool], slice_s: float = 0.1,
             per_event: bool = True) -> None:
        """Spin the one executor until ``until()`` is true (checked at least every
        ``slice_s`` s, and after every event if ``per_event``) or the context shuts down.
        ``per_event`` False: whole slices inside the executor, as ``run_nodes`` spins."""
        from formation_ros.nodes.runtime import SpinWake

        ex = self.executor
        wake = None
        if not per_event:      # its steady timer ends a slice even when events never stop
            wake = SpinWake()
            wake.tick_on(self.nodes)
        while not until() and self.rclpy.ok():
            if wake is None:
                ex.spin_once(timeout_sec=slice_s)
            else:
                ex.spin_until_future_complete(wake.renew(), timeout_sec=slice_s)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        self.spin(lambda: time.monotonic() >= end, min(0.1, max(seconds, 0.0)))

    def align_sim_timers(self, offset_s: float = 0.0002) -> None:
        """Put every simulator's sample timer in phase with its sample instants.

        ``khepera_sim`` stamps samples at the exact instants ``k / mocap_rate`` but emits
        them when its timer fires, and an rclpy timer's phase is its creation time: a
        sample can wait up to a whole mocap period inside the simulator before it is
        published, which a real mocap system does not do. Resetting each timer just after
        an instant (``offset_s``) makes every sample leave at its stamp (+ the offset and
        the executor's wake-up delay). Wall clock only; a no-op with ``use_sim_time``."""
        sims = [s for s in self.sim_nodes if not s.get_parameter('use_sim_time').value]
        for period in sorted({s.period_ns for s in sims}):
            group = [s for s in sims if s.period_ns == period]
            now = time.time_ns()
            target = now - now % period + period + int(offset_s * NS)
            if target - now < 2_000_000:
                target += period
            while time.time_ns() < target - 1_000_000:
                time.sleep(0.0005)
            while time.time_ns() < target:
                pass
            for s in group:
                if s.timer is not None:         # None: driven by /clock (simulated time)
                    s.timer.reset()

    def start_trajectory(self) -> float | None:
        """Start the in-process trajectory now (as its ~/start service does)."""
        tn = self.trajectory_node
        if tn is None or tn.t_start is not None:
            return None
        return tn.start(tn._now())

    def shutdown_hooks(self) -> int:
        """Every robot node's zero command and ERROR status (on_shutdown), while every
        node in this process still exists. 0, or 1 if a hook failed."""
        from formation_ros.nodes.runtime import shutdown_hooks

        return shutdown_hooks(self.robot_nodes, 'host')

    def destroy(self) -> None:
        ex = getattr(self, 'executor', None)
        if ex is not None:
            try:
                ex.shutdown(timeout_sec=1.0)
            except Exception:  # noqa: BLE001
                pass
        for node in self.robot_nodes + self.sim_nodes + (
                [self.trajectory_node] if self.trajectory_node else []) + (
                [self.host_node] if getattr(self, 'host_node', None) else []):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may be gone already
                pass

    # ---- figures
    def save_meter(self, path: str | Path) -> None:
        save_meters(path, self.meters, self.robot_nodes)


def run_host(cfg: HostConfig, duration: float | None = None, args: Sequence[str] | None = None,
             ready: Callable[[Host], None] | None = None,
             stop: Callable[[], bool] | None = None, meter_path: str | None = None,
             start_after: float | None = None) -> int:
    """Init rclpy (no rclpy signal handlers), build the :class:`Host`, spin until SIGINT,
    SIGTERM, ``stop()`` or ``duration`` wall seconds, then the shutdown hooks, destroy,
    ``try_shutdown``. ``start_after``: start the in-process trajectory that many wall
    seconds after the nodes exist (its ``autostart`` should then be false). Returns the
    exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    from formation_ros.core.errors import FormationError
    from formation_ros.nodes.runtime import StopRequest  # the nodes' own SIGINT/SIGTERM handling

    rargs = list(args or [])
    if cfg.params_file:
        rargs = ['--ros-args', '--params-file', cfg.params_file] + (
            rargs[1:] if rargs[:1] == ['--ros-args'] else rargs)
    rclpy.init(args=['host'] + rargs, signal_handler_options=SignalHandlerOptions.NO)
    flag = StopRequest()
    flag.install()
    host = None
    code = 0
    try:
        try:
            host = Host(cfg)
        except FormationError as e:
            print(f'host: refused: {e}', file=sys.stderr)
            return 2
        print(f'host: {len(host.robot_nodes)} robot node(s), {len(host.sim_nodes)} '
              f"simulator(s){', trajectory' if host.trajectory_node else ''} in pid "
              f'{os.getpid()}, {cfg.executor} executor', flush=True)
        host.align_sim_timers()
        if ready is not None:
            ready(host)
        t0 = time.monotonic()
        started = start_after is None

        def done() -> bool:
            nonlocal started
            now = time.monotonic()
            if not started and now - t0 >= start_after:
                started = True
                host.start_trajectory()
            return bool(flag) or (stop is not None and stop()) or (
                duration is not None and now - t0 >= duration)

        host.spin(done, per_event=False)     # as formation_ros.nodes.runtime.run_nodes
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if host is not None:
            code = host.shutdown_hooks()
            if meter_path and host.meters:
                host.save_meter(meter_path)
            host.destroy()
        flag.restore()
        rclpy.try_shutdown()
    return code


def _kv(items: Sequence[str] | None) -> dict:
    out = {}
    for item in items or []:
        k, sep, v = item.partition(':=')
        if not sep or not k:
            raise SystemExit(f'host: want NAME:=VALUE, got {item!r}')
        out[k] = yaml.safe_load(v)
    return out


def config_from_args(a: argparse.Namespace, workdir: Path) -> HostConfig:
    from formation_ros.convoy.plan import default_params_file

    n = a.robots
    robots = [f'khepera{j}' for j in range(n)]
    common = {'use_sim_time': bool(a.use_sim_time)}
    traj = {}
    if a.circle_radius:
        wp = circle_waypoints(workdir / 'circle.yaml', a.circle_radius, a.path_speed)
        common.update(trajectory='waypoints', waypoints_file=str(wp))
    elif a.waypoints:
        common.update(trajectory='waypoints', waypoints_file=str(Path(a.waypoints).resolve()))
    robot_p, sim_p = {}, {}
    services = not a.no_param_services
    if a.lean:
        sim_p['mocap_rate'] = LEAN['mocap_rate']
        robot_p['guard_ahead'] = LEAN['guard_ahead']
        robot_p['telemetry_rate'] = LEAN['telemetry_rate']
        traj['publish_rate'] = LEAN['publish_rate']
        services = services and LEAN['param_services']
    common.update(_kv(a.set))
    robot_p.update(_kv(a.robot_set))
    sim_p.update(_kv(a.sim_set))
    traj.update(_kv(a.traj_set))
    if a.wait_start is not None:
        traj['autostart'] = False
    ridx = [] if a.sims_only else parse_indices(a.only, n)
    sidx = parse_indices(a.only, n) if (a.with_sim or a.sims_only) else []
    return HostConfig(robots=robots, robot_indices=ridx, sim_indices=sidx,
                      trajectory=a.with_trajectory, params_file=a.params_file or
                      default_params_file(), common=common, robot_params=robot_p,
                      sim_params=sim_p, traj_params=traj, seed=a.seed,
                      param_services=services, executor=a.executor, meter=bool(a.meter),
                      robot_host=a.robot_host)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog='host', description='Many robot nodes (and optionally '
                                 'their simulators and the trajectory) in one process with one '
                                 'executor.')
    ap.add_argument('--robots', type=int, required=True, help='robots in the convoy')
    ap.add_argument('--only', default=None, help='indices hosted here, e.g. 0,3-5 '
                    '(default all; none = only the trajectory)')
    ap.add_argument('--with-sim', action='store_true', help='also a khepera_sim per hosted robot')
    ap.add_argument('--sims-only', action='store_true', help='only the simulators, no robot nodes')
    ap.add_argument('--with-trajectory', action=argparse.BooleanOptionalAction, default=True,
                    help='the trajectory node in this process (default yes)')
    ap.add_argument('--wait-start', type=float, default=None, metavar='S',
                    help='hold the trajectory at its first point, start it S wall seconds '
                    'after the nodes exist (default: it starts at once); -1 = only by its '
                    '~/start service')
    ap.add_argument('--duration', type=float, default=None, help='wall seconds, then stop '
                    'as on SIGINT (default: until SIGINT/SIGTERM)')
    ap.add_argument('--params-file', default=None, help="default: the package's convoy.yaml")
    ap.add_argument('--set', action='append', metavar='NAME:=VALUE', help='every node')
    ap.add_argument('--robot-set', action='append', metavar='NAME:=VALUE', help='robot nodes')
    ap.add_argument('--sim-set', action='append', metavar='NAME:=VALUE', help='simulators')
    ap.add_argument('--traj-set', action='append', metavar='NAME:=VALUE', help='trajectory')
    ap.add_argument('--circle-radius', type=float, default=None,
                    help='trajectory: a circle of this radius [m] (a waypoint file)')
    ap.add_argument('--path-speed', type=float, default=2 * math.pi * 0.3 / 30.0,
                    help="speed on --circle-radius [m/s] (default the paper's 0.0628)")
    ap.add_argument('--waypoints', default=None, help='trajectory: this waypoint file')
    ap.add_argument('--use-sim-time', action='store_true')
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--lean', action='store_true', help='cut the message load with existing '
                    f'parameters: {LEAN}')
    ap.add_argument('--no-param-services', action='store_true',
                    help='no parameter or type-description services on the nodes')
    ap.add_argument('--executor', choices=('single', 'events'), default='single')
    ap.add_argument('--robot-host', action='store_true', help='the robot nodes as the '
                    'robot_host executable makes them (its HostedRobot and RobotHostNode: one '
                    'control-rate timer for all)')
    ap.add_argument('--meter', default=None, metavar='FILE.npz',
                    help="record each command's lateness and |x~| to FILE at exit")
    a = ap.parse_args(argv)
    if a.robots < 1:
        ap.error('--robots must be >= 1')
    if a.duration is not None and not a.duration > 0:
        ap.error('--duration must be > 0')
    return a


def main(argv: Sequence[str] | None = None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    workdir = Path(tempfile.mkdtemp(prefix='host-'))
    try:
        cfg = config_from_args(a, workdir)
    except ValueError as e:
        print(f'host: {e}', file=sys.stderr)
        return 2
    start_after = a.wait_start if (a.wait_start is not None and a.wait_start >= 0) else None
    try:
        return run_host(cfg, duration=a.duration, meter_path=a.meter, start_after=start_after)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
