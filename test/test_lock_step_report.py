"""The runner reports what the clock says when lock step lets go: the sim_clock's own
warning lines, read back from its log, up to the end of the scored run; and fails a run
in which a robot stalled or missed a control instant (convoy/verdict.py)."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from formation_ros.nodes.sim_clock import NS, PaceStream, SimClock
from formation_ros.convoy import verdict as lock_step_verdict


def _clock_log(path: Path, events: list[tuple[int, PaceStream]]) -> None:
    """Write the warnings SimClock._note_let_go logs for ``events`` (sim ns, stream)."""
    lines: list[str] = []
    fake = SimpleNamespace(let_go_topics=set(), let_go_count=0, silent_ns=3 * NS,
                           get_logger=lambda: SimpleNamespace(
                               warning=lambda m: lines.append(f'[WARN] [1.0] [sim_clock]: {m}')))
    for sim_ns, s in events:
        SimClock._note_let_go(fake, [s], sim_ns)
    path.write_text('\n'.join(['[INFO] [0.5] [sim_clock]: running at 4x'] + lines) + '\n')
    assert fake.let_go_count == len(events)


def test_let_go_lines_up_to_the_end_of_the_run_are_reported(tmp_path: Path) -> None:
    robot, ref = PaceStream('/khepera1/desired_pose'), PaceStream('/formation/reference')
    robot.stamp_ns, ref.stamp_ns = 12_300_000_000, None
    early = (12_340_000_000, robot)
    never = (20_000_000, ref)
    robot2 = PaceStream('/khepera2/desired_pose')
    robot2.stamp_ns = 60_700_000_000
    late = (60_720_000_000, robot2)             # the robots being stopped after the run
    log = tmp_path / 'sim_clock.log'
    _clock_log(log, [early, never, late])
    got = lock_step_verdict.let_go(log, 60.02)
    assert got == ['/khepera1/desired_pose at 12.340 s simulated: quiet for 3 s wall, '
                   '0.040 s simulated behind',
                   '/formation/reference at 0.020 s simulated: never heard'], got
    assert lock_step_verdict.let_go(log, 70.0)[-1].startswith('/khepera2/desired_pose at 60.720')


def test_no_clock_log_no_report(tmp_path: Path) -> None:
    assert lock_step_verdict.let_go(None, 10.0) == []            # no clock in this run
    assert lock_step_verdict.let_go(tmp_path / 'sim_clock.log', 10.0) == []   # no log written


def test_a_let_go_names_the_robot_and_the_instant_into_the_run() -> None:
    lines = ['/khepera1/desired_pose at 12.340 s simulated: quiet for 3 s wall, 0.040 s '
             'simulated behind', '/formation/reference at 10.020 s simulated: never heard']
    got = lock_step_verdict.stalls(lines, ['khepera0', 'khepera1'], 10.0)
    assert got == ['khepera1 stalled at t=2.340 s: the clock ran on without '
                   '/khepera1/desired_pose (quiet for 3 s wall, 0.040 s simulated behind)',
                   '/formation/reference stalled at t=0.020 s: the clock ran on without '
                   '/formation/reference (never heard)']


def test_every_control_instant_must_have_a_step() -> None:
    full = np.arange(51) * 0.02
    holed = np.delete(full, [10, 11, 30])
    assert lock_step_verdict.missing_steps(['a', 'b'], [full, full + 1e-9], 1.0, 0.02) == []
    assert lock_step_verdict.missing_steps(['a', 'b'], [full, holed], 1.0, 0.02) == [
        'b has no step at t=0.200 s and at 2 later instant(s)']
    assert lock_step_verdict.missing_steps(['a'], [full[:-1]], 1.0, 0.02) == [
        'a has no step at t=1.000 s']


def _series(name: str, n: int, period: float = 0.02):
    from formation_ros.analysis.metrics import RobotSeries
    t = np.arange(n) * period
    cols = {c: np.sin(t * (k + 1)) for k, c in enumerate(
        ('x', 'y', 'theta', 'ref_x', 'ref_y', 'theta_d', 'theta_hat', 'nu', 'omega', 'tau'))}
    return RobotSeries(name, t, **cols)


def test_a_step_that_leaves_the_offline_run_is_named_with_its_instant_and_cause() -> None:
    """Lock step promises each step is the offline one: the first that is not is named,
    and whether the robot was elsewhere (the simulator) or the step computed otherwise."""
    off = [_series('leader', 50), _series('follower 1', 50), _series('follower 2', 50)]
    same = [_series('leader', 50), _series('follower 1', 50), _series('follower 2', 50)]
    assert lock_step_verdict.departures(same, off, 0.02) == []
    # the monitor's ν, ω (unstamped Twists, matched by arrival) are not a step's output
    same[0].nu[3] += 1.0
    assert lock_step_verdict.departures(same, off, 0.02) == []
    moved, stepped = [_series(n, 50) for n in ('leader', 'follower 1', 'follower 2')], None
    moved[2].x[30:] += 1e-6
    moved[1].theta_hat[41] += 1e-3
    got = lock_step_verdict.departures(moved, off, 0.02)
    assert got == [
        'follower 1 left the offline run at t=0.820 s (its step alone (theta_hat 0.001 '
        'apart) first: position 0 m apart; 1 of 50 steps differ)',
        'follower 2 left the offline run at t=0.600 s (its position first: position 1e-06 m '
        'apart; 20 of 50 steps differ)'], got
    # below the tolerance (1e-9) is equal: the figures agree to 4e-16 in a held run
    stepped = [_series(n, 50) for n in ('leader', 'follower 1', 'follower 2')]
    stepped[0].tau[:] += 1e-12
    assert lock_step_verdict.departures(stepped, off, 0.02) == []


def test_a_run_that_never_reaches_its_end_names_whom_the_clock_let_go_of(tmp_path: Path) -> None:
    """A stalled robot that never recovers holds the run past the runner's deadline: the
    'run stalled' failure then names it and the instant too (a loaded full suite had one
    reach 0.74 s of 10 s in 128 s, with only 'the run stalled' to show for it)."""
    robot = PaceStream('/khepera1/desired_pose')
    robot.stamp_ns = 2_300_000_000
    log = tmp_path / 'sim_clock.log'
    _clock_log(log, [(2_340_000_000, robot)])
    why, broken = lock_step_verdict.unfinished(log, ['khepera0', 'khepera1'], 2.0, 2.74, 10.0)
    assert why == (' (t=0.740 s of 10); lock step broke: khepera1 stalled at t=0.340 s: the '
                   'clock ran on without /khepera1/desired_pose (quiet for 3 s wall, 0.040 s '
                   'simulated behind)'), why
    assert broken == [why.split('lock step broke: ')[1]]
    # before the first step, nothing to say; no let-go, only where it got to
    assert lock_step_verdict.unfinished(log, ['khepera0'], None, 0.0, 10.0) == ('', [])
    assert lock_step_verdict.unfinished(tmp_path / 'none.log', ['khepera0'], 2.0, 3.0, 10.0) == (
        ' (t=1.000 s of 10)', [])
