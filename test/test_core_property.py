"""Property-based: random, malformed and extreme pose streams into the core.

Whatever comes in, the core either takes it or raises one of its documented errors
(a ``ValueError`` subclass naming the value), and nothing it puts out is NaN or infinite.
"""
import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation_ros.core.agent import RobotAgent
from formation_ros.core.delay import DelayInfo
from formation_ros.core.errors import FormationError
from formation_ros.core.observers import AttitudeObserver, VelocityObserver
from formation_ros.core.reference import Circle, ReferenceHistory
from formation_ros.core.robot import KHEPERA_III

coord = st.one_of(st.floats(-1e6, 1e6), st.sampled_from([math.nan, math.inf, -math.inf, 0.0, -0.0,
                                                         5e-324, 1e6, -1e6]))
step = st.one_of(st.floats(-1.0, 5.0), st.sampled_from([0.0, -0.0, 1e-9, 1e-6, 3.0, math.nan]))
sample = st.tuples(step, coord, coord)
streams = st.lists(sample, min_size=1, max_size=60)


def _finite(*vals):
    return all(math.isfinite(v) for v in vals)


HIST = ReferenceHistory()
for _k in range(3000):
    HIST.add(_k * 0.02, *Circle().sample(_k * 0.02))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams)
def test_velocity_observer_never_outputs_nan(stream):
    obs = VelocityObserver()
    t = 0.0
    for dt, x, y in stream:
        t = t + dt if math.isfinite(dt) else dt
        before = (obs.t, obs.ex, obs.ey, obs.mux, obs.muy)
        try:
            obs.update(t, x, y)
        except FormationError:
            assert (obs.t, obs.ex, obs.ey, obs.mux, obs.muy) == before
            t = obs.t
            continue
        assert _finite(*obs.velocity, *obs.position)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(step, st.floats(-50, 50), coord, coord), min_size=1, max_size=60))
def test_attitude_observer_stays_a_rotation(stream):
    obs = AttitudeObserver()
    t = 0.0
    for dt, om, vx, vy in stream:
        t = t + dt if math.isfinite(dt) else dt
        try:
            obs.update(t, om, vx, vy)
        except FormationError:
            t = obs.t
            continue
        assert abs(obs.c * obs.c + obs.s * obs.s - 1.0) < 1e-12


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams, streams)
def test_follower_agent_commands_are_finite_and_within_the_wheel_limits(own, pred):
    ag = RobotAgent(1, robot=KHEPERA_III, safety_distance=0.16)
    up = DelayInfo(0.5, 0.01, 0.5, 0.01)
    t = 10.0
    for (dt, x, y), (_, px, py) in zip(own, pred):
        t = t + abs(dt) if math.isfinite(dt) else t
        try:
            ag.on_position(t, x, y)
        except FormationError:
            continue
        if not ag.due(t):
            continue
        try:
            out = ag.step(t, HIST, (px, py), up)
        except FormationError:
            continue
        assert _finite(out.nu, out.omega, out.theta_hat, out.theta_d, out.delay.tau, out.delay.s)
        left, right = KHEPERA_III.wheel_speeds(out.nu, out.omega)
        assert max(abs(left), abs(right)) <= KHEPERA_III.max_wheel_speed * (1 + 1e-9)
        assert out.nu >= 0.0
