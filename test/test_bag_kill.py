"""A writer killed with SIGKILL mid-run leaves a readable bag of everything flushed."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from formation_ros.bag.decode import read_topic
from formation_ros.bag.open import open_bag
from formation_ros.bag.writer import recover

REPO = Path(__file__).resolve().parents[1]

WRITER = textwrap.dedent("""
    import sys, time
    import _synth as synth
    from formation_ros.bag.writer import BagWriter
    ts = synth.ros2_store()
    w = BagWriter(sys.argv[1], flush_period=0.05)
    w.add_topic('/vrpn_mocap/khepera0/pose', 'geometry_msgs/msg/PoseStamped')
    w.add_topic('/khepera0/cmd_vel', 'geometry_msgs/msg/Twist')
    i = 0
    while True:
        t = 1_700_000_000_000_000_000 + i * 1_000_000
        before = w.flushed_count
        w.write('/vrpn_mocap/khepera0/pose', t, synth.pose_stamped(ts, t, float(i), 0.0, 0.0))
        w.write('/khepera0/cmd_vel', t + 1, synth.twist(ts, float(i), 0.0))
        if w.flushed_count != before:
            print('flushed', w.flushed_count, flush=True)
        i += 1
        time.sleep(0.0005)
""")


def test_sigkill_mid_run_keeps_every_flushed_message(tmp_path):
    script = tmp_path / 'writer.py'
    script.write_text(WRITER)
    bag_dir = tmp_path / 'killed_run'
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(REPO / 'test'), os.environ.get('PYTHONPATH', '')]))
    proc = subprocess.Popen([sys.executable, str(script), str(bag_dir)], stdout=subprocess.PIPE, text=True, env=env)
    last = 0
    deadline = time.monotonic() + 60
    try:
        while last < 1500 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, f'writer exited early with {proc.poll()}'
            last = int(line.split()[1])
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert last >= 1500, 'writer did not flush in time'
    assert (bag_dir / 'metadata.yaml').exists()

    bag = open_bag(bag_dir)
    assert bag.truncated
    poses = read_topic(bag, '/vrpn_mocap/khepera0/pose')
    cmd = read_topic(bag, '/khepera0/cmd_vel')
    n_total = len(poses) + len(cmd)
    assert n_total >= last  # every message flushed before the kill is there
    np.testing.assert_array_equal(poses['x'], np.arange(len(poses), dtype=float))  # in order, none missing
    np.testing.assert_array_equal(cmd['nu'], np.arange(len(cmd), dtype=float))

    res = recover(bag_dir)
    assert res.action == 'rewritten' and res.message_count == n_total
    from rosbags.highlevel import AnyReader
    with AnyReader([bag_dir]) as r:
        assert r.message_count == n_total
    bag2 = open_bag(bag_dir)
    assert not bag2.truncated and not bag2.warnings
    np.testing.assert_array_equal(read_topic(bag2, '/vrpn_mocap/khepera0/pose')['x'], poses['x'])
