"""Robot model (1) and saturation."""
import math

import pytest

from formation_ros.core.errors import FormationError
from formation_ros.core.robot import KHEPERA_III, KHEPERA_IV, SimRobot, preset, unicycle_step


def test_saturation_keeps_the_turning_radius():
    for nu, om in [(0.5, 1.0), (0.2, 8.0), (-0.4, 0.3), (0.0, 20.0)]:
        n2, o2 = KHEPERA_III.saturate(nu, om)
        l, r = KHEPERA_III.wheel_speeds(n2, o2)
        assert max(abs(l), abs(r)) <= KHEPERA_III.max_wheel_speed + 1e-12
        if om:
            assert n2 / o2 == pytest.approx(nu / om)
    assert KHEPERA_III.saturate(0.05, 0.2) == (0.05, 0.2)


def test_unicycle_step_is_exact_at_any_step():
    x, y, th = 0.0, 0.0, 0.3
    nu, om = 0.1, 0.5
    big = unicycle_step(x, y, th, nu, om, 2.0)
    for _ in range(2000):
        x, y, th = unicycle_step(x, y, th, nu, om, 0.001)
    assert big == pytest.approx((x, y, th), abs=1e-12)
    # a full circle returns to the start
    r = unicycle_step(1.0, 2.0, 0.0, 0.1, 0.5, 2 * math.pi / 0.5)
    assert r[:2] == pytest.approx((1.0, 2.0), abs=1e-12)
    assert unicycle_step(0, 0, 0, 0.1, 0.0, 1.0) == pytest.approx((0.1, 0.0, 0.0))
    assert unicycle_step(0, 0, 0, 0.1, 1e-9, 1.0)[:2] == pytest.approx((0.1, 0.0), abs=1e-9)


def test_presets_and_sim_robot():
    assert preset('khepera3') is KHEPERA_III and preset('khepera4') is KHEPERA_IV
    assert KHEPERA_IV.axle_length == 0.1054 and KHEPERA_III.body_diameter == 0.13
    with pytest.raises(FormationError, match='khepera9'):
        preset('khepera9')
    rb = SimRobot(KHEPERA_III, 0, 0, 0)
    rb.command(1.0, 0.0)
    assert rb.nu == KHEPERA_III.max_wheel_speed
    with pytest.raises(ValueError, match='omega'):
        rb.command(0.1, float('nan'))
    assert rb.nu == KHEPERA_III.max_wheel_speed
