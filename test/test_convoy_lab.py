"""``convoy --lab``: the plan puts the simulators on the lab stream model and the robots on
the robust estimator and the aligned speed law; the lock-step clock may run two mocap bursts ahead
of the robots (they step once per burst, a follower waits for its predecessor's next one); the offline comparison runs the same set-up."""
from __future__ import annotations

import argparse

import numpy as np
import pytest

from formation_ros.analysis.metrics import PAPER_TABLES, score
from formation_ros.core.streams import stream_preset
from formation_ros.convoy import lab
from formation_ros.convoy.cli import parse_args
from formation_ros.convoy.plan import make_plan
from formation_ros.convoy.predict import offline_prediction


def test_lab_plan(tmp_path):
    a = parse_args(['--lab', '--speed', '4'])
    plan = make_plan(a, tmp_path)
    sims = [c.params for c in plan.children if c.exe == 'khepera_sim']
    robots = [c.params for c in plan.children if c.exe in ('leader', 'follower')]
    assert len(sims) == len(robots) == 3
    assert all(s['stream'] == 'lab' for s in sims)
    assert all((r['attitude_observer'], r['speed_law']) == ('robust', 'aligned') for r in robots)
    clock = plan.children[0].params
    assert clock['max_lag'] == pytest.approx(2 * stream_preset('lab').burst_period + 0.02 + a.clock_step)
    plain = make_plan(parse_args(['--speed', '4']), tmp_path)
    assert not any({'stream', 'attitude_observer', 'speed_law'} & set(c.params) for c in plain.children)
    assert plain.children[0].params['max_lag'] < 0.02


def test_lab_offline_prediction_is_the_lab_set_up(tmp_path, monkeypatch):
    seen = {}

    def fake_simulate(cfg):
        seen['cfg'] = cfg
        return argparse.Namespace(robots=[])

    monkeypatch.setattr('formation_ros.sim.single.simulate', fake_simulate)
    a = parse_args(['--lab', '--duration', '5'])
    offline_prediction(make_plan(a, tmp_path), a)
    cfg = seen['cfg']
    assert (cfg.stream, cfg.attitude_observer, cfg.measured_omega, cfg.speed_law) == (
        lab.OFFLINE['stream'], 'robust', False, 'aligned')


def _offline(trajectory: str, tmp_path):
    a = parse_args(['--lab', '--trajectory', trajectory])
    return offline_prediction(make_plan(a, tmp_path), a).robots


@pytest.mark.parametrize('trajectory', ['circle', 'lemniscate'])
def test_lab_offline_figures_against_the_paper_tables(trajectory, tmp_path):
    """``convoy --lab --duration 60``'s offline prediction (seed 0): the leader and follower 1
    within the paper's Table 2 / 3 distance over the whole run, every robot once formed, no
    runaway. Follower 2 is not, over the whole run: the layout starts it 0.4 m from its
    reference, and on ideal streams with the true heading it scores 0.061 m as well
    (docs/heading.md, "The convoy under --lab")."""
    robots = _offline(trajectory, tmp_path)
    table = [row[1] for row in PAPER_TABLES[trajectory]]
    late = score(robots, t_from=10.0).robots
    # measured from 10 s: circle 0.0231 0.0236 0.0309, lemniscate 0.0340 0.0243 0.0183 (the
    # rest is delivery gaps: without them 0.006-0.013; the true heading gives the same)
    for r, paper in zip(late, table):
        assert r.rms_distance <= paper, (r.name, r.rms_distance, paper)
    # no runaway (measured worst 0.21 m, after a delivery gap held the robot while its
    # reference moved on; the runaways of the paper's speed law reached 3.5 m)
    for r in robots:
        assert float(np.max(r.distance_error[r.t >= 10.0])) < 0.4, r.name
    whole = score(robots).robots
    # measured over the run: circle 0.0240 0.0327 0.0682, lemniscate 0.0317 0.0315 0.0592
    assert whole[0].rms_distance <= table[0]
    assert whole[1].rms_distance <= table[1]
    assert whole[2].rms_distance <= 2.5 * table[2]
