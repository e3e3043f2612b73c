"""run_nodes' spin loop ends on a signal even when a slice would never time out.

rclpy's EventsExecutor checks a slice's timeout only while it waits for an event, so a
starved process whose queue never runs empty stays in its slice until the slice's future
completes. A signal must therefore complete the future the next slice spins on, wherever
in the loop it lands. The executor here is a stand-in that behaves that way: its first
slice ends by timeout (an idle queue), every later one only when its future is done (a
flooded queue), or after 5 s, when it reports itself stuck. SIGINT lands between the
loop's check of the stop request and the next slice (inside ``rclpy.ok()``), the window
in which a wake of the previous slice's future would be lost.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.dds
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

SCRIPT = r"""
import json, os, signal, sys, time
import rclpy
from formation_ros.nodes import runtime

class FloodedExecutor:
    def __init__(self):
        self.slices, self.stuck = 0, False
    def add_node(self, node):
        pass
    def remove_node(self, node):
        pass
    def spin_until_future_complete(self, future, timeout_sec=None):
        self.slices += 1
        if self.slices == 1:
            time.sleep(timeout_sec)           # idle: the timeout ends it
            return
        end = time.monotonic() + 5.0
        while not future.done():              # flooded: only a done future ends it
            if time.monotonic() > end:
                self.stuck = True
                return
            time.sleep(0.001)
    def shutdown(self, timeout_sec=None):
        pass

real_ok, calls = rclpy.ok, []
def ok(*a, **kw):
    calls.append(1)
    if len(calls) == 2:                        # after `not stop` was read, before the slice
        os.kill(os.getpid(), signal.SIGINT)
    return real_ok(*a, **kw)
rclpy.ok = ok

ex = FloodedExecutor()
t0 = time.monotonic()
code = runtime.run_nodes(lambda: [rclpy.create_node('loop_probe')], [], 'probe', executor=ex)
print(json.dumps({'code': code, 'slices': ex.slices, 'stuck': ex.stuck,
                  'wall': time.monotonic() - t0}))
"""


def test_a_signal_between_the_stop_check_and_the_next_slice_ends_that_slice():
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get('PYTHONPATH', ''))
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    out = subprocess.run([sys.executable, '-c', SCRIPT], env=env, capture_output=True,
                         text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    # the second slice's future was completed by the signal: it ended at once and the loop
    # stopped (a wake of the first slice's future instead leaves it stuck for 5 s)
    assert r['code'] == 0 and not r['stuck'] and r['slices'] == 2, (r, out.stderr[-2000:])
