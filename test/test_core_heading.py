"""Robust heading estimator and the paper's observer on real-looking streams (lab preset)."""
import math

import numpy as np

from formation_ros.core.agent import Gains, RobotAgent
from formation_ros.core.heading import HeadingEstimator, track
from formation_ros.core.observers import AttitudeObserver, VelocityObserver
from formation_ros.core.streams import LAB, Segment, generate

START = (0.0, 0.0, 0.7)          # θ̂ starts at 0: 0.7 rad off


def _err(run, ts, th):
    return np.angle(np.exp(1j * (th - run.truth_heading(ts))))


def _rms_from_observable(run, ts, th, ob):
    """Time-weighted RMS from the first chord that confirmed θ̂ (before it the heading is
    unobservable and flagged so)."""
    m = ts >= ts[np.argmax(ob)]
    e = _err(run, ts, th)[m]
    dt = np.diff(ts[m], append=ts[m][-1])
    return math.sqrt(np.sum(e * e * dt) / np.sum(dt))


def _pooled(script, model, use_omega, seeds=range(10)):
    out = []
    for seed in seeds:
        run = generate(script, model, seed=seed, pose=START)
        est = HeadingEstimator(0.0)
        out.append((_rms_from_observable(run, *track(run, est, use_omega=use_omega)), est))
    return math.sqrt(np.mean([r * r for r, _ in out])), out


def test_turns_in_place_reversing_lever_arm_and_omega_scale_error():
    # lab_run: rest, turns in place, arcs, reversing, stop and go; pivot 0.165 m ahead
    model = LAB.replace(lever_arm=(0.165, 0.0))
    assert model.omega_scale == 1.2                       # odometry under-reads by 20 %
    pooled, out = _pooled('lab_run', model, True)
    assert pooled <= 0.10                                 # measured 0.056 (target 0.10)
    assert max(r for r, _ in out) <= 0.15                 # measured 0.099 (seed 8)
    for _, est in out:
        assert abs(est.lever_arm[0] - 0.165) < 0.03       # measured within 0.01
        assert abs(est.scale - 1.2) < 0.1                 # measured 1.135-1.203
        assert est.rejected['jump'] > 0                   # the preset's glitches were seen
    # the whole run, rest and first turn included, when θ̂(0) is the true heading
    whole = []
    for seed in range(10):
        run = generate('lab_run', model, seed=seed, pose=START)
        ts, th, _ = track(run, HeadingEstimator(START[2]))
        e, dt = _err(run, ts, th), np.diff(ts, append=ts[-1])
        whole.append(np.sum(e * e * dt) / np.sum(dt))
    assert math.sqrt(np.mean(whole)) <= 0.10             # measured 0.072


def test_paper_circle_without_measured_omega():
    pooled, _ = _pooled('paper_circle', LAB, False)
    # measured 0.049 (target 0.05): 9 seeds 0.016-0.038; seed 2's turn in place falls
    # into a 5 s gap, and on a circle alone the lever arm trades off against θ (0.138)
    assert pooled <= 0.05


def _rest_stream(seed):
    # 0.5 mm noise, 120 Hz bursts, no glitches or gaps: the drift is the noise's alone
    model = LAB.replace(glitch_rate=0.0, yaw_glitch_rate=0.0, gap_rate=0.0)
    return generate([Segment(10.0, 0.0, 0.0)], model, seed=seed, pose=(0.3, -0.2, 1.0))


def _paper_at_rest(seed, gate):
    """(28) and (8) as RobotAgent runs them, every 20 ms, for a robot commanded to stand
    still (ν = ω = 0, e.g. held by the proximity guard); ``gate`` as the agent computes it."""
    g = Gains()
    vel, att = VelocityObserver(g.kappa, g.zeta), AttitudeObserver(g.k_a, g.min_speed, 1.0)
    worst, next_t = 0.0, 0.0
    for smp in _rest_stream(seed).samples:
        vel.update(smp.stamp, smp.x, smp.y)
        if smp.stamp >= next_t:
            next_t = smp.stamp + 0.02
            att.update(smp.stamp, 0.0, *vel.velocity, 1.0, gate)
            worst = max(worst, abs(math.remainder(att.heading - 1.0, 2.0 * math.pi)))
    return worst


