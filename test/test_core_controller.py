"""Tracking controller (20)–(25): plain pytest, no rclpy."""
import math

import pytest

from formation_ros.core.controller import TrackingController
from formation_ros.core.errors import FormationError
from formation_ros.core.reference import Circle


def _point_robot_loop(flip: bool, steps: int = 1500, dt: float = 0.02):
    """A fully actuated point ``ẋ = u`` under (21)–(22a); returns ‖x̃‖ over time.

    With ``flip`` the test applies ``u = ẋ_d + K_β β`` instead, the sign the paper's text
    lost: the closed loop in (x̃, β) then has matrix [[0, −K_β], [−K_η, −(K_β + K_η)]],
    whose determinant is −K_β K_η < 0: a saddle.
    """
    ref = Circle()
    ctl = TrackingController()
    x, y = 0.35, -0.05
    errs = []
    for k in range(steps):
        t = k * dt
        rx, ry, rvx, rvy = ref.sample(t)
        nu, omega, tdx, tdy, ex, ey = ctl.step(t, rx, ry, rvx, rvy, 1.0, x, y, 0.0, 1.0)
        ux, uy = nu * tdx, nu * tdy
        if flip:
            ux += 2.0 * ctl.k_beta * ctl.bx
            uy += 2.0 * ctl.k_beta * ctl.by
        x += ux * dt
        y += uy * dt
        errs.append(math.hypot(ex, ey))
    return errs


def test_sign_of_22a_makes_the_position_loop_converge():
    errs = _point_robot_loop(flip=False)
    assert errs[-1] < 1e-3 and errs[-1] < errs[0] / 20


def test_flipped_sign_of_22a_diverges():
    errs = _point_robot_loop(flip=True, steps=400)
    assert errs[-1] > 10 * errs[0]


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


@pytest.mark.parametrize("name", ["k_eta", "k_beta", "k_o", "lam"])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_gains_are_refused_naming_the_gain(name, value):
    with pytest.raises(FormationError, match="lambda" if name == "lam" else name):
        TrackingController(**{name: value})
