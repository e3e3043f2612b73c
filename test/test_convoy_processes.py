"""The runner's stop of a child that does not stop: its stacks are in its log, then SIGKILL.

Two convoy runs (a soak, a multi-host one) failed on a simulator that used 100 % of a core
after SIGINT and was SIGKILLed with nothing in its log; the next one must say where it was.
"""
from __future__ import annotations

import sys
import time

from formation_ros.convoy.processes import Processes

STUCK = r"""
import faulthandler, signal, sys, time
faulthandler.register(signal.SIGUSR1, all_threads=True)   # as every node does (run_nodes)
signal.signal(signal.SIGINT, signal.SIG_IGN)
print('up', flush=True)
def spin_forever():
    while True:
        pass
spin_forever()
"""

POLITE = r"""
import signal, sys, time
# its own SIGINT handler, as every node installs one: a child inherits SIG_IGN from a
# runner started in the background (`cmd &` in a script), and Python then keeps it
signal.signal(signal.SIGINT, signal.default_int_handler)
print('up', flush=True)
try:
    time.sleep(60)
except KeyboardInterrupt:
    sys.exit(0)
"""


def _up(procs: Processes, name: str) -> None:
    end = time.monotonic() + 30
    while 'up' not in procs.logs[name].read_text():
        assert time.monotonic() < end and procs.running(name), procs.tail(name)
        time.sleep(0.02)


def test_a_child_that_ignores_sigint_writes_its_stacks_and_is_killed(tmp_path):
    procs = Processes(tmp_path, env={})
    procs.start('stuck', [sys.executable, '-c', STUCK], 'sim')
    procs.start('polite', [sys.executable, '-c', POLITE], 'sim')
    _up(procs, 'stuck')
    _up(procs, 'polite')
    codes = procs.stop(['stuck', 'polite'], timeout=5.0)
    assert codes == {'stuck': -9, 'polite': 0}, (codes, procs.tail('stuck'))
    assert procs.dumped == {'stuck'}
    log = procs.logs['stuck'].read_text()
    assert 'spin_forever' in log and 'File "<string>"' in log, log