def test_paper_and_robust_drift_at_rest_within_005_rad_over_10_s():
    nu_cmd = 0.0
    gate = 1.0 * (abs(nu_cmd) >= Gains().min_speed)      # the agent's rule
    for seed in range(10):
        assert _paper_at_rest(seed, gate) <= 0.05        # measured 0.0
        run = _rest_stream(seed)
        est = HeadingEstimator(1.0)
        ts, th, ob = track(run, est)
        assert np.max(np.abs(th - 1.0)) <= 0.05          # measured 0.0
        assert not ob.any()
    # without the gate (|v̂| > 5 mm/s alone) the same streams drift (docs/heading.md, noise at rest)
    # (measured: worst 0.9-3.1 rad per 10 s; bursty receive stamps make |v̂| noisier still)
    assert np.median([_paper_at_rest(seed, 1.0) for seed in range(5)]) > 0.3


def test_turn_in_place_only_holds_and_is_flagged_unobservable():
    model = LAB.replace(lever_arm=(0.12, 0.05), gap_rate=0.0)
    run = generate([Segment(10.0, 0.0, 0.35)], model, seed=3, pose=(0.0, 0.0, 0.4))
    est = HeadingEstimator(0.4)
    ts, th, ob = track(run, est)
    assert not ob.any()
    # propagated by the measured ω, uncorrected: its 20 % under-read over 3.5 rad of turn
    assert np.max(np.abs(_err(run, ts, th))) < 0.8       # measured 0.58 (3.5 rad / 1.2 short)
    # the lever arm's false travel (4 cm/s) never steered θ̂: no translation chord was used
    assert est.last_confirm == -math.inf


def test_reversing_does_not_flip_by_pi():
    run = generate('reverse', LAB.replace(gap_rate=0.0), seed=1, pose=START)
    est = HeadingEstimator(0.0)
    ts, th, ob = track(run, est)
    late = ts > 4.0                                      # well into the reverse leg
    assert np.max(np.abs(_err(run, ts, th)[late])) < 0.2     # measured 0.05


def test_single_sample_jump_is_rejected():
    est = HeadingEstimator(0.0)
    t = 0.0
    for k in range(200):
        t = k / 100.0
        est.command(t, 0.1, 0.0)
        x = 0.1 * t
        if k == 150:
            assert not est.position(t, x + 0.05, 0.04)   # a 6 cm glitch for one sample
            continue
        assert est.position(t, x, 0.0)
    assert est.rejected['jump'] == 1
    assert abs(est.heading) < 0.02 and est.observable


def test_nonfinite_inputs_are_rejected_and_counted():
    est = HeadingEstimator(0.3)
    assert est.position(0.0, 0.0, 0.0)
    assert not est.position(0.01, math.nan, 0.0)
    assert not est.position(math.inf, 0.0, 0.0)
    assert not est.omega(0.02, math.inf)
    est.command(math.nan, 0.1, 0.0)
    assert est.rejected['nonfinite'] == 4
    assert est.heading == 0.3
    ag = RobotAgent(0, attitude_observer='robust')
    assert not ag.on_omega(0.0, math.nan)
    assert ag.omega_rejected == 1


def test_stays_on_so2():
    run = generate('lab_run', LAB, seed=2, pose=START)
    est = HeadingEstimator(0.0)
    track(run, est)
    assert abs(est.c * est.c + est.s * est.s - 1.0) < 1e-12


def test_known_position_offset_controls_the_axle_and_fixes_the_lever_arm():
    for observer in ('paper', 'robust'):
        ag = RobotAgent(0, init_heading=0.5, attitude_observer=observer,
                        position_offset=(0.12, 0.05))
        ag.on_position(0.0, 1.0, 2.0)
        c, s = math.cos(0.5), math.sin(0.5)
        assert math.isclose(ag.px, 1.0 - (c * 0.12 - s * 0.05), abs_tol=1e-12)
        assert math.isclose(ag.py, 2.0 - (s * 0.12 + c * 0.05), abs_tol=1e-12)
    assert ag.heading_est.lever_arm == (0.12, 0.05)
    # a turn in place about a known pivot: the lever arm is not re-estimated, no false travel
    run = generate([Segment(6.0, 0.0, 0.35)], LAB.replace(lever_arm=(0.12, 0.05), gap_rate=0.0),
                   seed=0, pose=(0.0, 0.0, 0.5))
    est = RobotAgent(0, init_heading=0.5, attitude_observer='robust',
                     position_offset=(0.12, 0.05)).heading_est
    ts, th, ob = track(run, est)
    assert est.lever_arm == (0.12, 0.05) and not ob.any() and est.last_confirm == -math.inf
