"""The stream model: the shapes of real mocap streams, and `ideal` = today's offline run."""
import math

import numpy as np
import pytest

from formation_ros.core.errors import ParameterError
from formation_ros.core.streams import (IDEAL, LAB, LAB_SOURCES, Segment, clock_offset,
                                        generate, stream_preset)
from formation_ros.sim.single import SimConfig, simulate


def test_lab_bursts_are_even_captures_delivered_in_bursts():
    run = generate([Segment(20.0, 0.1, 0.0)], LAB.replace(gap_rate=0.0), seed=1)
    cap = np.array([s.t_capture for s in run.samples])
    rx = np.array([s.t_recv for s in run.samples])
    assert np.allclose(np.diff(cap), 1.0 / 120.0)                  # even capture at 120 Hz
    assert np.all(rx >= cap) and np.all(np.array([s.stamp for s in run.samples]) == rx)
    gaps = np.diff(rx)
    starts = np.flatnonzero(gaps > 0.01)
    sizes = np.diff(starts)
    assert sizes.max() <= 13 and np.median(sizes) == 12             # ~12 frames per burst
    assert np.all(gaps[gaps <= 0.01] <= 0.001)                      # a burst within 1 ms
    assert np.allclose(gaps[gaps > 0.01], 0.1, atol=0.002)          # then ~0.1 s of nothing
    # Δp/Δt over receive times swings far from the true 0.1 m/s (0.4-2.3x on real streams)
    x = np.array([s.x for s in run.samples])
    v = np.diff(x)[gaps > 1e-6] / gaps[gaps > 1e-6]
    assert np.max(np.abs(v)) > 1.0


def test_lab_gaps_clock_and_omega():
    run = generate([Segment(120.0, 0.05, 0.2)], LAB, seed=4)
    rx = np.array([s.t_recv for s in run.samples])
    assert np.max(np.diff(rx)) >= 1.0                               # at least one 1-5 s gap
    stamps = [w.stamp for w in run.omega]
    off = clock_offset([w.t_recv for w in run.omega], stamps)
    assert abs(off + LAB.clock_offset) < 0.002                      # measured, jitter 1 ms
    assert len(run.omega) == pytest.approx(120 * 10, abs=2)         # 10 Hz
    w = np.array([w.omega for w in run.omega[20:]])
    q = math.radians(0.2)
    assert np.allclose(w / q, np.round(w / q))                      # quantised
    assert np.median(w) * 1.2 == pytest.approx(0.2, rel=0.05)       # under-reads 20 %


def test_pivot_circles_the_axle_in_a_turn_in_place():
    model = IDEAL.replace(lever_arm=(0.12, 0.05), capture_rate=100.0)
    run = generate([Segment(10.0, 0.0, 0.35)], model, seed=0, pose=(1.0, 2.0, 0.3))
    r = [math.hypot(s.x - 1.0, s.y - 2.0) for s in run.samples]
    assert np.allclose(r, 0.13)                                     # |d| = 0.13 m


def test_robot_side_lag_quantisation_slip():
    run = generate([Segment(2.0, 0.1, 0.0)], IDEAL.replace(motor_tau=0.05, wheel_quant=0.001,
                                                           slip=0.02), seed=0)
    speed = np.hypot(np.diff(run.x), np.diff(run.y)) * 50.0
    assert speed[0] < 0.05                     # the wheels lag the step command
    assert abs(np.median(speed[10:]) - 0.1) < 0.01


def test_presets_document_their_sources_and_reject_bad_values():
    assert stream_preset('ideal') is IDEAL and stream_preset('lab') is LAB
    assert IDEAL.is_ideal and not LAB.is_ideal
    for k in ('capture_rate', 'burst_period', 'position_noise', 'lever_arm', 'clock_offset',
              'omega_scale', 'omega_quant', 'yaw_glitch'):
        assert k in LAB_SOURCES
    with pytest.raises(ParameterError):
        stream_preset('nope')
    with pytest.raises(ParameterError):
        LAB.replace(position_noise=-1.0)


def test_ideal_stream_is_todays_offline_run():
    base = SimConfig(followers=2, duration=10.0, mocap_noise=0.0005, latency=0.03,
                     mocap_dropout=0.01)
    a, b = simulate(base), simulate(SimConfig(**{**base.__dict__, 'stream': 'ideal'}))
    for ra, rb in zip(a.robots, b.robots):
        assert np.array_equal(ra.theta_hat, rb.theta_hat) and np.array_equal(ra.x, rb.x)


def test_lab_closed_loop_runs_both_observers():
    for obs in ('paper', 'robust'):
        r = simulate(SimConfig(followers=1, duration=10.0, stream='lab', attitude_observer=obs,
                               measured_omega=True, seed=2))
        assert all(len(rs.t) > 50 and np.all(np.isfinite(rs.theta_hat)) for rs in r.robots)


def test_formation_sim_paper_lab_prints_both_estimators_beside_the_tables(capsys):
    from formation_ros.sim.cli import main

    assert main(['--paper', '--lab', '--duration', '8']) == 0
    out = capsys.readouterr().out
    assert 'paper obs' in out and 'robust' in out and 'Table 2' in out and 'Table 3' in out
    rows = [line for line in out.splitlines() if line.startswith(('leader', 'follower'))]
    assert len(rows) == 6
    for line in rows:                  # ours (2 x distance, observation) | the paper's
        vals = [float(v) for v in line.replace('|', ' ').split()[-6:]]
        assert all(math.isfinite(v) and v >= 0.0 for v in vals)
