"""Closed loop offline: the whole convoy, no DDS."""
import math

import numpy as np
import pytest

from formation_ros.analysis.metrics import score
from formation_ros.core.agent import Gains, RobotAgent
from formation_ros.core.errors import FormationError
from formation_ros.core.reference import Circle, ReferenceHistory
from formation_ros.sim.single import SimConfig, simulate


def _pair_min(r, i, j, t_from):
    a, b = r.robots[i], r.robots[j]
    t = a.t[a.t >= t_from]
    return float(np.min(np.hypot(np.interp(t, a.t, a.x) - np.interp(t, b.t, b.x),
                                 np.interp(t, a.t, a.y) - np.interp(t, b.t, b.y))))


# The lemniscate crosses itself: two robots whose delays differ by half its period (22.5 s)
# reach the crossing together, whatever the controller does. With the paper's a = 5 the
# fifth follower settles ~23.8 s behind the leader and meets it there at every crossing.
# a = 7 keeps every settled pair away from 22.5 s, and the guard watching every robot ahead
# (guard_ahead = 5) holds whoever would meet another at the crossing while the delays settle.
CASES = [('circle', 2, 3.0, 60.0, 3), ('lemniscate', 2, 5.0, 60.0, 3),
         ('circle', 5, 3.0, 60.0, 3), ('lemniscate', 5, 7.0, 90.0, 5)]


@pytest.mark.parametrize('trajectory,followers,a,duration,ahead', CASES)
def test_convoy_converges_from_postures_off_the_path(trajectory, followers, a, duration, ahead):
    r = simulate(SimConfig(trajectory=trajectory, followers=followers, duration=duration,
                           gains=Gains(delay_a=a), seed=1, guard_ahead=ahead))
    m = score(r.robots, threshold=0.01)
    assert all(math.isfinite(x.converge_time) for x in m.robots), [x.converge_time for x in m.robots]
    for rs in r.robots:
        tail = rs.distance_error[rs.t >= duration - 20.0]
        # steady state: RMS below 1 mm; on the lemniscate's tight ends the 20 ms sample-and-
        # hold of the command lets single peaks reach about 1.5 mm
        assert np.sqrt(np.mean(tail ** 2)) < 1e-3, rs.name
        assert np.max(tail) < 2e-3, rs.name
        assert np.all(rs.nu >= 0.0)
    assert m.min_spacing_formed >= 0.13                              # Khepera III body
    # the start really was off the path: every robot began with its error above 1 cm
    assert all(rs.distance_error[0] > 0.01 for rs in r.robots[1:])


def test_three_followers_paper_delay_form_stacks_two_followers_the_chain_keeps_them_apart():
    """The design decision behind delay_form='chain' (docs/design.md, "Delay chain, not the paper's sum").

    Proximity guard off, to show the delay law itself: with τ_j = s_j + s_{j−1} followers
    2 and 3 converge onto the same point; with τ_j = τ_{j−1} + s_j they stay one spacing
    apart. (With the guard on, the paper's form leaves follower 3 held behind follower 2.)
    """
    chain = simulate(SimConfig(followers=3, delay_form='chain', safety_distance=0.0, duration=90))
    paper = simulate(SimConfig(followers=3, delay_form='paper', safety_distance=0.0, duration=90))
    assert _pair_min(paper, 2, 3, 60.0) < 0.03
    assert _pair_min(chain, 2, 3, 60.0) > 0.15
    taus = [float(rs.tau[-1]) for rs in chain.robots]
    assert np.all(np.diff(taus) > 2.5)
    guarded = simulate(SimConfig(followers=3, delay_form='paper', duration=90))
    assert score(guarded.robots).robots[3].final_distance > 0.05


def test_two_followers_both_forms_agree():
    a = simulate(SimConfig(followers=2, delay_form='chain', duration=20))
    b = simulate(SimConfig(followers=2, delay_form='paper', duration=20))
    for ra, rb in zip(a.robots, b.robots):
        np.testing.assert_allclose(ra.x, rb.x)


