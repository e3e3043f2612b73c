"""LockStep (nodes/robot/lockstep.py), without DDS: which inputs of ``t`` a step waits for,
and that a held step run without them is counted (the run is then not the offline one)."""
from __future__ import annotations

import math

from formation_ros.core.reference import ReferenceHistory
from formation_ros.nodes.robot.lockstep import LockStep


class Pose:
    def __init__(self, t: float = math.nan):
        self.t = t


def make(pred=True, others=()):
    hist = ReferenceHistory(10.0)
    steps = []
    lock = LockStep(True, hist, Pose() if pred else None,
                    lambda t, stamp, clock_t: steps.append(t), lambda: 0.0, others)
    return lock, hist, steps


def test_a_follower_waits_for_the_reference_the_pose_ahead_and_the_delay_of_its_instant():
    lock, hist, steps = make()
    lock.offer(1.0, None, 1.0)
    assert lock.pending == (1.0, None) and steps == []       # nothing of 1.0 yet
    hist.add(1.0, 0.0, 0.0, 0.0, 0.0)
    lock.retry()
    assert steps == []
    lock.pred.t = 1.0                                        # the pose ahead of 1.0
    lock.retry()
    assert steps == []
    lock.on_delay(1.0)                                       # its delay of 1.0
    lock.retry()
    assert steps == [1.0] and lock.pending is None and lock.forced == 0


def test_the_pose_ahead_is_waited_for_even_while_the_predecessor_says_it_waits():
    """At the start a predecessor's "waiting" status can reach us after its first delay:
    its delay is then not waited for (it may not step), but its position, which its
    simulator publishes whatever its node does, still is."""
    lock, hist, steps = make()
    hist.add(1.0, 0.0, 0.0, 0.0, 0.0)
    lock.on_pred_status(False)
    lock.pred.t = 0.99
    assert lock.waits(1.0)
    lock.pred.t = 1.0
    assert not lock.waits(1.0)                               # no delay of 1.0 needed
    lock.on_pred_status(True)
    assert lock.waits(1.0)                                   # running: its delay is


def test_a_guarded_robot_ahead_is_waited_for_once_heard():
    far = Pose()
    lock, hist, steps = make(others=[far])
    hist.add(1.0, 0.0, 0.0, 0.0, 0.0)
    lock.pred.t = 1.0
    lock.on_delay(1.0)
    assert not lock.waits(1.0)         # never heard (not on the floor): not waited for
    far.t = 0.99
    assert lock.waits(1.0)
    far.t = 1.0
    assert not lock.waits(1.0)


def test_a_held_step_run_without_its_inputs_is_counted_with_its_instant():
    lock, hist, steps = make(pred=False)
    lock.offer(2.0, None, 2.0)                               # no reference of 2.0
    lock.flush()                                             # the next own sample came
    assert steps == [2.0] and lock.forced == 1 and lock.first_forced == 2.0
    hist.add(2.02, 0.0, 0.0, 0.0, 0.0)
    lock.offer(2.02, None, 2.02)                             # ready: runs at once
    lock.offer(2.04, None, 2.04)
    hist.add(2.04, 0.0, 0.0, 0.0, 0.0)
    lock.retry()                                             # ran when its input came
    assert steps == [2.0, 2.02, 2.04] and lock.forced == 1


def test_on_wall_time_nothing_waits():
    lock = LockStep(False, ReferenceHistory(10.0), Pose(), lambda *a: None, lambda: 0.0)
    assert not lock.waits(5.0)


def test_a_predecessor_that_stops_running_frees_a_held_step_only_if_its_position_is_in():
    lock, hist, steps = make()
    hist.add(1.0, 0.0, 0.0, 0.0, 0.0)
    lock.offer(1.0, None, 1.0)
    lock.on_pred_status(False)         # no delay of 1.0 will come, but its position will
    assert steps == [] and lock.pending == (1.0, None)
    lock.pred.t = 1.0
    lock.retry()
    assert steps == [1.0] and lock.forced == 0
