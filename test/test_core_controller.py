"""Tracking controller (20)–(25): plain pytest, no rclpy."""
import math

import pytest

from formation_ros.core.controller import TrackingController
from formation_ros.core.errors import FormationError
from formation_ros.core.reference import Circle


def _point_robot_loop(beta_sign: float = -1.0, steps: int = 1500, dt: float = 0.02):
    """A fully actuated point ``ẋ = u`` under (21)–(22a); returns ‖x̃‖ over time.

    ``beta_sign=+1`` is the controller built with ``u = ẋ_d + K_β β``, the sign the paper's
    text lost: the closed loop in (x̃, β) then has matrix [[0, −K_β], [−K_η, −(K_β + K_η)]],
    whose determinant is −K_β K_η < 0: a saddle.
    """
    ref = Circle()
    ctl = TrackingController(beta_sign=beta_sign)
    x, y = 0.35, -0.05
    errs = []
    for k in range(steps):
        t = k * dt
        rx, ry, rvx, rvy = ref.sample(t)
        nu, omega, tdx, tdy, ex, ey = ctl.step(t, rx, ry, rvx, rvy, 1.0, x, y, 0.0, 1.0)
        x += nu * tdx * dt
        y += nu * tdy * dt
        errs.append(math.hypot(ex, ey))
    return errs


def test_sign_of_22a_makes_the_position_loop_converge():
    errs = _point_robot_loop()
    assert errs[-1] < 1e-3 and errs[-1] < errs[0] / 20


def test_flipped_sign_of_22a_diverges():
    """The controller's own sign flipped (not the test's loop): the saddle runs away."""
    errs = _point_robot_loop(beta_sign=+1.0, steps=400)
    assert errs[-1] > 10 * errs[0]


def test_position_law_is_scale_times_reference_velocity_minus_k_beta_beta():
    """(22a)/(24a) term by term: u = scale ẋ_r − K_β β, read back from ν Θ_d."""
    ctl = TrackingController(k_eta=4.0, k_beta=3.5)
    ctl.step(0.0, 0.0, 0.0, 0.05, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0)
    # second step, 0.02 s later, 1 cm of error in y: β has integrated (21) exactly
    nu, _, tdx, tdy, _, _ = ctl.step(0.02, 0.0, 0.01, 0.05, 0.02, 0.7, 0.0, 0.0, 1.0, 0.0)
    g = 4.0 / 7.5
    by = -g * 0.01 + g * 0.01 * math.exp(-7.5 * 0.02)
    assert ctl.bx == 0.0 and ctl.by == pytest.approx(by, rel=1e-12)
    assert (nu * tdx, nu * tdy) == pytest.approx((0.7 * 0.05, 0.7 * 0.02 - 3.5 * by),
                                                 rel=1e-12)


def test_omega_is_omega_d_plus_ko_sin_error():
    """(22b) with a perfect attitude estimate on a straight reference: ω = k_o sin(θ_d − θ̂)."""
    ctl = TrackingController(k_o=2.0)
    nu, omega, tdx, tdy, ex, ey = ctl.step(0.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.0,
                                           math.cos(0.5), math.sin(0.5))
    # first step: β = 0, so u = ẋ_d and θ_d = 0; the dirty derivative starts at Θ̂
    assert (tdx, tdy) == pytest.approx((1.0, 0.0))
    assert nu == pytest.approx(0.1)
    dtdy = ctl.lam * (0.0 - math.sin(0.5))
    dtdx = ctl.lam * (1.0 - math.cos(0.5))
    omega_d = tdx * dtdy - tdy * dtdx
    assert omega == pytest.approx(omega_d + 2.0 * math.sin(0.0 - 0.5))


def test_omega_d_tracks_the_turn_rate_of_the_desired_heading():
    """(23): on the circle, ω_d → θ̇_d = 2π/30 once the dirty derivative settles."""
    ref = Circle()
    ctl = TrackingController()
    for k in range(500):
        t = k * 0.02
        rx, ry, rvx, rvy = ref.sample(t)
        th = math.atan2(rvy, rvx)
        nu, omega, *_ = ctl.step(t, rx, ry, rvx, rvy, 1.0, rx, ry, math.cos(th), math.sin(th))
    assert omega == pytest.approx(2 * math.pi / 30, rel=0.02)


