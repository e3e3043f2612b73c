"""The bounded end of a node's life: :class:`TeardownGuard` (a DDS teardown that hangs
still exits) and :class:`StopRequest` (SIGINT/SIGTERM ask once; during shutdown further
signals are ignored, so a second Ctrl-C cannot interrupt the zero command or the teardown
with a KeyboardInterrupt traceback; the guard bounds how long that takes).

libc is resolved once, at import: ``ctypes.util.find_library`` runs ``/sbin/ldconfig -p``
in a subprocess, which at shutdown would be one more child to interrupt (and to leave as a
zombie).
"""
from __future__ import annotations

import ctypes
import faulthandler
import signal
import sys
from typing import Any, Callable


def _load_libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith('linux'):
        return None
    for name in ('libc.so.6', None):     # None: the symbols already in the process
        try:
            return ctypes.CDLL(name, use_errno=True)
        except OSError:
            continue
    return None


LIBC = _load_libc()


class StopRequest:
    """SIGINT/SIGTERM handler: the first signal asks the spin loop to stop; a second one
    while the node still spins raises KeyboardInterrupt (the user insists), which
    :func:`~formation_ros.nodes.runtime.run` handles the same way. After
    :meth:`shutting_down` both signals are ignored (``SIG_IGN``, which Python's own
    finalization keeps, so a late Ctrl-C cannot kill the process with -2 either): the
    shutdown that follows (zero command, teardown) is bounded by :class:`TeardownGuard`."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}
        # called on the first signal (run_nodes: end the spin slice); must be signal-safe
        self.wake: Callable[[], None] | None = None

    def __bool__(self) -> bool:
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        if self.wake is not None:
            self.wake()

    def install(self) -> None:
        for s in self.SIGNALS:
            self._old[s] = signal.signal(s, self._handle)

    def shutting_down(self) -> None:
        """From now on SIGINT and SIGTERM are ignored: the node is already stopping."""
        for s in self.SIGNALS:
            self._old.setdefault(s, signal.getsignal(s))
            signal.signal(s, signal.SIG_IGN)

    def restore(self) -> None:
        """Back to the previous handlers (after the teardown)."""
        for s, h in self._old.items():
            try:
                signal.signal(s, h)
            except (TypeError, ValueError):
                pass
        self._old.clear()


#: Wall seconds the DDS teardown of a node (destroy_node, rclpy shutdown) may take
#: before the process leaves anyway; it normally takes well under 0.5 s.
TEARDOWN_TIMEOUT = 4.0


class TeardownGuard:
    """Bounds the DDS teardown that follows a node's own shutdown work.

    Fast DDS 2.14 (Jazzy's) can deadlock while it destroys a participant: the main thread
    waits in ``DomainParticipant::set_listener`` for a discovery callback that waits for a
    lock the main thread holds. It happens when other participants leave at the same
    moment (a convoy stopped at once), and the process then spins at 100 % CPU forever.
    The stuck thread holds the GIL, so no Python thread can help. So this guard arms, in
    C: faulthandler prints every thread's stack at
    ``timeout - 1`` s, and a POSIX timer whose expiry calls ``_exit(code)`` from a thread
    of libc's own (``SIGEV_THREAD``) at ``timeout`` s, with the exit code the node had
    earned (its zero command was already sent and acknowledged). :meth:`cancel` disarms
    both. Where that timer is not available, faulthandler exits with status 1 instead.
    """

    def __init__(self, timeout: float, code: int):
        self._timer = None
        for f in (sys.stdout, sys.stderr):     # _exit does not flush Python's buffers
            try:
                f.flush()
            except (OSError, ValueError, AttributeError):
                pass
        faulthandler.dump_traceback_later(max(timeout - 1.0, 0.5), exit=False)
        try:
            self._timer = _exit_timer(timeout, code)
        except (OSError, AttributeError, ValueError):
            faulthandler.cancel_dump_traceback_later()
            faulthandler.dump_traceback_later(timeout, exit=True)

    def cancel(self) -> None:
        faulthandler.cancel_dump_traceback_later()
        if self._timer is not None:
            libc, tid = self._timer
            libc.timer_delete(tid)
            self._timer = None


def _exit_timer(seconds: float, code: int):
    """A POSIX timer (CLOCK_MONOTONIC, SIGEV_THREAD) that runs libc's ``_exit(code)``
    after ``seconds``; returns (libc, timer id) for ``timer_delete``."""
    class SigVal(ctypes.Union):
        _fields_ = [('sival_int', ctypes.c_int), ('sival_ptr', ctypes.c_void_p)]

    class ThreadNotify(ctypes.Structure):
        _fields_ = [('function', ctypes.c_void_p), ('attribute', ctypes.c_void_p)]

    class Un(ctypes.Union):
        _fields_ = [('pad', ctypes.c_int * 12), ('tid', ctypes.c_int), ('thread', ThreadNotify)]

    class SigEvent(ctypes.Structure):
        _fields_ = [('value', SigVal), ('signo', ctypes.c_int), ('notify', ctypes.c_int),
                    ('un', Un)]

    class TimeSpec(ctypes.Structure):
        _fields_ = [('sec', ctypes.c_long), ('nsec', ctypes.c_long)]

    class ITimerSpec(ctypes.Structure):
        _fields_ = [('interval', TimeSpec), ('value', TimeSpec)]

    libc = LIBC
    if libc is None:
        raise OSError('POSIX timers with SIGEV_THREAD: Linux only here')
    ev = SigEvent()
    ev.notify = 2                               # SIGEV_THREAD
    ev.value.sival_int = int(code)
    ev.un.thread.function = ctypes.cast(libc._exit, ctypes.c_void_p).value
    tid = ctypes.c_void_p()
    if libc.timer_create(1, ctypes.byref(ev), ctypes.byref(tid)) != 0:    # CLOCK_MONOTONIC
        raise OSError(ctypes.get_errno(), 'timer_create')
    spec = ITimerSpec()
    spec.value.sec = int(seconds)
    spec.value.nsec = int((seconds - int(seconds)) * 1e9)
    if libc.timer_settime(tid, 0, ctypes.byref(spec), None) != 0:
        err = ctypes.get_errno()
        libc.timer_delete(tid)
        raise OSError(err, 'timer_settime')
    return libc, tid
