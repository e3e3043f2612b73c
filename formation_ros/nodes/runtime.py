"""How every formation_ros node runs: the executor, the main loop, shutdown, simulated time.

:func:`run` is the shutdown idiom all nodes use. Jazzy's rclpy installs its own SIGINT and
SIGTERM handlers, and both shut the rclpy context down *inside the signal handler*, before
any of our code runs: a publish after that fails with "publisher's context is invalid", so
the robot would never get its zero command. :func:`run` therefore starts rclpy with
``SignalHandlerOptions.NO`` and installs Python handlers for SIGINT and SIGTERM that only
ask the spin loop to stop; the node's ``on_shutdown()`` hook then runs while the context is
still alive, and only after it the node is destroyed and the context shut down.
"""
from __future__ import annotations

import faulthandler
import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ..core.errors import FormationError
from .clock_watch import watch_clock
from .teardown import TEARDOWN_TIMEOUT, StopRequest, TeardownGuard

#: Wall seconds a node's own shutdown work (zero command and its acknowledgement, a
#: clock thread's join) may take before the teardown
HOOK_TIMEOUT = 3.0

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_REFUSED = 2

#: How often the spin loop returns to Python at the latest, so that a signal is acted
#: on even when no timer or message wakes the executor.
SPIN_SLICE = 0.1


