"""References (27), waypoint paths and the reference history."""
import math

import pytest

from formation_ros.core.errors import FormationError
from formation_ros.core.reference import (Circle, Lemniscate, ReferenceHistory, Waypoints,
                                          make_trajectory)


@pytest.mark.parametrize('ref', [Circle(), Lemniscate()])
def test_analytic_velocity_is_the_derivative(ref):
    h = 1e-6
    for t in (0.0, 3.3, 17.0, 44.0):
        x0, y0, vx, vy = ref.sample(t)
        x1, y1, _, _ = ref.sample(t + h)
        assert (x1 - x0) / h == pytest.approx(vx, abs=1e-6)
        assert (y1 - y0) / h == pytest.approx(vy, abs=1e-6)
        ax, ay = ref.acceleration(t)
        _, _, vx1, vy1 = ref.sample(t + h)
        assert (vx1 - vx) / h == pytest.approx(ax, abs=1e-6)


def test_paper_trajectories():
    assert Circle().sample(0.0)[:2] == pytest.approx((0.3, 0.0))
    assert Circle().sample(7.5)[:2] == pytest.approx((0.0, 0.3))
    assert Lemniscate().sample(45.0 / 8)[:2] == pytest.approx((0.35 * math.sin(math.pi / 4), 0.35))


def test_history_interpolates_between_samples():
    ref = Circle()
    h = ReferenceHistory()
    for k in range(1000):
        h.add(k * 0.02, *ref.sample(k * 0.02))
    for t in (0.013, 5.5551, 12.3456):
        got = h.sample(t)
        want = ref.sample(t)
        assert got[:2] == pytest.approx(want[:2], abs=1e-9)
        assert got[2:] == pytest.approx(want[2:], abs=1e-7)


def test_history_before_its_start_is_the_first_point_at_rest_and_after_it_extrapolates():
    h = ReferenceHistory()
    with pytest.raises(LookupError):
        h.sample(0.0)
    h.add(10.0, 1.0, 2.0, 0.1, 0.0)
    h.add(10.02, 1.002, 2.0, 0.1, 0.0)
    assert h.sample(3.0) == (1.0, 2.0, 0.0, 0.0)
    assert h.sample(10.12) == pytest.approx((1.012, 2.0, 0.1, 0.0))


def test_history_drops_out_of_order_samples_and_stays_bounded():
    h = ReferenceHistory(max_duration=10.0)
    assert h.add(1.0, 0, 0, 0, 0) and not h.add(1.0, 5, 5, 0, 0) and not h.add(0.5, 5, 5, 0, 0)
    assert h.dropped == 2
    for k in range(1, 100_000):
        h.add(1.0 + k * 0.02, 0, 0, 0, 0)
    assert len(h) <= int(11.0 / 0.02) + 2
    lo, hi = h.span
    assert hi - lo <= 11.0 + 1e-9
    with pytest.raises(ValueError, match='reference x'):
        h.add(1e9, float('nan'), 0, 0, 0)


def test_waypoints_are_timed_at_the_speed_and_pass_through_the_points(tmp_path):
    pts = [(0, 0), (1.2, 0), (1.2, 0.8), (0, 0.8)]
    w = Waypoints(pts, speed=0.05, loop=True)
    for t in (1.0, 20.0, 50.0, 77.0):
        _, _, vx, vy = w.sample(t)
        assert math.hypot(vx, vy) == pytest.approx(0.05)
    assert w.length > 4.0 - 0.5 and w.length < 4.0 + 0.5
    assert w.sample(0.0)[:2] == pytest.approx((0.0, 0.0))
    assert w.sample(w.duration)[:2] == pytest.approx((0.0, 0.0), abs=1e-9)
    open_path = Waypoints(pts, speed=0.1, loop=False)
    assert open_path.sample(1e6) == (0.0, 0.8, 0.0, 0.0)
    assert open_path.sample(-1.0) == (0.0, 0.0, 0.0, 0.0)


def test_waypoints_from_yaml_and_csv(tmp_path):
    y = tmp_path / 'p.yaml'
    y.write_text('waypoints: [[0, 0], [1, 0], [1, 1]]\nspeed: 0.1\nloop: true\n')
    w = Waypoints.from_file(y)
    assert w.loop and w.speed == 0.1 and len(w.points) == 3
    c = tmp_path / 'p.csv'
    c.write_text('x,y\n0,0\n1,0\n1,1\n')
    assert len(Waypoints.from_file(c, speed=0.2).points) == 3
    assert make_trajectory('waypoints', str(y)).speed == 0.1


@pytest.mark.parametrize('content,match', [('', 'no waypoints'), ('waypoints: []\nspeed: 1', 'no waypoints'),
                                           ('waypoints: [[0, 0], [1, 0]]\nspeed: 0', 'speed'),
                                           ('waypoints: [[0, 0], [1, 0]]\nspeed: -1', 'speed'),
                                           ('waypoints: [[0, 0], [0, 0]]\nspeed: 1', '2 distinct'),
                                           ('waypoints: [[0, .nan], [1, 0]]\nspeed: 1', 'waypoint 0 y')])
def test_bad_waypoint_files(tmp_path, content, match):
    f = tmp_path / 'w.yaml'
    f.write_text(content)
    with pytest.raises(FormationError, match=match):
        Waypoints.from_file(f)


def test_missing_file_and_unknown_trajectory():
    with pytest.raises(FormationError, match='does not exist'):
        Waypoints.from_file('/nonexistent/w.yaml', speed=0.1)
    with pytest.raises(FormationError, match="unknown trajectory 'square'"):
        make_trajectory('square')
