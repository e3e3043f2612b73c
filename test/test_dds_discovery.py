"""LOCALHOST discovery past 32 participants, and the profile that fixes it (convoy/dds.py).

The DDS test runs a probe in a subprocess (Fast DDS reads its profile file once per
process): 36 rclpy contexts, each its own DDS participant, each with one node; it waits
on what each participant sees, with deadlines, and prints it. Without the profile the
last participants of the domain never discover each other (the control, which shows the
test can fail); with it every one sees every one.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from formation_ros.convoy import dds

ROOT = Path(__file__).resolve().parent.parent
N = 36

PROBE = r"""
import json, sys, time
import rclpy
from rclpy.context import Context
n, settle, deadline = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3])
nodes = []
for i in range(n):
    c = Context()
    rclpy.init(context=c)
    nodes.append(rclpy.create_node(f"probe{i}", context=c, enable_rosout=False,
                                   start_parameter_services=False))
want = {f"probe{i}" for i in range(n)}
def seen(k):
    return want & set(nodes[k].get_node_names())
t0 = time.monotonic()
# every participant sees all, or (the control) the first half does, then `settle` s more
while time.monotonic() - t0 < deadline:
    if all(seen(k) == want for k in range(n)):
        break
    if settle and all(seen(k) == want for k in range(n // 2)):
        time.sleep(settle)
        break
    time.sleep(0.1)
print(json.dumps({"seen": [len(seen(k)) for k in range(n)],
                  "last_two_meet": f"probe{n - 1}" in seen(n - 2)}))
for nd in nodes:
    nd.context.try_shutdown()
"""


def _probe(env: dict, settle: float) -> dict:
    out = subprocess.run([sys.executable, '-c', PROBE, str(N), str(settle), '60'], env=env,
                         capture_output=True, text=True, timeout=150, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.dds
@pytest.mark.slow
@pytest.mark.timeout(320)
def test_localhost_discovery_past_32_participants_needs_the_profile():
    base = {k: v for k, v in os.environ.items() if k not in dds.PROFILE_VARS}
    assert base['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    fixed = dict(base)
    assert dds.localhost_profile_env(fixed, cwd=ROOT) is not None
    got = _probe(fixed, settle=0.0)
    assert got['seen'] == [N] * N, got
    control = _probe(base, settle=3.0)
    # the first half sees everybody; the last two never meet without the profile
    assert control['seen'][:N // 2] == [N] * (N // 2), control
    assert not control['last_two_meet'], (
        "without the profile the last participants met: has Fast DDS's LOCALHOST peer "
        f'range changed? {control}')


def test_profile_env_only_for_localhost_fast_dds_and_no_profile_of_ones_own(tmp_path):
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    path = dds.localhost_profile_env(env, cwd=tmp_path)
    assert path is not None and env['FASTRTPS_DEFAULT_PROFILES_FILE'] == path
    assert Path(path).name == dds.PROFILE and Path(path).is_file()
    assert 'maxInitialPeersRange' in Path(path).read_text()
    for env in ({'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}, {},
                {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'},
                {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                 'FASTRTPS_DEFAULT_PROFILES_FILE': '/mine.xml'},
                {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST',
                 'FASTDDS_DEFAULT_PROFILES_FILE': '/mine.xml'}):
        before = dict(env)
        assert dds.localhost_profile_env(env, cwd=tmp_path) is None
        assert env == before
    (tmp_path / dds.CWD_PROFILE).write_text('<dds/>')
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    assert dds.localhost_profile_env(env, cwd=tmp_path) is None
    assert dds.localhost_profile_env(env, cwd=tmp_path.parent) is not None
    # a convoy that says how many processes it has keeps the stock settings up to 32
    for n, wanted in ((dds.LOCALHOST_PEERS, False), (dds.LOCALHOST_PEERS + 1, True)):
        env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        assert (dds.localhost_profile_env(env, cwd=tmp_path.parent, participants=n)
                is not None) == wanted
        assert ('FASTRTPS_DEFAULT_PROFILES_FILE' in env) == wanted
