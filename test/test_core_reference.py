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


def test_a_history_that_starts_in_motion_covers_nothing_before_its_start_until_filled_in():
    """A node that came up mid-run (``since_start`` > 0) has no ``x_d`` before its first
    sample; a history from the trajectory's start at rest covers all of the past."""
    ref = Circle()
    h = ReferenceHistory()
    assert not h.covers(5.0)                       # empty
    h.add(20.0, *ref.sample(20.0), since_start=20.0)
    h.add(20.02, *ref.sample(20.02), since_start=20.02)
    assert h.covers(20.0) and h.covers(25.0) and not h.covers(19.99)
    past = [(k * 0.2,) + ref.sample(k * 0.2) for k in range(0, 101)]   # t = 0 … 20.0
    assert h.prepend(past, rest_before=True) == 100                   # 20.0 is held already
    assert h.covers(-3.0) and h.span == (0.0, 20.02)
    for t in (0.1, 7.77, 19.9):
        assert h.sample(t)[:2] == pytest.approx(ref.sample(t)[:2], abs=2e-6)
    assert h.prepend(past, rest_before=False) == 0 and h.rest_before   # nothing older
    # a history from the start at rest (since_start 0) covers all before it, as before,
    # and takes no fill-in (a follower that was there from the start)
    g = ReferenceHistory()
    g.add(3.0, 0.3, 0.0, 0.0, 0.0)
    assert g.covers(0.0) and g.sample(0.0) == (0.3, 0.0, 0.0, 0.0)
    assert g.prepend(past, rest_before=True) == 0 and len(g) == 1


def test_a_fill_in_that_does_not_reach_the_start_covers_only_from_its_first_sample():
    ref = Circle()
    h = ReferenceHistory()
    assert h.prepend([(t,) + ref.sample(t) for t in (10.0, 10.2, 10.4)], rest_before=False) == 3
    assert not h.covers(9.9) and h.covers(10.0)
    h.add(10.3, *ref.sample(10.3), since_start=10.3)       # not after the newest: dropped
    assert h.dropped == 1 and h.add(10.6, *ref.sample(10.6), since_start=10.6)
    with pytest.raises(FormationError, match='not finite'):
        h.prepend([(1.0, float('nan'), 0.0, 0.0, 0.0)], rest_before=True)
    assert h.span == (10.0, 10.6)


def test_trimming_the_history_forgets_that_the_trajectory_was_at_rest_before_it():
    h = ReferenceHistory(max_duration=10.0)
    for k in range(1000):
        h.add(k * 0.02, 0.3, 0.0, 0.0, 0.0)
    assert h.trimmed and not h.covers(h.span[0] - 0.01) and h.covers(h.span[0])


def test_a_fill_in_keeps_to_max_duration_so_it_cannot_undo_the_trimming():
    """The trajectory's history reaches back 120 s; a node keeping 10 s takes only those."""
    ref = Circle()
    h = ReferenceHistory(max_duration=10.0)
    for k in range(1500):                                  # 0 … 29.98 s, trimmed
        h.add(k * 0.02, *ref.sample(k * 0.02))
    lo = h.span[0]
    assert lo >= 29.98 - 11.0 and not h.rest_before
    past = [(k * 0.2,) + ref.sample(k * 0.2) for k in range(150)]    # from the start
    assert h.prepend(past, rest_before=True) == 0 and not h.rest_before
    g = ReferenceHistory(max_duration=10.0)
    g.add(30.0, *ref.sample(30.0), since_start=30.0)
    n = g.prepend(past, rest_before=True)
    assert n == 50 and g.span[0] == pytest.approx(20.0) and not g.rest_before
    assert g.covers(20.0) and not g.covers(19.9)


def test_fill_ins_in_any_order_close_the_gap_before_the_stream():
    """An older fill-in first (to 7 s), then a newer one (to 12 s), the stream from 12.8 s:
    the newer one's samples after 7 s go in too, not a 5.8 s Hermite gap."""
    ref = Lemniscate()
    h = ReferenceHistory()
    older = [(k * 0.2,) + ref.sample(k * 0.2) for k in range(36)]     # 0 … 7.0
    newer = [(k * 0.2,) + ref.sample(k * 0.2) for k in range(61)]     # 0 … 12.0
    assert h.prepend(older, rest_before=True) == 36
    h.add(12.8, *ref.sample(12.8), since_start=12.8)
    assert h.rest_before and h.joined_in_motion       # the fill-in reaches the start
    assert h.prepend(newer, rest_before=True) == 25   # 7.2 … 12.0
    assert h.prepend(older, rest_before=True) == 0
    assert all(b > a for a, b in zip(h._t, h._t[1:]))
    for t in (3.3, 9.1, 11.9, 12.5):
        assert h.sample(t)[:2] == pytest.approx(ref.sample(t)[:2], abs=2e-5), t