class SpinWake:
    """Ends the executor's current slice of :func:`run_nodes` at once (after the callback
    that calls it): a node asked to stop (its ``shutdown`` parameter), or a signal through
    :meth:`from_signal`."""

    def __init__(self) -> None:
        self.future = Future()
        self._tick_node: Node | None = None     # the node whose timer ends the slices

    def __call__(self) -> None:
        if not self.future.done():
            self.future.set_result(True)

    def from_signal(self) -> None:
        """The signal handler's wake. The handler may have interrupted the holder of the
        future's lock (a non-reentrant Lock, taken in Python): it completes the future only
        if that lock is free, and otherwise leaves the slice to end within SPIN_SLICE."""
        lock = getattr(self.future, '_lock', None)
        if lock is None or not lock.acquire(blocking=False):
            return
        lock.release()
        self()

    def tick_on(self, nodes: Sequence[Node]) -> None:
        """A steady-clock timer of the first node that ends every slice within
        :data:`SPIN_SLICE`. The EventsExecutor checks a slice's timeout only while it
        waits for an event (rclpy's ``EventsQueue::RunUntil``), so a starved process whose
        queue never runs empty would not come back to check ``stop`` or its nodes'
        shutdown requests. Made again on another node if its node has gone."""
        if not nodes or self._tick_node is nodes[0]:
            return
        self._tick_node = nodes[0]
        nodes[0].create_timer(SPIN_SLICE, self, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def renew(self) -> Future:
        """A new future for the next slice (one per slice: an executor may add a done
        callback to it every time it spins on it)."""
        self.future = Future()
        return self.future


#: ``FORMATION_EXECUTOR=single|events`` picks the executor of every node process
EXECUTOR_ENV = 'FORMATION_EXECUTOR'
EXECUTORS = ('events', 'single')

__all__ = ['EXECUTORS', 'EXIT_ERROR', 'EXIT_OK', 'EXIT_REFUSED', 'HOOK_TIMEOUT', 'SPIN_SLICE',
           'TEARDOWN_TIMEOUT', 'HeldRepeats', 'StopRequest', 'TeardownGuard', 'index_from_args',
           'indexed_node_name', 'make_executor', 'now_sec', 'on_clock_advance',
           'repeat_last_while_held', 'repeat_while_held', 'run', 'run_nodes',
           'shutdown_hooks']


def now_sec(node: Node) -> float:
    """The node clock (ROS time; sim time with ``use_sim_time``) in float seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


# --------------------------------------------------------------------------- simulated time

def on_clock_advance(node: Node, callback: Callable[[], None]) -> bool:
    """On simulated time: call ``callback`` each time the node clock moves forward, from
    the ``/clock`` message that moves it (a jump callback of the clock), and return True.

    Timers on simulated time are not enough for lock step: under the EventsExecutor a
    ROS-time timer can miss a tick the clock is held at, and lock step then waits for an
    output that never comes. On wall time nothing is set up (False)."""
    if not node.get_parameter('use_sim_time').value:
        return False
    from rclpy.clock import JumpThreshold
    from rclpy.duration import Duration

    handle = node.get_clock().create_jump_callback(
        JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                      on_clock_change=False),
        post_callback=lambda _jump: callback())
    # the handle must outlive this call: the clock drops callbacks of collected handles
    node.__dict__.setdefault('_formation_jump_handles', []).append(handle)
    return True


def repeat_while_held(node: Node, publish: Callable[[], None], period: float = 0.2) -> None:
    """On simulated time: while the node clock stands still (a convoy in lock step waiting
    for a robot), call ``publish`` every ``period`` s of wall time, so that a subscriber
    that matched after the newest message went out still gets it. On wall time nothing
    is set up."""
    if not node.get_parameter('use_sim_time').value:
        return
    from rclpy.clock import Clock, ClockType

    clock = node.get_clock()
    seen = [None]

    def check() -> None:
        now = clock.now().nanoseconds
        if now != seen[0]:
            seen[0] = now               # time moved: not held
            return
        publish()

    node.create_timer(period, check, clock=Clock(clock_type=ClockType.STEADY_TIME))


class HeldRepeats:
    """A node's newest outputs, published again while simulated time is held."""

    def __init__(self, outputs: Callable[[], Iterable[tuple[Any, Any]]]):
        self.outputs = outputs
        self.count = 0          # how often they went out again

    def publish(self) -> None:
        """Each ``(publisher, message)`` of ``outputs()`` again (none before the first)."""
        sent = False
        for pub, msg in self.outputs():
            pub.publish(msg)
            sent = True
        self.count += sent


def repeat_last_while_held(node: Node, outputs: Callable[[], Iterable[tuple[Any, Any]]]
                           ) -> HeldRepeats:
    """:func:`repeat_while_held` for the usual case: while simulated time is held, the
    ``(publisher, message)`` pairs ``outputs()`` gives again. A lock-step clock, a follower
    or a monitor that matched late waits for exactly those messages, and would otherwise
    wait on a node that waits on it."""
    repeats = HeldRepeats(outputs)
    repeat_while_held(node, repeats.publish)
    return repeats


# --------------------------------------------------------------------------- executor

def make_executor(kind: str | None = None, context=None):
    """The executor nodes spin in, the one place it is chosen: ``kind`` ``events``
    (rclpy's EventsExecutor, a C++ event queue: no wait set rebuilt per wake-up; the
    lower latency and CPU, BENCHMARKS.md) or ``single`` (the SingleThreadedExecutor);
    None = :data:`EXECUTOR_ENV`, else ``events``."""
    kind = kind or os.environ.get(EXECUTOR_ENV, '') or 'events'
    kw = {} if context is None else {'context': context}
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(**kw)
    return SingleThreadedExecutor(**kw)


# --------------------------------------------------------------------------- node names

def index_from_args(args: Sequence[str] | None = None) -> int | None:
    """``N`` from the last ``-p index:=N`` (or ``--param``) among the ROS arguments
    (``sys.argv`` when ``args`` is None), or None: none given, not a plain integer, or a
    ``--params-file`` after it (a file read later sets the value). Followers and
    simulators name themselves after their index; with it at hand they need no probe node
    to read it (a node created and destroyed in the graph just before the real one)."""
    argv = list(sys.argv[1:] if args is None else args)
    value: int | None = None
    in_ros = False
    for i, tok in enumerate(argv):
        if tok == '--ros-args':
            in_ros = True
        elif tok == '--':
            in_ros = False
        elif in_ros and tok in ('-p', '--param') and i + 1 < len(argv):
            name, sep, text = argv[i + 1].partition(':=')
            if sep and name == 'index':
                value = int(text) if text.strip().lstrip('+-').isdigit() else None
        elif in_ros and tok == '--params-file':
            value = None
    return value


def indexed_node_name(name_of: Callable[[int], str], fallback: str, probe_default: int,
                      args: Sequence[str] | None = None, context=None) -> str:
    """``name_of(index)`` for the ``index`` parameter this process runs with, so that
    several followers or simulators get distinct node names (and parameter services);
    ``fallback`` for a negative or bad one (the real node reports it). The index comes
    from ``-p index:=N`` (:func:`index_from_args`) or else from a short-lived hidden probe
    node that reads the parameter as the real node will (default ``probe_default``)."""
    given = index_from_args(args)
    if given is None:
        probe = rclpy.create_node(f'_formation_{fallback}_probe', context=context,
                                  start_parameter_services=False, enable_rosout=False)
        try:
            given = probe.declare_parameter('index', probe_default).value
        except Exception:     # noqa: BLE001 - the real node reports the bad parameter
            given = None
        finally:
            probe.destroy_node()
    return name_of(given) if isinstance(given, int) and given >= 0 else fallback


# --------------------------------------------------------------------------- main loop

def run(node_factory: Callable[[], Node], args: Sequence[str] | None = None,
        prog: str | None = None) -> int:
    """Run one node until SIGINT, SIGTERM, an external shutdown or the node's own
    ``shutdown_requested`` (the ``shutdown`` parameter); returns the exit code.
    :func:`run_nodes` with a single node."""
    return run_nodes(lambda: [node_factory()], args, prog)


def run_nodes(nodes_factory: Callable[[], Sequence[Node]], args: Sequence[str] | None = None,
              prog: str | None = None, executor=None) -> int:
    """Run the nodes ``nodes_factory()`` makes on one executor (:func:`make_executor`
    unless ``executor`` is given) until SIGINT, SIGTERM or an external shutdown; a node
    whose ``shutdown_requested`` is set (the ``shutdown`` parameter) is stopped and removed
    alone, and the process ends when none is left. Returns the exit code.

    1. ``rclpy.init(args)`` without rclpy's signal handlers (see the module docstring);
    2. ``nodes_factory()``: a :class:`FormationError` or rclpy parameter error here is a
       refused configuration: one line on stderr naming the parameter, exit code 2;
    3. spin until a signal arrives (checked at least every :data:`SPIN_SLICE` s);
    4. :func:`shutdown_hooks` while the context is alive (robot nodes publish their zero
       commands and wait, bounded, for them to be acknowledged), ``destroy_node()``,
       ``rclpy.try_shutdown()`` under a :class:`TeardownGuard`; exit code 0.
    """
    prog = prog or Path(sys.argv[0]).name
    # SIGUSR1 prints every thread's Python stack to stderr, even while a thread is stuck
    # in C (rclpy, DDS): the convoy runner asks for it when a node never shows up.
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as e:  # bad --ros-args, unreadable params file: rcl says why
        print(f'{prog}: cannot start: {e}'.splitlines()[0], file=sys.stderr)
        return EXIT_REFUSED
    stop = StopRequest()
    stop.install()
    nodes: list[Node] = []
    code = EXIT_OK
    try:
        try:
            nodes = list(nodes_factory())
        except (FormationError, ParameterException) as e:
            print(f'{prog}: refused: {e}', file=sys.stderr)
            return EXIT_REFUSED
        if executor is None:
            executor = make_executor()
        wake = SpinWake()
        for node in nodes:
            watch_clock(node)     # on simulated time: one line saying whether /clock runs
            node.wake_spin = wake
            executor.add_node(node)
        # a signal ends the slice after the callback it interrupted, so that a second Ctrl-C
        # 20 ms later lands in the shutdown (ignored), not in a callback (KeyboardInterrupt)
        stop.wake = wake.from_signal
        wake.tick_on(nodes)
        # renewed before `stop` is read: a signal between the two completes this future,
        # and the slice spun on it ends at once
        future = wake.renew()
        while not stop and rclpy.ok() and nodes:
            # a slice of events inside the executor (the EventsExecutor's C++ loop), not a
            # Python round with these checks per event; a shutdown request or signal ends it
            executor.spin_until_future_complete(future, timeout_sec=SPIN_SLICE)
            done = [n for n in nodes if getattr(n, 'shutdown_requested', False)]
            if done and len(done) < len(nodes):
                code = max(code, shutdown_hooks(done, prog))
                for node in done:
                    nodes.remove(node)
                    executor.remove_node(node)
                    node.destroy_node()
                wake.tick_on(nodes)
            elif done:
                break
            future = wake.renew()
    except KeyboardInterrupt:
        pass
    except ExternalShutdownException:
        pass
    finally:
        stop.shutting_down()      # a second Ctrl-C from here on is ignored, not raised
        # armed before any shutdown work: Fast DDS's teardown deadlock can start while the
        # hook runs, in a thread that holds the GIL, and then nothing could arm it later
        guard = TeardownGuard(HOOK_TIMEOUT + TEARDOWN_TIMEOUT, EXIT_OK)
        code = max(code, shutdown_hooks(nodes, prog))
        if code != EXIT_OK:       # the exit code it must leave with, should it fire
            guard.cancel()
            guard = TeardownGuard(TEARDOWN_TIMEOUT, code)
        try:
            for node in nodes:
                try:
                    node.destroy_node()
                except Exception:  # noqa: BLE001 - the context may be gone already
                    pass
            rclpy.try_shutdown()      # signals stay ignored until the process has exited
        finally:
            guard.cancel()
    return code


def shutdown_hooks(nodes: Sequence[Node], prog: str) -> int:
    """Every node's shutdown work while the context is alive: first every node's
    ``send_shutdown()`` (or ``on_shutdown()``), so that all zero commands go out at once,
    then every ``wait_shutdown_acked()``, so the waits for acknowledgement overlap.
    EXIT_OK, or EXIT_ERROR if a hook failed or the context was already gone."""
    code = EXIT_OK
    waits = []
    for node in nodes:
        send = getattr(node, 'send_shutdown', None) or getattr(node, 'on_shutdown', None)
        if send is None:
            continue
        if not node.context.ok():
            print(f'{prog}: rclpy context already shut down, could not run the shutdown '
                  f'hook of {node.get_name()} (no zero command sent)', file=sys.stderr)
            code = EXIT_ERROR
            continue
        try:
            send()
        except Exception as e:  # noqa: BLE001 - report, keep stopping the others
            print(f'{prog}: shutdown hook of {node.get_name()} failed: {e!r}', file=sys.stderr)
            code = EXIT_ERROR
            continue
        wait = getattr(node, 'wait_shutdown_acked', None)
        if wait is not None and send != getattr(node, 'on_shutdown', None):
            waits.append((node, wait))
    for node, wait in waits:
        try:
            wait()
        except Exception as e:  # noqa: BLE001
            print(f'{prog}: shutdown hook of {node.get_name()} failed: {e!r}', file=sys.stderr)
            code = EXIT_ERROR
    return code