def test_noise_latency_dropout_still_converge_and_are_seeded():
    cfg = SimConfig(followers=2, mocap_noise=0.0005, latency=0.03, mocap_rate=100.0,
                    mocap_dropout=0.2, seed=4)
    r1, r2 = simulate(cfg), simulate(cfg)
    np.testing.assert_array_equal(r1.robots[2].x, r2.robots[2].x)
    assert r1.samples_dropped > 0
    for rs in r1.robots:
        # 1.2, 1.4 and 1.2 mm measured
        assert np.max(rs.distance_error[rs.t > 45]) < 0.004
    other = simulate(SimConfig(followers=2, mocap_noise=0.0005, seed=5))
    assert not np.array_equal(other.robots[0].x, r1.robots[0].x)


def test_given_initial_postures_are_used():
    init = [(0.3, 0.0, 1.57), (0.3, -0.3, 1.57)]
    r = simulate(SimConfig(followers=1, initial=init, duration=1.0))
    assert r.robots[1].x[0] == pytest.approx(0.3) and r.robots[1].y[0] == pytest.approx(-0.3)
    with pytest.raises(FormationError, match='initial'):
        simulate(SimConfig(followers=2, initial=init))


@pytest.mark.parametrize('kw,name', [(dict(followers=-1), 'followers'), (dict(duration=0), 'duration'),
                                     (dict(mocap_rate=0), 'mocap_rate'), (dict(latency=-0.1), 'latency'),
                                     (dict(mocap_dropout=1.0), 'mocap_dropout'),
                                     (dict(mocap_noise=float('nan')), 'mocap_noise')])
def test_bad_sim_config(kw, name):
    with pytest.raises(FormationError, match=name):
        simulate(SimConfig(**kw))


def test_agent_refuses_bad_input_and_keeps_its_state():
    ag = RobotAgent(1)
    with pytest.raises(LookupError):
        ag.step(0.0, Circle())
    ag.on_position(0.0, 0.3, -0.2)
    hist = ReferenceHistory()
    hist.add(0.0, *Circle().sample(0.0))
    with pytest.raises(LookupError, match='predecessor'):
        ag.step(0.0, hist)
    out = ag.step(0.0, hist, (0.3, 0.0), RobotAgent(0).delay)
    with pytest.raises(ValueError, match='x'):
        ag.on_position(0.02, float('nan'), 0.0)
    with pytest.raises(ValueError, match='rho'):
        ag.step(0.02, hist, (float('nan'), 0.0), out.delay)
    assert ag.delay == out.delay and ag.steps == 1
    with pytest.raises(FormationError, match='k_o'):
        Gains(k_o=-1.0)
    with pytest.raises(FormationError, match='index'):
        RobotAgent(-1)
    with pytest.raises(FormationError, match='delay_form'):
        RobotAgent(1, delay_form='sum')
    with pytest.raises(FormationError, match='unknown gain'):
        Gains.from_mapping({'k_q': 1.0})


def test_pause_restarts_without_windup():
    """After a fault holds the robot, β restarts at zero and s does not integrate the gap."""
    hist = ReferenceHistory()
    ref = Circle()
    for k in range(3000):
        hist.add(k * 0.02, *ref.sample(k * 0.02))
    ag = RobotAgent(1)
    lead = RobotAgent(0).delay
    ag.on_position(0.0, 0.3, -0.2)
    ag.step(0.0, hist, (0.3, 0.0), lead)
    ag.on_position(0.02, 0.3, -0.2)
    ag.step(0.02, hist, (0.3, 0.0), lead)
    s_before = ag.delay_dyn.s
    ag.pause()
    assert ag.controller.bx == 0.0 and not ag.has_position
    ag.on_position(30.0, 0.3, -0.2)
    out = ag.step(30.0, hist, (0.3, 0.0), lead)
    assert out.delay.s == pytest.approx(s_before)
    assert math.isfinite(out.nu) and out.nu < 0.5


