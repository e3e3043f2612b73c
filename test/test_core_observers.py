"""Velocity observer (28) and attitude observer (8): plain pytest, no rclpy."""
import math
import random

import pytest

from formation_ros.core.errors import FormationError, NonFiniteError
from formation_ros.core.observers import AttitudeObserver, VelocityObserver, lyapunov
from formation_ros.core.robot import unicycle_step
from formation_ros.core.so2 import wrap


def circle_motion(t):
    w = math.pi / 15
    return (0.3 * math.cos(w * t), 0.3 * math.sin(w * t), -0.3 * w * math.sin(w * t),
            0.3 * w * math.cos(w * t))


def bursty_stamps(rng, duration):
    """Like a real OptiTrack log over WiFi: 65 % of samples < 1 ms apart, gaps up to 1 s."""
    t, out = 0.0, []
    while t < duration:
        out.append(t)
        u = rng.random()
        if u < 0.65:
            t += rng.uniform(1e-5, 9e-4)
        elif u < 0.97:
            t += rng.uniform(0.005, 0.08)
        else:
            t += rng.uniform(0.2, 1.0)
    return out


def test_velocity_observer_converges_on_a_ramp_and_a_circle():
    obs = VelocityObserver()
    for k in range(6000):      # the slow pole of (28) is at -0.25 1/s: 60 s to settle
        t = k * 0.01
        obs.update(t, 0.1 * t, -0.05 * t)
    vx, vy = obs.velocity
    assert vx == pytest.approx(0.1, abs=1e-6) and vy == pytest.approx(-0.05, abs=1e-6)
    obs = VelocityObserver()
    for k in range(3000):
        x, y, _, _ = circle_motion(k * 0.01)
        obs.update(k * 0.01, x, y)
    _, _, tvx, tvy = circle_motion(2999 * 0.01)
    vx, vy = obs.velocity
    assert math.hypot(vx - tvx, vy - tvy) < 0.01 * math.hypot(tvx, tvy)


def test_velocity_observer_matches_the_continuous_observer_for_small_steps():
    """The exact discretisation agrees with a fine RK4 integration of (28)."""
    kappa, zeta = 20.0, 5.0
    obs = VelocityObserver(kappa, zeta)

    def pos(t):
        return math.sin(t), 0.5 * t * t

    obs.update(0.0, *pos(0.0))
    # reference: RK4 on the ODE with x(t) linear between the 10 ms samples
    xh = list(pos(0.0))
    mu = [0.0, 0.0]
    h = 1e-4
    for k in range(1, 201):
        t0, t1 = (k - 1) * 0.01, k * 0.01
        p0, p1 = pos(t0), pos(t1)
        for i in range(100):
            def f(s, state):
                xs = [p0[d] + (p1[d] - p0[d]) * (s - t0) / 0.01 for d in range(2)]
                return ([kappa * (xs[d] - state[0][d]) + state[1][d] for d in range(2)],
                        [zeta * (xs[d] - state[0][d]) for d in range(2)])
            s = t0 + i * h
            st = (xh, mu)
            k1 = f(s, st)
            st2 = ([xh[d] + h / 2 * k1[0][d] for d in range(2)], [mu[d] + h / 2 * k1[1][d] for d in range(2)])
            k2 = f(s + h / 2, st2)
            st3 = ([xh[d] + h / 2 * k2[0][d] for d in range(2)], [mu[d] + h / 2 * k2[1][d] for d in range(2)])
            k3 = f(s + h / 2, st3)
            st4 = ([xh[d] + h * k3[0][d] for d in range(2)], [mu[d] + h * k3[1][d] for d in range(2)])
            k4 = f(s + h, st4)
            xh = [xh[d] + h / 6 * (k1[0][d] + 2 * k2[0][d] + 2 * k3[0][d] + k4[0][d]) for d in range(2)]
            mu = [mu[d] + h / 6 * (k1[1][d] + 2 * k2[1][d] + 2 * k3[1][d] + k4[1][d]) for d in range(2)]
        obs.update(t1, *p1)
    px, py = obs.position
    assert px == pytest.approx(xh[0], abs=1e-9) and py == pytest.approx(xh[1], abs=1e-9)


def test_velocity_observer_bursty_stamps_stay_bounded():
    rng = random.Random(3)
    obs = VelocityObserver()
    worst = 0.0
    for t in bursty_stamps(rng, 120.0):
        x, y, _, _ = circle_motion(t)
        obs.update(t, x + rng.gauss(0, 2e-4), y + rng.gauss(0, 2e-4))
        worst = max(worst, math.hypot(*obs.velocity))
    # true speed 0.063 m/s; sub-millisecond noise bursts must not blow the estimate up:
    # 0.081 m/s at worst measured (0.078-0.082 over seeds 1-5)
    assert worst < 0.25


