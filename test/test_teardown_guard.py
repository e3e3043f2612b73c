"""nodes.common.TeardownGuard: a DDS teardown that hangs holding the GIL (Fast DDS 2.14's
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
from formation_ros.nodes.common import TeardownGuard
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
from formation_ros.nodes.common import TeardownGuard
guard = TeardownGuard(1.0, 0)
guard.cancel()
time.sleep(2.0)
print("finished", flush=True)
sys.exit(3)
"""


def _run(code: str, *argv: str):
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True,
                       timeout=60, env=dict(os.environ, PYTHONPATH=ROOT))
    return p, time.monotonic() - t0


def test_a_teardown_stuck_with_the_gil_exits_with_the_nodes_code():
    p, wall = _run(HANG, "1.5", "0")
    assert p.returncode == 0, p.stderr
    assert wall < 20, wall                       # not the 30 s the C call would take
    assert "not reached" not in p.stdout
    assert "python thread ran" not in p.stdout   # the GIL was held: only C could act
    assert "Timeout" in p.stderr and "File" in p.stderr, p.stderr  # the stacks, first


def test_the_exit_code_is_the_one_given():
    p, _ = _run(HANG, "1.0", "5")
    assert p.returncode == 5, p.stderr


def test_a_cancelled_guard_does_nothing():
    p, wall = _run(DONE)
    assert p.returncode == 3 and "finished" in p.stdout, p.stderr
    assert "Timeout" not in p.stderr
    assert wall >= 2.0
