"""Delay dynamics (19) and the delay chain."""
import math

import pytest

from formation_ros.core.delay import DelayDynamics, DelayInfo, combine_delay
from formation_ros.core.errors import FormationError


def test_delay_settles_at_its_equilibrium():
    d = DelayDynamics(a=3.0, b=1.0, gamma=1.0)
    for k in range(2000):
        s, s_dot = d.step(k * 0.02, 0.2)
    assert s == pytest.approx(3.0 * (1 - math.exp(-5.0)), rel=1e-9)
    assert s_dot == pytest.approx(0.0, abs=1e-9)


def test_delay_grows_when_close_and_decays_when_far():
    near, far = DelayDynamics(s0=1.0), DelayDynamics(s0=1.0)
    near.step(0.0, 0.05)
    far.step(0.0, 50.0)
    assert near.step(0.1, 0.05)[0] > 1.0
    assert far.step(0.1, 50.0)[0] < 1.0


def test_delay_exact_step_matches_fine_steps():
    coarse, fine = DelayDynamics(), DelayDynamics()
    coarse.step(0.0, 0.3)
    fine.step(0.0, 0.3)
    coarse.step(2.0, 0.3)
    for k in range(1, 20001):
        fine.step(k * 1e-4, 0.3)
    assert coarse.s == pytest.approx(fine.s, rel=1e-9)


def test_touching_robots_push_the_delay_at_full_rate():
    d = DelayDynamics(a=3.0)
    assert d.drive(0.0) == 3.0 and d.drive(1e-9) == 3.0


def test_pause_does_not_integrate_across_the_gap():
    d = DelayDynamics(s0=0.5)
    d.step(0.0, 0.1)
    d.pause()
    d.step(100.0, 0.1)
    assert d.s == pytest.approx(0.5)


def test_chain_and_paper_forms():
    up = DelayInfo(tau=5.0, tau_dot=0.1, s=2.0, s_dot=0.05)
    assert combine_delay('chain', up, 3.0, 0.2) == DelayInfo(8.0, pytest.approx(0.3), 3.0, 0.2)
    assert combine_delay('paper', up, 3.0, 0.2) == DelayInfo(5.0, pytest.approx(0.25), 3.0, 0.2)
    # both forms agree for the first two followers
    lead = DelayInfo()
    f1c, f1p = combine_delay('chain', lead, 3.0, 0.0), combine_delay('paper', lead, 3.0, 0.0)
    assert f1c == f1p
    assert combine_delay('chain', f1c, 2.0, 0.0).tau == combine_delay('paper', f1p, 2.0, 0.0).tau
    with pytest.raises(FormationError, match='delay_form'):
        combine_delay('sum', up, 1.0, 0.0)


@pytest.mark.parametrize('kw,name', [(dict(a=0), 'a'), (dict(b=-1), 'b'), (dict(gamma=0), 'gamma'),
                                     (dict(s0=-0.1), 's0'), (dict(a=float('nan')), 'a')])
def test_bad_delay_parameters(kw, name):
    with pytest.raises(FormationError, match=name):
        DelayDynamics(**kw)


def test_nan_distance_is_refused_and_state_kept():
    d = DelayDynamics(s0=1.0)
    d.step(0.0, 0.2)
    with pytest.raises(ValueError, match='rho'):
        d.step(0.02, float('nan'))
    assert d.s == 1.0 and d.t == 0.0


def test_24a_scales_the_reference_velocity_by_one_minus_tau_dot():
    """(24a): a follower's u = (1 − τ̇_j) ẋ_r(t − τ_j) − K_β β. On the first step β = 0, so
    ν = |1 − τ̇_j| ‖ẋ_r‖ exactly, with τ̇_j = τ̇_{j−1} + ṡ_j (the chain) as the agent reports."""
    from formation_ros.core.agent import RobotAgent
    from formation_ros.core.reference import Circle

    ref = Circle()

    class History:            # the agent samples its reference at t − τ
        def sample(self, t):
            return ref.sample(t)

    def first_step(tau_dot_up):
        a = RobotAgent(1)
        a.on_position(0.0, 0.3, -0.4)
        out = a.step(0.0, History(), (0.6, -0.4), DelayInfo(1.0, tau_dot_up, 1.0, tau_dot_up))
        return out.nu, out.delay

    nus = {}
    for up in (0.0, 0.25, -0.4):
        nu, d = first_step(up)
        assert d.tau_dot == pytest.approx(up + d.s_dot, abs=1e-15)
        rvx, rvy = ref.sample(0.0 - d.tau)[2:]
        assert nu == pytest.approx(abs(1.0 - d.tau_dot) * math.hypot(rvx, rvy), rel=1e-12), up
        nus[up] = nu
    # the factor really moves the command (ṡ_j ≈ 2.9 here: the robot ahead is 0.3 m off)
    assert min(abs(a - b) for a, b in [(nus[0.0], nus[0.25]), (nus[0.0], nus[-0.4])]) > 0.01


def test_join_starts_at_the_equilibrium_of_the_spacing_seen():
    d = DelayDynamics(a=3.0, b=1.0, gamma=1.0)
    d.join(0.19)
    s_star = 3.0 * (1.0 - math.exp(-1.0 / 0.19))
    assert d.s == pytest.approx(s_star, rel=1e-12)
    s, s_dot = d.step(5.0, 0.19)
    assert (s, s_dot) == (pytest.approx(s_star, rel=1e-12), pytest.approx(0.0, abs=1e-12))
