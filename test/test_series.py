"""The series builder shared by the convoy runner and the bag report (no ROS needed)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from formation_ros.analysis.metrics import score
from formation_ros.analysis.series import build_series, interpolate, nearest
from formation_ros.contract import robot_label
from formation_ros.convert import quaternion_yaw
from formation_ros.sim.single import SimConfig, simulate


def test_quaternion_yaw_of_arrays_round_trip():
    th = np.linspace(-3.1, 3.1, 41)
    assert quaternion_yaw(0 * th, 0 * th, np.sin(th / 2), np.cos(th / 2)) == pytest.approx(th)
    # a tilted body: yaw of a rotation about z (0.5 rad) then about x (0.3 rad)
    cz, sz, cx, sx = math.cos(0.25), math.sin(0.25), math.cos(0.15), math.sin(0.15)
    qw, qx, qy, qz = cz * cx, cz * sx, sz * sx, sz * cx
    assert float(quaternion_yaw(qx, qy, qz, qw)) == pytest.approx(0.5)


def test_interpolate_linear_gaps_and_range():
    t = np.array([0.0, 0.01, 0.02, 0.5, 0.51])
    v = 2.0 * t
    tq = np.array([-0.1, 0.0, 0.005, 0.015, 0.2, 0.5, 0.505, 0.6])
    out = interpolate(tq, t, v, max_gap=0.1)
    assert out[[1, 2, 3, 5, 6]] == pytest.approx(2.0 * tq[[1, 2, 3, 5, 6]])
    assert np.isnan(out[[0, 4, 7]]).all()      # before, inside a 0.48 s gap, after
    assert interpolate(tq, t, v)[4] == pytest.approx(0.4)   # no gap limit


def test_interpolate_angles_across_pi():
    t = np.array([0.0, 1.0])
    out = interpolate(np.array([0.5]), t, np.array([3.0, -3.0]), angle=True)
    # the short way round: through pi, not through 0
    assert abs(out[0]) > 3.1


def test_unsorted_and_repeated_stamps():
    t = np.array([0.02, 0.0, 0.01, 0.01])
    v = np.array([2.0, 0.0, 1.0, 9.0])
    assert interpolate(np.array([0.015]), t, v)[0] == pytest.approx(1.5)


def test_nearest_takes_the_command_of_that_step():
    tr = np.array([0.0102, 0.0295, 0.0499])   # receive times of the commands of 3 steps,
    nu = np.array([1.0, 2.0, 3.0])            # the second one seen "before" its stamp
    tq = np.array([0.01, 0.03, 0.05, 0.3, -0.1])
    out = nearest(tq, tr, nu, max_gap=0.015)
    assert out[:3] == pytest.approx([1.0, 2.0, 3.0])
    assert np.isnan(out[3:]).all()


def test_build_series_on_desired_stamps():
    td = np.arange(0, 1.0001, 0.02)
    tm = np.arange(0, 1.0001, 0.01) + 0.003          # mocap at 100 Hz, other phase
    xm, ym = 0.1 * tm, np.zeros_like(tm)
    thm = np.full(tm.shape, 0.2)
    s = build_series('leader', (td, 0.1 * td + 0.01, 0.0 * td, 0.0 * td + 0.25),
                     (tm, xm, ym, thm), (td, 0.0 * td + 0.15), (td + 0.001, td, -td),
                     (td, 0.0 * td + 0.4), t0=0.5, t_range=(0.1, 0.9))
    assert s.t[0] == pytest.approx(-0.4) and s.t[-1] == pytest.approx(0.4)
    assert s.distance_error == pytest.approx(np.full(s.t.shape, 0.01))
    assert s.orientation_error == pytest.approx(np.full(s.t.shape, 0.05))
    assert s.observation_error == pytest.approx(np.full(s.t.shape, 0.05))
    assert s.nu == pytest.approx(s.t + 0.5)
    assert s.tau == pytest.approx(np.full(s.t.shape, 0.4))


def test_build_series_missing_streams_are_nan():
    td = np.arange(0, 1.0, 0.02)
    s = build_series('follower 1', (td, td, td, td), (td, td, td, td))
    assert np.isnan(s.theta_hat).all() and np.isnan(s.nu).all() and np.isnan(s.tau).all()
    assert s.distance_error == pytest.approx(np.zeros(td.shape))


def test_scores_of_rebuilt_offline_series_match_the_offline_scores():
    """Rebuild the offline simulation's series from 'topics' (the same numbers split into
    streams, mocap at 100 Hz): the RMS table must be the one the offline run gives."""
    res = simulate(SimConfig(duration=20.0, mocap_rate=100.0, seed=2))
    rebuilt = []
    for j, r in enumerate(res.robots):
        rebuilt.append(build_series(robot_label(j), (r.t, r.ref_x, r.ref_y, r.theta_d),
                                    (r.t, r.x, r.y, r.theta), (r.t, r.theta_hat),
                                    (r.t, r.nu, r.omega), (r.t, r.tau)))
    a, b = score(res.robots), score(rebuilt)
    for ra, rb in zip(a.robots, b.robots):
        assert rb.rms_distance == pytest.approx(ra.rms_distance, rel=1e-12)
        assert rb.rms_orientation == pytest.approx(ra.rms_orientation, rel=1e-9)
        assert rb.rms_observation == pytest.approx(ra.rms_observation, rel=1e-9)
    assert b.min_spacing == pytest.approx(a.min_spacing)