def test_set_gains_keeps_the_state_and_uses_the_new_gains():
    hist = ReferenceHistory()
    ref = Circle()
    for k in range(500):
        hist.add(k * 0.02, *ref.sample(k * 0.02))
    a, b = RobotAgent(1), RobotAgent(1)
    lead = RobotAgent(0).delay
    for k in range(100):
        t = k * 0.02
        x, y = 0.3 + 0.001 * k, -0.2 + 0.002 * k
        for ag in (a, b):
            ag.on_position(t, x, y)
            ag.step(t, hist, (0.3, 0.0), lead)
    state = (a.attitude.c, a.controller.bx, a.delay_dyn.s, a.velocity.ex)
    new = Gains(k_o=5.0, k_beta=2.0, delay_a=4.0, kappa=15.0)
    a.set_gains(new)
    assert (a.attitude.c, a.controller.bx, a.delay_dyn.s, a.velocity.ex) == state
    fresh = RobotAgent(1, new)
    for ag in (a, b):
        ag.on_position(2.0, 0.4, 0.0)
        out_a = ag.step(2.0, hist, (0.3, 0.0), lead)
    assert a.gains is new and a.controller.k_o == 5.0 and a.delay_dyn.a == 4.0
    assert a.velocity.kappa == 15.0 and math.isfinite(out_a.nu)
    assert a.controller.bx != b.controller.bx      # the new K_beta, K_eta are in use
    assert fresh.steps == 0


@pytest.mark.parametrize('rate, phase', [(100.0, 0.0), (120.0, 0.0), (100.0, 0.0037),
                                         (240.0, 0.001)])
def test_steps_stay_on_the_control_grid_whatever_the_mocap_rate_and_phase(rate, phase):
    """A step at the first sample of each 20 ms period: 50 steps a second at any mocap
    rate, each within a sample period after its grid instant, the first one wherever it
    falls."""
    hist = ReferenceHistory(100.0)
    ref = Circle()
    for k in range(0, 600):
        hist.add(k * 0.02, *ref.sample(k * 0.02))
    ag = RobotAgent(0)
    steps = []
    k = 0
    while True:
        t = 0.5 + phase + k / rate
        if t > 10.5:
            break
        ag.on_position(t, *ref.sample(t)[:2])
        if ag.due(t):
            ag.step(t, hist)
            steps.append(t)
        k += 1
    steps = np.array(steps)
    assert abs(len(steps) - 50 * 10) <= 1, len(steps)
    after = steps[1:] - np.floor(steps[1:] / 0.02 + 0.1) * 0.02    # from its grid instant
    assert after.min() >= -0.002 - 1e-9 and after.max() < 1.0 / rate + 1e-9
    # a pause forgets the grid position: the next sample steps at once
    ag.pause()
    t = steps[-1] + 0.5 / rate
    ag.on_position(t, *ref.sample(t)[:2])
    assert ag.due(t)


def test_a_held_start_does_not_send_a_parked_follower_off_the_path():
    """Regression for MIN_DESIRED_SPEED: six robots, the path held at its first point for
    5 s (as trajectory autostart:=false / the runner's wall-clock start do), delay_a = 1
    as in bench_scale. The last follower, parked on the resting reference, used to spin
    in place toward the residue of u and faced 2.8 rad from the path when its reference
    moved: 1.12 m of error 6 s later. Now it stays on the path."""
    import random
    from dataclasses import replace

    from formation_ros.sim.single import default_layout

    base = Circle(radius=1.2, period=2.0 * math.pi * 1.2 / 0.188)
    hold = 5.0

    class Held:
        def sample(self, t):
            if t < hold:
                x, y, _, _ = base.sample(0.0)
                return x, y, 0.0, 0.0
            return base.sample(t - hold)

    init = default_layout(base, 6, 0.2, random.Random(0))
    r = simulate(SimConfig(trajectory=Held(), followers=5, duration=30.0, mocap_rate=50.0,
                           initial=init, gains=replace(Gains(), delay_a=1.0), guard_ahead=1))
    last = r.robots[-1]
    err = np.hypot(last.ref_x - last.x, last.ref_y - last.y)
    moving = last.t > 9.0                     # its delayed reference moves from about 10 s
    assert err[moving].max() < 0.3, float(err[moving].max())
    assert err[-1] < 0.01
