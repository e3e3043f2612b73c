"""nodes.runtime.TeardownGuard: a DDS teardown that hangs holding the GIL (Fast DDS 2.14's
participant-destruction deadlock) ends with the node's own exit code after the timeout,
with every thread's stack printed first; a teardown that finishes disarms it. Real
processes; the hang is a C call that keeps the GIL (ctypes.PyDLL)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

HANG = """
import ctypes, ctypes.util, sys, threading, time
from formation_ros.nodes.runtime import TeardownGuard
hold = ctypes.PyDLL(ctypes.util.find_library("c"))   # calls keep the GIL
t = threading.Thread(target=lambda: (time.sleep(0.8), print("python thread ran", flush=True)),
                     daemon=True)
t.start()
guard = TeardownGuard(float(sys.argv[1]), int(sys.argv[2]))
hold.sleep(30)                                        # stuck in C, GIL held
print("not reached", flush=True)
"""

DONE = """
import sys, time
from formation_ros.nodes.runtime import TeardownGuard
guard = TeardownGuard(1.0, 0)
guard.cancel()
time.sleep(2.0)
print("finished", flush=True)
sys.exit(3)
"""


def _run(code: str, *argv: str):
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, '-c', code, *argv], capture_output=True, text=True,
                       timeout=60, env=dict(os.environ, PYTHONPATH=ROOT))
    return p, time.monotonic() - t0


def test_a_teardown_stuck_with_the_gil_exits_with_the_nodes_code():
    p, wall = _run(HANG, '1.5', '0')
    assert p.returncode == 0, p.stderr
    assert wall < 20, wall                       # not the 30 s the C call would take
    assert 'not reached' not in p.stdout
    assert 'python thread ran' not in p.stdout   # the GIL was held: only C could act
    assert 'Timeout' in p.stderr and 'File' in p.stderr, p.stderr  # the stacks, first


def test_the_exit_code_is_the_one_given():
    p, _ = _run(HANG, '1.0', '5')
    assert p.returncode == 5, p.stderr


def test_a_cancelled_guard_does_nothing():
    p, wall = _run(DONE)
    assert p.returncode == 3 and 'finished' in p.stdout, p.stderr
    assert 'Timeout' not in p.stderr
    assert wall >= 2.0


def test_libc_is_resolved_at_import_not_at_shutdown(monkeypatch):
    """find_library runs ``/sbin/ldconfig -p`` in a subprocess: never at shutdown."""
    import ctypes.util

    from formation_ros.nodes import teardown

    def spawns(name):
        raise AssertionError(f'find_library({name!r}) called at shutdown')

    monkeypatch.setattr(ctypes.util, 'find_library', spawns)
    guard = teardown.TeardownGuard(30.0, 0)
    assert guard._timer is not None           # the POSIX timer was armed, with libc at hand
    guard.cancel()
    assert guard._timer is None


# A leader node run with an audit hook that reports every process it would start.
AUDITED_LEADER = """
import sys
def hook(event, args):
    if event in ("subprocess.Popen", "os.posix_spawn", "os.fork", "os.forkpty", "os.exec",
                 "os.system", "os.spawn"):
        print(f"SPAWNED {event} {args!r:.200}", file=sys.stderr, flush=True)
sys.addaudithook(hook)
from formation_ros.nodes.robot.node import main
sys.exit(main(["leader", "leader", "--ros-args", "-p", "index:=0"]))
"""


def test_repeated_ctrl_c_ends_a_node_quietly(tmp_path):
    """SIGINT, then SIGINT again every 20 ms until the node has gone: the later ones land
    in its shutdown (zero command, DDS teardown). It still exits 0, with no traceback and
    without starting a process (ldconfig)."""
    import signal

    err_path = tmp_path / 'leader.err'
    env = dict(os.environ, PYTHONPATH=ROOT, PYTHONUNBUFFERED='1')
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    with err_path.open('w') as err:
        p = subprocess.Popen([sys.executable, '-c', AUDITED_LEADER], stdout=subprocess.DEVNULL,
                             stderr=err, env=env, cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while 'leader robot 0' not in err_path.read_text() and p.poll() is None:
            assert time.monotonic() < deadline, err_path.read_text()
            time.sleep(0.05)
        assert p.poll() is None, err_path.read_text()
        sent = 0
        end = time.monotonic() + 30      # the guard ends any teardown within 4 s
        while p.poll() is None and time.monotonic() < end:
            p.send_signal(signal.SIGINT)
            sent += 1
            time.sleep(0.02)
        code = p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    text = err_path.read_text()
    assert sent >= 2, text                       # at least one landed after the first
    assert 'Traceback' not in text and 'KeyboardInterrupt' not in text, text
    assert 'SPAWNED' not in text, text
    assert 'shut down: zero command sent' in text, text
    assert code == 0, text
