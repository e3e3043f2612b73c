"""What every formation_ros node shares: QoS, time stamps, parameters and the main loop.

QoS (``docs/interfaces.md``):

- :data:`SENSOR_QOS` for mocap input (``qos_profile_sensor_data``: best effort, depth 5),
  which matches both best-effort and reliable mocap publishers;
- :data:`RELIABLE_QOS` (depth 10) for commands, delays and everything else;
- :data:`REFERENCE_QOS` (reliable, depth 50) for ``/formation/reference``;
- :data:`LATCHED_QOS` (reliable, transient local, depth 1) for the e-stop and the
  desired path, so a late joiner gets the last value.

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
import math
import signal
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)
from rclpy.signals import SignalHandlerOptions

from ..core.errors import FormationError, ParameterError
from .clock_watch import watch_clock
from .teardown import TEARDOWN_TIMEOUT, StopRequest, TeardownGuard  # noqa: F401 - re-exported

#: Wall seconds a node's own shutdown work (zero command and its acknowledgement, a
#: clock thread's join) may take before the teardown; the robot nodes' takes 0.7 s at most
HOOK_TIMEOUT = 3.0

SENSOR_QOS = qos_profile_sensor_data
RELIABLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
REFERENCE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                           reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_REFUSED = 2


# --------------------------------------------------------------------------- time

def stamp_to_sec(stamp: Time) -> float:
    """A ``builtin_interfaces/Time`` as float seconds (nanoseconds · 1e-9)."""
    return (stamp.sec * 1_000_000_000 + stamp.nanosec) * 1e-9


def sec_to_stamp(t: float, out: Time | None = None) -> Time:
    """Float seconds as a ``builtin_interfaces/Time``, written into ``out`` if given."""
    ns = int(round(t * 1e9))
    if out is None:
        out = Time()
    out.sec, out.nanosec = divmod(ns, 1_000_000_000)
    return out


def now_sec(node: Node) -> float:
    """The node clock (ROS time; sim time with ``use_sim_time``) in float seconds."""
    return node.get_clock().now().nanoseconds * 1e-9


# --------------------------------------------------------------------------- parameters

Check = Callable[[Any], Any]


def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"must be a number, got {v!r}")
    return float(v)


def positive(v: Any) -> float:
    """A finite number > 0."""
    x = _number(v)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"must be a finite number > 0, got {v!r}")
    return x


def non_negative(v: Any) -> float:
    """A finite number >= 0."""
    x = _number(v)
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f"must be a finite number >= 0, got {v!r}")
    return x


def any_number(v: Any) -> float:
    """Any finite number."""
    x = _number(v)
    if not math.isfinite(x):
        raise ValueError(f"must be finite, got {v!r}")
    return x


def one_of(*choices: str) -> Check:
    def check(v: Any) -> str:
        if v not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}, got {v!r}")
        return v
    check.choices = choices  # type: ignore[attr-defined]
    return check


def int_at_least(lo: int) -> Check:
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"must be an integer >= {lo}, got {v!r}")
        return v
    return check


def name_list(v: Any) -> list[str]:
    """A non-empty list of distinct, non-empty names."""
    names = list(v)
    if not names or any(not isinstance(n, str) or not n.strip() for n in names):
        raise ValueError(f"must be a non-empty list of non-empty names, got {names!r}")
    if len(set(names)) != len(names):
        raise ValueError(f"names must be distinct, got {names!r}")
    return names


def any_value(v: Any) -> Any:
    return v


@dataclass
class Param:
    """One declared parameter: its default, description, check and descriptor range.

    ``check`` returns the (coerced) value or raises ``ValueError`` with the reason; the
    reason is reported with the parameter's name at start and as the refusal reason of a
    runtime update. ``lo``/``hi`` also go into the descriptor (FloatingPointRange or
    IntegerRange), where tools show them and rclpy enforces them. Floating-point
    parameters accept integers too (``k_a: 3`` in a YAML file means 3.0).
    """

    name: str
    default: Any
    description: str
    check: Check = any_value
    lo: float | int | None = None
    hi: float | int | None = None
    read_only: bool = False
    constraints: str = ""

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        cons = self.constraints
        choices = getattr(self.check, "choices", None)
        if choices and not cons:
            cons = "one of: " + ", ".join(choices)
        d.additional_constraints = cons
        dv = self.default
        if isinstance(dv, bool):
            d.type = ParameterType.PARAMETER_BOOL
        elif isinstance(dv, int):
            d.type = ParameterType.PARAMETER_INTEGER
            if self.lo is not None or self.hi is not None:
                d.integer_range = [IntegerRange(
                    from_value=int(self.lo if self.lo is not None else -2**62),
                    to_value=int(self.hi if self.hi is not None else 2**62), step=0)]
        elif isinstance(dv, float):
            # dynamic typing so that an integer in a YAML file is accepted (checked by
            # ``check``); rclpy still applies the range to double values.
            d.type = ParameterType.PARAMETER_DOUBLE
            d.dynamic_typing = True
            if self.lo is not None or self.hi is not None:
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo if self.lo is not None else -1e300),
                    to_value=float(self.hi if self.hi is not None else 1e300), step=0.0)]
        elif isinstance(dv, str):
            d.type = ParameterType.PARAMETER_STRING
        elif isinstance(dv, (list, tuple)):
            if not dv:
                # an empty default means "not given": a YAML or -p list of any type replaces it
                d.dynamic_typing = True
            elif all(isinstance(x, str) for x in dv):
                d.type = ParameterType.PARAMETER_STRING_ARRAY
            elif all(isinstance(x, float) for x in dv):
                d.type = ParameterType.PARAMETER_DOUBLE_ARRAY
            else:
                d.type = ParameterType.PARAMETER_INTEGER_ARRAY
        return d

    def validate(self, value: Any) -> Any:
        """The checked value, or :class:`ParameterError` naming the parameter."""
        try:
            v = self.check(value)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if self.lo is not None and v < self.lo:
                    raise ValueError(f"must be >= {self.lo}, got {value!r}")
                if self.hi is not None and v > self.hi:
                    raise ValueError(f"must be <= {self.hi}, got {value!r}")
        except ValueError as e:
            raise ParameterError(f"parameter '{self.name}': {e}") from None
        return v


@dataclass
class _Listener:
    names: frozenset
    apply: Callable[[dict], None]
    validate: Callable[[dict], None] | None = None


class ParameterSet:
    """Declares ``params`` on ``node`` with descriptors and validates them at once.

    Any bad value raises :class:`ParameterError` naming the parameter (the caller lets it
    end the node: :func:`run` prints it and exits with code 2). Afterwards, runtime updates
    go through the same checks in an on-set-parameters callback: a bad value is refused
    with the reason and the running values stay as they were. Listeners registered with
    :meth:`on_change` validate a whole candidate set (e.g. all gains together) and then
    apply it after rclpy has stored the new values.
    """

    def __init__(self, node: Node, params: Iterable[Param]):
        self._node = node
        self._specs: dict[str, Param] = {}
        self.values: dict[str, Any] = {}
        self._listeners: list[_Listener] = []
        for p in params:
            self._specs[p.name] = p
            try:
                value = node.declare_parameter(p.name, p.default, p.descriptor()).value
            except ParameterException as e:
                raise ParameterError(f"parameter '{p.name}': {e}") from None
            self.values[p.name] = p.validate(value)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def on_change(self, names: Iterable[str], apply: Callable[[dict], None],
                  validate: Callable[[dict], None] | None = None) -> None:
        """Call ``validate(candidate)`` before and ``apply(values)`` after an update that
        touches any of ``names``; both get the full value dict."""
        self._listeners.append(_Listener(frozenset(names), apply, validate))

    def _candidate(self, params: Sequence[rclpy.parameter.Parameter]) -> tuple[dict, set]:
        cand = dict(self.values)
        changed = set()
        for prm in params:
            spec = self._specs.get(prm.name)
            if spec is None:
                continue
            cand[prm.name] = spec.validate(prm.value)
            changed.add(prm.name)
        return cand, changed

    def _on_set(self, params) -> SetParametersResult:
        try:
            cand, changed = self._candidate(params)
            for li in self._listeners:
                if li.validate is not None and li.names & changed:
                    li.validate(cand)
        except FormationError as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        cand, changed = self._candidate(params)
        self.values = cand
        for li in self._listeners:
            if li.names & changed:
                li.apply(cand)


# --------------------------------------------------------------------------- main loop

def on_clock_advance(node: Node, callback: Callable[[], None]) -> bool:
    """On simulated time: call ``callback`` each time the node clock moves forward, from
    the ``/clock`` message that moves it (a jump callback of the clock), and return True.

    Timers on simulated time are not enough for lock step: under rclpy's EventsExecutor a
    ROS-time timer sometimes did not fire at a tick at all while the clock was held there
    (every robot then waited for the trajectory's reference of that instant, and the clock
    for the robots, until lock step let go). On wall time nothing is set up (False)."""
    if not node.get_parameter("use_sim_time").value:
        return False
    from rclpy.clock import JumpThreshold
    from rclpy.duration import Duration

    handle = node.get_clock().create_jump_callback(
        JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None,
                      on_clock_change=False),
        post_callback=lambda _jump: callback())
    # the handle must outlive this call: the clock drops callbacks of collected handles
    node.__dict__.setdefault("_formation_jump_handles", []).append(handle)
    return True


def repeat_while_held(node: Node, publish: Callable[[], None], period: float = 0.2) -> None:
    """On simulated time: while the node clock stands still (a convoy in lock step waiting
    for a robot), call ``publish`` every ``period`` s of wall time. It publishes the newest
    message again (if it has one), so a subscriber that matched after that message went
    out still gets it. A clock that never holds never
    triggers it; on wall time nothing is set up."""
    if not node.get_parameter("use_sim_time").value:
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


def make_executor(node: Node | None = None):
    """The executor a node spins in: rclpy's EventsExecutor (a C++ event queue: no wait
    set rebuilt per wake-up), on wall time and on simulated time alike.

    On wall time, mocap-to-command latency is 1.1-1.5x a bare relay against 1.6-2.5x with
    the SingleThreadedExecutor (BENCHMARKS.md). On simulated time the paper's 60 s circle
    at 4x took 43 s of CPU and ran at 3.0x with the SingleThreadedExecutor, 24 s and 4.0x
    with this one; its references, diagnostics and robot steps kept their rates exactly
    (50, 1 and 50 per simulated second; checked from a recorded bag). ``node`` is
    accepted for callers that pick per node. ``FORMATION_EXECUTOR=single|events`` forces
    one or the other.
    """
    import os

    kind = os.environ.get("FORMATION_EXECUTOR", "") or "events"
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return SingleThreadedExecutor()


#: How often the spin loop returns to Python at the latest, so that a signal is acted
#: on even when no timer or message wakes the executor.
SPIN_SLICE = 0.1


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
        if tok == "--ros-args":
            in_ros = True
        elif tok == "--":
            in_ros = False
        elif in_ros and tok in ("-p", "--param") and i + 1 < len(argv):
            name, sep, text = argv[i + 1].partition(":=")
            if sep and name == "index":
                value = int(text) if text.strip().lstrip("+-").isdigit() else None
        elif in_ros and tok == "--params-file":
            value = None
    return value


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
        print(f"{prog}: cannot start: {e}".splitlines()[0], file=sys.stderr)
        return EXIT_REFUSED
    stop = StopRequest()
    stop.install()
    nodes: list[Node] = []
    code = EXIT_OK
    try:
        try:
            nodes = list(nodes_factory())
        except (FormationError, ParameterException) as e:
            print(f"{prog}: refused: {e}", file=sys.stderr)
            return EXIT_REFUSED
        if executor is None:
            executor = make_executor()
        for node in nodes:
            watch_clock(node)     # on simulated time: one line saying whether /clock runs
            executor.add_node(node)
        while not stop and rclpy.ok() and nodes:
            executor.spin_once(timeout_sec=SPIN_SLICE)
            done = [n for n in nodes if getattr(n, "shutdown_requested", False)]
            if done and len(done) < len(nodes):
                code = max(code, shutdown_hooks(done, prog))
                for node in done:
                    nodes.remove(node)
                    executor.remove_node(node)
                    node.destroy_node()
            elif done:
                break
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
        send = getattr(node, "send_shutdown", None) or getattr(node, "on_shutdown", None)
        if send is None:
            continue
        if not node.context.ok():
            print(f"{prog}: rclpy context already shut down, could not run the shutdown "
                  f"hook of {node.get_name()} (no zero command sent)", file=sys.stderr)
            code = EXIT_ERROR
            continue
        try:
            send()
        except Exception as e:  # noqa: BLE001 - report, keep stopping the others
            print(f"{prog}: shutdown hook of {node.get_name()} failed: {e!r}", file=sys.stderr)
            code = EXIT_ERROR
            continue
        wait = getattr(node, "wait_shutdown_acked", None)
        if wait is not None and send != getattr(node, "on_shutdown", None):
            waits.append((node, wait))
    for node, wait in waits:
        try:
            wait()
        except Exception as e:  # noqa: BLE001
            print(f"{prog}: shutdown hook of {node.get_name()} failed: {e!r}", file=sys.stderr)
            code = EXIT_ERROR
    return code


def param_values(specs: Iterable[Param]) -> Mapping[str, Any]:
    """The defaults of ``specs`` (for documentation and tests)."""
    return {p.name: p.default for p in specs}


def param_table(specs: Iterable[Param]) -> str:
    """A Markdown table of ``specs`` (docs/nodes.md is generated from the nodes' specs)."""
    rows = ["| parameter | default | range | runtime | description |",
            "|---|---|---|---|---|"]
    for p in specs:
        rng = ""
        if p.lo is not None or p.hi is not None:
            rng = f"[{'' if p.lo is None else p.lo}, {'' if p.hi is None else p.hi}]"
        choices = getattr(p.check, "choices", None)
        if choices:
            rng = " \\| ".join(choices)
        default = p.default
        if isinstance(default, bool):
            default = str(default).lower()
        elif default == "":
            default = '""'
        elif isinstance(default, list):
            default = "[" + ", ".join(map(str, default)) + "]"
        desc = (p.description + (f" ({p.constraints})" if p.constraints else "")).replace("|", "\\|")
        rows.append(f"| `{p.name}` | `{default}` | {rng} | "
                    f"{'read-only' if p.read_only else 'yes'} | {desc} |")
    return "\n".join(rows) + "\n"
