"""``convoy --lab``: the plan puts the simulators on the lab stream model and the robots on
the robust estimator and the aligned speed law; the lock-step clock may run two mocap bursts ahead
of the robots (they step once per burst, a follower waits for its predecessor's next one); the offline comparison runs the same set-up."""
from __future__ import annotations

import argparse

import pytest

from formation_ros.core.streams import stream_preset
from formation_ros.tools import convoy, lab


def test_lab_plan(tmp_path):
    a = convoy.parse_args(["--lab", "--speed", "4"])
    plan = convoy.make_plan(a, tmp_path)
    sims = [c.params for c in plan.children if c.exe == "khepera_sim"]
    robots = [c.params for c in plan.children if c.exe in ("leader", "follower")]
    assert len(sims) == len(robots) == 3
    assert all(s["stream"] == "lab" for s in sims)
    assert all((r["attitude_observer"], r["speed_law"]) == ("robust", "aligned") for r in robots)
    clock = plan.children[0].params
    assert clock["max_lag"] == pytest.approx(2 * stream_preset("lab").burst_period + 0.02 + a.clock_step)
    plain = convoy.make_plan(convoy.parse_args(["--speed", "4"]), tmp_path)
    assert not any({"stream", "attitude_observer", "speed_law"} & set(c.params) for c in plain.children)
    assert plain.children[0].params["max_lag"] < 0.02


def test_lab_offline_prediction_is_the_lab_set_up(tmp_path, monkeypatch):
    seen = {}

    def fake_simulate(cfg):
        seen["cfg"] = cfg
        return argparse.Namespace(robots=[])

    monkeypatch.setattr("formation_ros.core.sim.simulate", fake_simulate)
    a = convoy.parse_args(["--lab", "--duration", "5"])
    convoy.offline_prediction(convoy.make_plan(a, tmp_path), a)
    cfg = seen["cfg"]
    assert (cfg.stream, cfg.attitude_observer, cfg.measured_omega, cfg.speed_law) == (
        lab.OFFLINE["stream"], "robust", False, "aligned")