def test_velocity_observer_skips_and_counts_bad_steps_without_changing_state():
    obs = VelocityObserver()
    obs.update(1.0, 0.0, 0.0)
    obs.update(1.01, 0.001, 0.0)
    before = (obs.t, obs.x, obs.y, obs.ex, obs.ey, obs.mux, obs.muy)
    assert obs.update(1.01, 5.0, 5.0) is False       # duplicate stamp
    assert obs.update(0.5, 5.0, 5.0) is False        # backwards
    assert obs.skipped == 2
    with pytest.raises(NonFiniteError, match='x'):
        obs.update(2.0, float('nan'), 0.0)
    with pytest.raises(ValueError, match='t'):
        obs.update(float('inf'), 0.0, 0.0)
    assert (obs.t, obs.x, obs.y, obs.ex, obs.ey, obs.mux, obs.muy) == before


def test_velocity_observer_restarts_after_a_long_gap():
    obs = VelocityObserver(max_gap=0.5)
    obs.update(0.0, 0.0, 0.0)
    obs.update(0.01, 0.001, 0.0)
    obs.update(5.0, 1.0, 1.0)
    assert obs.restarts == 1 and obs.velocity == (0.0, 0.0) and obs.position == (1.0, 1.0)


@pytest.mark.parametrize('bad', [dict(kappa=0), dict(zeta=-1), dict(kappa=float('nan'))])
def test_velocity_observer_refuses_bad_gains(bad):
    with pytest.raises(FormationError, match=list(bad)[0]):
        VelocityObserver(**bad)


def test_attitude_observer_stays_a_rotation_after_a_million_steps():
    obs = AttitudeObserver(k_a=3.0, heading=0.3)
    obs.update(0.0, 0.0, 0.0, 0.0)
    rng = random.Random(1)
    t = 0.0
    for k in range(1_000_000):
        t += 0.001 + 0.02 * rng.random()
        a = 0.37 * k
        obs.update(t, 2.0 * math.sin(a), math.cos(a), math.sin(0.7 * a))
    (r11, r12), (r21, r22) = obs.matrix
    assert abs(r11 * r11 + r21 * r21 - 1.0) < 1e-9
    assert abs(r12 * r12 + r22 * r22 - 1.0) < 1e-9
    assert abs(r11 * r12 + r21 * r22) < 1e-9
    assert abs(r11 * r22 - r12 * r21 - 1.0) < 1e-9


def _run_true_velocity(theta0_err, steps=6000, dt=0.01, k_a=3.0):
    """A unicycle driving a curvy path, observed with its true velocity and its own ω."""
    x = y = 0.0
    th = 0.4
    obs = AttitudeObserver(k_a=k_a, heading=th + theta0_err)
    obs.update(0.0, 0.0, 0.0, 0.0)
    vs = [lyapunov(obs.heading, th)]
    for k in range(steps):
        t = k * dt
        nu, om = 0.05, 0.4 * math.sin(0.3 * t)
        x, y, th = unicycle_step(x, y, th, nu, om, dt)
        obs.update(t + dt, om, nu * math.cos(th), nu * math.sin(th))
        vs.append(lyapunov(obs.heading, th))
    return vs, wrap(obs.heading - th)


def test_attitude_observer_lyapunov_never_increases():
    """(14): V̇ = −k_a (vᵀSΘ̂)² ≤ 0, kept by the exact update at any step size."""
    for dt in (0.001, 0.02, 0.5, 1.0):
        vs, _ = _run_true_velocity(2.0, steps=int(30 / dt) + 10, dt=dt)
        assert all(b <= a + 1e-12 for a, b in zip(vs, vs[1:])), dt


@pytest.mark.parametrize('err0', [-3.0, -2.0, -1.0, 0.5, 1.5, 2.5, 3.0])
def test_attitude_observer_converges_from_large_errors(err0):
    _, err = _run_true_velocity(err0)
    assert abs(err) < 1e-6


def test_attitude_observer_reverse_motion_flips_the_velocity():
    x = y = 0.0
    th = 1.0
    obs = AttitudeObserver(heading=th + 1.0)
    obs.update(0.0, 0.0, 0.0, 0.0)
    for k in range(3000):
        nu, om = -0.05, 0.1
        x, y, th = unicycle_step(x, y, th, nu, om, 0.01)
        obs.update((k + 1) * 0.01, om, nu * math.cos(th), nu * math.sin(th), direction=-1.0)
    assert abs(wrap(obs.heading - th)) < 1e-6