def test_zero_input_keeps_the_last_heading():
    ctl = TrackingController()
    ctl.step(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0)
    nu, omega, tdx, tdy, *_ = ctl.step(0.02, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0)
    assert math.isfinite(tdx) and math.isfinite(tdy) and math.isfinite(omega)


@pytest.mark.parametrize('name', ['k_eta', 'k_beta', 'k_o', 'lam'])
@pytest.mark.parametrize('value', [0.0, -1.0, float('nan'), float('inf')])
def test_bad_gains_are_refused_naming_the_gain(name, value):
    with pytest.raises(FormationError, match='lambda' if name == 'lam' else name):
        TrackingController(**{name: value})


def test_a_residual_desired_speed_does_not_turn_the_robot():
    """A robot parked on a reference at rest: the last 0.1 mm of error turns in every
    direction (mocap noise), so u = −K_β β is a residue of well under 1 mm/s whose
    direction is noise. Θ_d must stay where it was (no spin in place) and ν be 0; a
    real desired speed (2 mm/s) still sets the heading."""
    c = TrackingController()
    heading = 0.3
    c.reset(heading)
    ch, sh = math.cos(heading), math.sin(heading)
    worst = 0.0
    for k in range(200):
        a = 2.0 * math.pi * k / 7.0                     # the residue turns round and round
        nu, om, tdx, tdy, _, _ = c.step(0.02 * k, 1e-4 * math.cos(a), 1e-4 * math.sin(a),
                                        0.0, 0.0, 1.0, 0.0, 0.0, ch, sh)
        assert nu == 0.0
        worst = max(worst, abs(om))
        assert math.atan2(tdy, tdx) == pytest.approx(heading, abs=1e-12)
    assert worst < 1e-12
    # a desired speed of 2 mm/s to the north is followed
    nu, om, tdx, tdy, _, _ = c.step(4.0, 0.0, 0.0, 0.0, 0.002, 1.0, 0.0, 0.0, ch, sh)
    assert nu > 1e-3 and tdy > 0.99


def test_aligned_speed_law_scales_nu_by_the_heading_alignment_only():
    """speed_law="aligned": ν = ‖u‖ max(0, cos(θ_d − θ̂)); ω and Θ_d as the paper's (17)."""
    out = {}
    for law in ('paper', 'aligned'):
        for name, th in (('on', 0.0), ('60deg', math.pi / 3), ('behind', 2.5)):
            ctl = TrackingController(speed_law=law)
            out[law, name] = ctl.step(0.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.0, 0.0,
                                      math.cos(th), math.sin(th))
    for name in ('on', '60deg', 'behind'):
        p, a = out['paper', name], out['aligned', name]
        assert a[1:] == p[1:]
    assert out['aligned', 'on'][0] == out['paper', 'on'][0] == pytest.approx(0.1)
    assert out['aligned', '60deg'][0] == pytest.approx(0.05)
    assert out['aligned', 'behind'][0] == 0.0
    with pytest.raises(FormationError, match='speed_law'):
        TrackingController(speed_law='fast')


def _overshoot(law: str, dt: float = 0.1, steps: int = 50) -> float:
    """A unicycle 5 mm past a reference at rest, facing away from it, controlled at the 10 Hz
    of bursty lab streams with the true heading: its farthest distance over 5 s."""
    ctl = TrackingController(speed_law=law)
    x, y, th = 0.0, 0.0, 0.0
    worst = 0.0
    for k in range(steps):
        nu, om, *_, ex, ey = ctl.step(k * dt, -0.005, 0.0005, 0.0, 0.0, 1.0, x, y,
                                      math.cos(th), math.sin(th))
        x, y, th = x + nu * math.cos(th) * dt, y + nu * math.sin(th) * dt, th + om * dt
        worst = max(worst, math.hypot(ex, ey))
    return worst


def test_aligned_speed_law_turns_before_it_drives_off():
    # measured: paper drives off to 0.0186 m before it comes round; aligned 0.0050 (its start)
    aligned = _overshoot('aligned')
    assert aligned < 0.0055
    assert _overshoot('paper') > 2.0 * aligned
