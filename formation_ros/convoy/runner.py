"""The ``convoy`` runner's lifecycle: start the children, wait for discovery, start the
motion, follow the run, stop every child in order and report (:mod:`.results`)."""
from __future__ import annotations

import json
import os
import shutil
import signal
import tempfile
import time
from pathlib import Path

from formation_ros import contract

from . import discovery, results, verdict
from .monitor import Monitor
from .plan import make_plan
from .processes import Processes, child_argv, convoy_env
from .results import EXIT_FAIL, EXIT_OK

END_MARGIN = 0.2     # simulated seconds run past --duration so every stream covers the end
#: after simulated time has passed the end, wall seconds to wait for the monitor's data to
#: catch up (a robot that has stopped stepping is not waited for longer than this)
DRAIN_TIMEOUT = 5.0
#: mocap samples of each robot a recording holds before the start (its initial posture)
RECORD_BEFORE_START = 3


class Stop(Exception):
    """SIGINT or SIGTERM arrived: stop the convoy."""

    def __init__(self, signum: int):
        self.signum = signum


class Runner:
    """One convoy run of the arguments ``a`` (:func:`.cli.parse_args`)."""

    def __init__(self, a):
        self.a = a
        self.stop_signal: int | None = None
        self.t_wall0 = time.monotonic()
        self.t_motion_wall: float | None = None
        self.t_end_wall: float | None = None
        self.keep_logs = a.log_dir is not None
        self.log_dir = Path(a.log_dir) if a.log_dir else Path(tempfile.mkdtemp(prefix='convoy-'))
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.plan = make_plan(a, self.log_dir)
        self.participants = len(self.plan.children) + 1      # the children and this runner
        self.domain_given = 'ROS_DOMAIN_ID' in os.environ
        env, self.domain_lease, self.dds_profile = convoy_env(self.participants)
        self.procs = Processes(self.log_dir, env)
        self.failures: list[str] = []
        self.recorder = None
        self.estop_pub = None
        self.warned_others = False
        self.crashed: set[str] = set()
        self.result: dict = {}
        self.codes: dict[str, int] = {}

    def say(self, text: str) -> None:
        print(text, flush=True)

    def wall(self) -> float:
        return time.monotonic() - self.t_wall0

    def _on_signal(self, signum, frame):
        # only a flag: every wait loop checks it (check_children), so no exception is ever
        # raised from inside an rclpy call
        if self.stop_signal is None:
            self.stop_signal = signum

    def check_children(self) -> None:
        """Raise :class:`Stop` after SIGINT/SIGTERM, RuntimeError if a child exited."""
        if self.stop_signal is not None:
            raise Stop(self.stop_signal)
        bad = self.procs.crashed()
        if bad:
            for name, rc in bad:
                self.crashed.add(name)
                self.failures.append(f'{name} exited with code {rc} before the end')
            raise RuntimeError('a process of the convoy exited: ' + ', '.join(
                f'{n} (code {rc})' for n, rc in bad))

    def stop_children(self) -> None:
        self.codes.update(self.procs.stop_all(self.a.stop_timeout))

    def run(self) -> int:
        signal.signal(signal.SIGINT, self._on_signal)
        signal.signal(signal.SIGTERM, self._on_signal)
        node = ex = mon = None
        code = EXIT_FAIL
        try:
            results.announce(self)
            for c in self.plan.children:      # before rclpy starts its threads (fork safety)
                self.check_children()
                self.procs.start(c.name, child_argv(c, self.plan), c.group)
            node, ex, mon = self._start_ros()
            self._wait_discovery(node, ex, mon)
            self._start_motion(node, ex, mon)
            self._run_loop(ex, mon)
            self.stop_children()
            code = results.finish(self, mon, interrupted=False)
        except Stop:
            self.say(f'\nconvoy: {signal.Signals(self.stop_signal).name}: stopping')
            self.stop_children()
            if mon is not None and mon.t_start is not None:
                try:
                    results.finish(self, mon, interrupted=True)
                except Exception as e:  # noqa: BLE001 - partial data; still clean up
                    self.say(f'convoy: no table ({e})')
            code = 128 + self.stop_signal
        except RuntimeError as e:
            self.say(f'convoy: {e}')
            code = EXIT_FAIL
        finally:
            code = self._clean_up(node, ex, code)
        return code

    def _clean_up(self, node, ex, code: int) -> int:
        # a second Ctrl-C must not leave orphans: ignore signals until all are stopped
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        self.stop_children()
        unclean = {n: rc for n, rc in self.codes.items() if rc != 0 and n not in self.crashed}
        for n, rc in unclean.items():
            dumped = n in self.procs.dumped     # its stacks are the end of its log
            self.say(f'convoy: {n} did not exit cleanly (code {rc}'
                     + ('; it did not stop on SIGINT: its threads\' stacks end its log'
                        if dumped else '') + '); its last lines:\n'
                     + self.procs.tail(n, 60 if dumped else 15))
        if unclean and code == EXIT_OK:
            code = EXIT_FAIL
        for name in sorted(self.crashed):
            self.say(f'--- {name} (last lines of {self.procs.logs.get(name)}):\n'
                     + self.procs.tail(name))
        self.result['exit_codes'] = self.codes
        self.result['failures'] = self.failures
        self.result['exit'] = code
        if node is not None:
            try:
                self._close_recorder()
            except Exception as e:  # noqa: BLE001 - report it, still clean up
                self.say(f'convoy: closing the bag failed: {e}')
                self.failures.append('bag not closed')
                code = self.result['exit'] = EXIT_FAIL
        if self.a.json:
            Path(self.a.json).write_text(json.dumps(self.result, indent=2, default=float))
        if code == EXIT_OK and not self.keep_logs:
            shutil.rmtree(self.log_dir, ignore_errors=True)
        elif code != EXIT_OK:
            self.say(f'convoy: logs kept in {self.log_dir}')
        if node is not None:
            self._close_ros(node, ex, code)
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        return code

    # ---- ROS side
    def _start_ros(self):
        import rclpy
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.signals import SignalHandlerOptions

        from formation_ros.nodes.runtime import make_executor

        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.rclpy = rclpy
        node = Node('convoy_monitor', parameter_overrides=[
            Parameter('use_sim_time', value=self.plan.sim_time)])
        stamped = bool(self.plan.merged.get('cmd_vel_stamped', False))
        mon = Monitor(node, self.plan.robots, stamped=stamped,
                      progress=self.plan.paces_monitor(), cost=self.a.monitor_cost,
                      complete=not (self.a.lab or self.a.dropout))
        self.estop_pub = None
        if not self.plan.sim_time:
            from std_msgs.msg import Bool

            from formation_ros.nodes.estop import EstopRelay
            self.estop_pub = node.create_publisher(Bool, contract.ESTOP_TOPIC, contract.LATCHED_QOS)
            self.estop_pub.publish(Bool(data=True))
            # the nodes take the command topic volatile: the latched state reaches them
            self.estop_state = EstopRelay(node, None, contract.ESTOP_STATE_TOPIC)
            self.estop_state.command(True, force=True)
        if self.a.record:
            self.recorder = self._start_recorder(node)
        ex = make_executor()
        ex.add_node(node)
        return node, ex, mon

    def _start_recorder(self, node):
        try:
            from formation_ros.bag.record import Recorder
            from formation_ros.bag.writer import BagWriter
        except ImportError as e:
            raise RuntimeError(f'--record needs formation_ros.bag ({e})') from None
        out = Path(self.a.record)
        stamped = bool(self.plan.merged.get('cmd_vel_stamped', False))
        try:
            writer = BagWriter(out, custom_data={'formation_ros.robots': ','.join(self.plan.robots)})
        except Exception as e:  # noqa: BLE001 - BagError: exists, no parent folder
            raise RuntimeError(f'--record: {e}') from None
        self.say(f'convoy: recording to {out}')
        paced = self.plan.paces_on(contract.RECORD_PROGRESS_TOPIC)
        return Recorder(node, writer, self.plan.robots, cmd_vel_stamped=stamped,
                        include_clock=self.plan.sim_time,
                        progress_topic=contract.RECORD_PROGRESS_TOPIC if paced else '')

    def _close_recorder(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            n = sum(self.recorder.received.values())
            self.say(f'convoy: wrote {n} messages to {self.recorder.writer.path}')
            self.result['recorded_messages'] = n

    def _close_ros(self, node, ex, code: int) -> None:
        """The monitor's DDS teardown, last of all (the figures are out), bounded like every
        node's (nodes.runtime.TeardownGuard): this process exits with ``code`` regardless."""
        from formation_ros.nodes.runtime import TEARDOWN_TIMEOUT, TeardownGuard

        guard = TeardownGuard(TEARDOWN_TIMEOUT, code)
        try:
            ex.shutdown()
            node.destroy_node()
            self.rclpy.try_shutdown()
        finally:
            guard.cancel()

    def _spin(self, ex, seconds: float) -> None:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            ex.spin_once(timeout_sec=min(left, 0.05))

    def _wait(self, ex, done, deadline: float, why) -> None:
        """Spin until ``done()``; after the wall ``deadline`` RuntimeError ``why`` (a text,
        or a function that says it then)."""
        while not done():
            self.check_children()
            if time.monotonic() > deadline:
                raise RuntimeError(why() if callable(why) else why)
            self._spin(ex, 0.05)

    def _wait_discovery(self, node, ex, mon: Monitor) -> None:
        """Until every child node is seen with its key endpoints (:mod:`.discovery`) and
        every subscription of this monitor has a publisher."""
        want = discovery.expected_endpoints(self.plan)
        t0 = time.monotonic()
        deadline = t0 + self.a.startup_timeout
        last_note = 0.0
        restarted: list[str] = []
        while True:
            self.check_children()
            lacking = discovery.lacking(node, want)
            unmatched = mon.unmatched()
            extra = discovery.other_publishers(node, self.plan)
            if extra and not self.warned_others:
                self.warned_others = True
                self.say(f'convoy: WARNING: more publishers than this convoy has on {extra}: '
                         'another convoy in this ROS_DOMAIN_ID? Its robots and clock would mix '
                         'with these.')
                self.result['other_publishers'] = extra
            if not lacking and not unmatched:
                self.say(f'convoy: all {len(want)} processes up and discovered '
                         f'({self.wall():.1f} s)')
                return
            unseen = [n for n, w in sorted(lacking.items())
                      if w == 'not seen' and n not in restarted and n in self.procs.procs]
            if (unseen and self.a.restart_unseen > 0
                    and time.monotonic() - t0 > self.a.restart_unseen
                    and time.monotonic() < deadline):
                # a process that is up but that nobody discovers: a new process (a new DDS
                # participant) costs a few seconds; what the old one shows is printed first
                self.say(f'convoy: WARNING: {unseen} not discovered after '
                         f'{time.monotonic() - t0:.0f} s; restarting them once'
                         + discovery.why_unseen(self.procs, unseen, node, want))
                for n in unseen:
                    code = self.procs.restart(n, self.a.stop_timeout)
                    self.say(f'convoy: {n} restarted (the old process exited with {code})')
                restarted += unseen
                self.result['restarted'] = list(restarted)
            if time.monotonic() > deadline:
                self.failures.append('discovery timed out')
                raise RuntimeError(
                    f'discovery timed out after {self.a.startup_timeout:g} s: '
                    + '; '.join(f'{n}: {w}' for n, w in sorted(lacking.items()))
                    + (f'; nothing published yet on {unmatched}' if unmatched else '')
                    + discovery.why_unseen(self.procs, sorted(lacking), node, want))
            if time.monotonic() - last_note > 5.0 and self.wall() > 5.0 and not self.a.quiet:
                last_note = time.monotonic()
                self.say(f'convoy: waiting for {len(lacking)} node(s) {sorted(lacking)[:4]} '
                         f'and {len(unmatched)} topic(s) ({self.wall():.0f} s)')
            self._spin(ex, 0.1)

    def _wait_recorder_poses(self, ex, deadline: float) -> None:
        """With --record on wall clock, the bag starts with every robot at rest: wait until
        the recorder has each robot's first mocap samples (its subscriptions can match
        after discovery has seen the nodes). On simulated time nothing moves before the
        clock starts, and the simulators publish on the clock."""
        if self.recorder is None or self.plan.sim_time:
            return
        topics = [contract.mocap_topic(r) for r in self.plan.robots]

        def short() -> list[str]:
            return [t for t in topics if self.recorder.received.get(t, 0) < RECORD_BEFORE_START]
        self._wait(ex, lambda: not short(), deadline,
                   lambda: f'--record: fewer than {RECORD_BEFORE_START} mocap samples '
                   f'recorded yet on {short()}')

    def _start_motion(self, node, ex, mon: Monitor) -> None:
        """Unpause the clock (simulated time) or call the trajectory's start service (wall)."""
        deadline = time.monotonic() + 30.0
        self._wait_recorder_poses(ex, deadline)
        if self.plan.sim_time:
            from rclpy.parameter import Parameter
            from rclpy.parameter_client import AsyncParameterClient
            client = AsyncParameterClient(node, 'sim_clock')
            self._wait(ex, client.services_are_ready, deadline,
                       "the sim_clock's parameter service never appeared")
            fut = client.set_parameters([Parameter('paused', value=False)])
            what = 'start the clock'
        else:
            from std_srvs.srv import Trigger

            # the robots are held by the e-stop (latched, sent at start-up) so that they
            # stay at their initial postures until the trajectory starts, as with
            # simulated time; wait until each one reports it
            def loose() -> list[str]:
                return [r for r, (_, msg) in zip(self.plan.robots, mon.status) if 'e-stop' not in msg]
            self._wait(ex, lambda: not loose(), deadline,
                       lambda: f'robots not held by the e-stop: {loose()}')
            cli = node.create_client(Trigger, contract.START_SERVICE)
            self._wait(ex, cli.service_is_ready, deadline,
                       "the trajectory's ~/start service never appeared")
            fut = cli.call_async(Trigger.Request())
            what = 'start the trajectory'
        # the reference in motion answers too (a loaded run's clock ran; the reply was lost)
        self._wait(ex, lambda: fut.done() or mon.t_start is not None, deadline, f'could not {what}: no answer')
        if self.estop_pub is not None:
            from std_msgs.msg import Bool
            self.estop_pub.publish(Bool(data=False))     # release: the run begins
            self.estop_state.command(False, force=True)
            mon.faults = [0] * len(mon.faults)           # the e-stop hold is not a fault
        self.t_motion_wall = time.monotonic()
        self.say(f'convoy: {what}: go ({self.wall():.1f} s)')

    def _run_loop(self, ex, mon: Monitor) -> None:
        a = self.a
        first_deadline = time.monotonic() + max(a.start_timeout, 10.0 / a.speed)
        # a generous bound on the whole run: it must not hang if simulated time stalls
        run_deadline = time.monotonic() + 3.0 * a.duration / a.speed + 120.0
        next_print = time.monotonic() + 1.0
        while True:
            self._spin(ex, 0.1)
            self.check_children()
            now_wall = time.monotonic()
            if mon.t_start is None or not all(mon.desired):
                if now_wall > first_deadline:
                    silent = [r for r, d in zip(self.plan.robots, mon.desired) if not d]
                    self.failures.append('convoy did not form')
                    why = [f'no control output from {silent}'] if silent else []
                    if mon.t_start is None:
                        # in lock step the clock waits at the first step for every robot
                        why.append('no reference in motion')
                    raise RuntimeError('the convoy did not start: ' + '; '.join(why)
                                       + results.why_silent(self, mon, silent))
            elif mon.now() - mon.t_start >= a.duration + END_MARGIN:    # past the end
                self.t_end_wall = now_wall
                self._drain(ex, mon)
                return
            if now_wall > run_deadline:
                why, broken = verdict.unfinished(self.procs.logs.get('sim_clock'), self.plan.robots,
                                                 mon.t_start, mon.now(), a.duration)
                self.failures += ['run stalled'] + ['lock step broke'] * bool(broken)
                self.result['lock_step_broken'] = broken
                raise RuntimeError('the run stalled: simulated time did not reach the end' + why)
            if not a.quiet and now_wall >= next_print:
                next_print += 1.0
                self.say(results.progress_line(self, mon))

    def _drain(self, ex, mon: Monitor) -> None:
        """Simulated time has passed the end; spin until this monitor has every robot's
        steps up to it too. A monitor paced by the clock is at most a step behind; one
        that is not (``--no-pace``, wall clock) can be seconds behind on a loaded
        machine, and its figures would miss the end of the run. A robot that stopped
        stepping is waited for until no data has come for DRAIN_TIMEOUT wall seconds."""
        target = mon.t_start + self.a.duration + 0.5 * END_MARGIN
        last, since = mon.data_time(), time.monotonic()
        while mon.data_time() < target:
            self._spin(ex, 0.05)
            self.check_children()
            now = time.monotonic()
            if mon.data_time() != last:
                last, since = mon.data_time(), now
            elif now - since > DRAIN_TIMEOUT:
                self.say(f"convoy: the monitor's data stops at t="
                         f'{last - mon.t_start:.2f} s, not the end of the run')
                break
        self._spin(ex, 0.05)     # what else of the last step is on its way
        self.result['drain_wall_s'] = round(time.monotonic() - self.t_end_wall, 3)