def test_attitude_observer_below_min_speed_propagates_with_omega_alone():
    obs = AttitudeObserver(min_speed=0.01, heading=0.0)
    obs.update(0.0, 0.0, 0.0, 0.0)
    obs.update(1.0, 0.5, 0.001, 0.002)
    assert obs.heading == pytest.approx(0.5, abs=1e-12)


def test_attitude_observer_bursty_stamps_with_the_velocity_observer():
    """Positions only, timed like a real OptiTrack log: θ̂ stays bounded and converges."""
    rng = random.Random(7)
    vel = VelocityObserver()
    att = AttitudeObserver(heading=-2.5)
    x = y = 0.0
    th = 0.0
    t_prev = 0.0
    errs = []
    for t in bursty_stamps(rng, 90.0):
        nu, om = 0.06, 0.2 * math.sin(0.2 * t)
        x, y, th = unicycle_step(x, y, th, nu, om, t - t_prev)
        t_prev = t
        vel.update(t, x + rng.gauss(0, 2e-4), y + rng.gauss(0, 2e-4))
        att.update(t, om, *vel.velocity)
        c, s = att.c, att.s
        assert math.isfinite(c) and abs(c * c + s * s - 1.0) < 1e-12
        errs.append((t, abs(wrap(att.heading - th))))
    late = [e for t, e in errs if t > 60.0]
    assert max(late) < 0.1
    assert sum(late) / len(late) < 0.03


def test_attitude_observer_refuses_bad_input_without_changing_state():
    obs = AttitudeObserver(heading=0.2)
    obs.update(0.0, 0.0, 0.0, 0.0)
    before = (obs.c, obs.s, obs.t)
    with pytest.raises(ValueError, match='omega'):
        obs.update(0.1, float('nan'), 0.1, 0.0)
    with pytest.raises(ValueError, match='vx'):
        obs.update(0.1, 0.0, float('inf'), 0.0)
    assert obs.update(0.0, 1.0, 0.1, 0.0) is False and obs.skipped == 1
    assert (obs.c, obs.s, obs.t) == before
    with pytest.raises(FormationError, match='k_a'):
        AttitudeObserver(k_a=-3)


def test_attitude_observer_at_rest_never_flips_on_signed_zeros():
    """Regression: a robot held still with a tiny backward velocity estimate (below
    min_speed) once produced atan2(0.0, -0.0) = π and turned θ̂ by half a turn."""
    obs = AttitudeObserver(min_speed=0.005, heading=1.7633574964016845)
    obs.update(0.88, 0.0, 0.0, 0.0)
    obs.update(0.9, 0.0, 4.5972662717004564e-05, -2.0786565474922164e-05)
    assert obs.heading == pytest.approx(1.7633574964016845, abs=1e-12)


def test_attitude_observer_heading_from_motion_takes_the_first_fast_gated_velocity():
    """``snap_speed``: θ̂ jumps to the direction of travel at the first gated update faster
    than it (π off, (8) alone needs about 1.6 s to come within 0.3 rad at k_a = 3); slower,
    ungated or later updates are (8) as published."""
    obs = AttitudeObserver(heading=0.0, snap_speed=0.03)
    obs.update(0.0, 0.0, 0.0, 0.0)
    obs.update(0.02, 0.0, -0.02, 0.002)             # slower than 3 cm/s: (8)
    assert abs(obs.heading) < 0.1
    obs.update(0.04, 0.0, -0.2, 0.0, gate=0.0)      # not commanded to move: nothing
    assert abs(obs.heading) < 0.1
    obs.update(0.06, 0.0, -0.2, 0.001)
    assert obs.heading == pytest.approx(math.atan2(0.001, -0.2), abs=1e-12)
    before = obs.heading
    obs.update(0.08, 0.0, 0.0, 0.2)                 # once only: (8) from here on
    plain = AttitudeObserver(heading=before)
    plain.update(0.06, 0.0, 0.0, 0.0)
    plain.update(0.08, 0.0, 0.0, 0.2)
    assert obs.heading == pytest.approx(plain.heading, abs=1e-12)
    default = AttitudeObserver(heading=0.0)
    default.update(0.0, 0.0, 0.0, 0.0)
    default.update(0.02, 0.0, -0.2, 0.001)
    assert abs(default.heading) < 0.1               # the paper's: no jump
