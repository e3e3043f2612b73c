"""The e-stop's decisions, without ROS (formation_ros.core.estop)."""
from formation_ros.core.estop import Acks, EstopCommand, EstopLatch


def test_a_heard_command_gets_a_generation_after_every_known_state():
    latch = EstopLatch()
    assert not latch.known and not latch.engaged
    a = latch.hear(True, 1000)
    assert a == EstopCommand(True, 1000, '')
    # a clock behind the newest known state still orders the next command after it
    b = latch.hear(False, 10)
    assert b.generation == 1001 and not latch.engaged


def test_the_same_state_again_changes_nothing_unless_forced():
    latch = EstopLatch()
    latch.hear(True, 5)
    assert latch.hear(True, 9) is None and latch.generation == 5
    assert latch.hear(True, 9, force=True).generation == 9


def test_the_newest_state_wins_and_a_stale_one_is_refused():
    latch = EstopLatch()
    assert latch.offer(EstopCommand(True, 100))
    assert latch.offer(EstopCommand(False, 200))
    # a stale latched sample from a node that had not caught up: neither re-engages ...
    assert not latch.offer(EstopCommand(True, 150))
    assert not latch.engaged
    assert latch.offer(EstopCommand(True, 300))
    # ... nor re-releases
    assert not latch.offer(EstopCommand(False, 250))
    assert latch.engaged and latch.generation == 300


def test_on_equal_generations_engaged_wins():
    latch = EstopLatch()
    latch.offer(EstopCommand(False, 7))
    assert latch.offer(EstopCommand(True, 7))
    assert not latch.offer(EstopCommand(False, 7))
    assert not latch.offer(EstopCommand(True, 7))     # the same state again
    assert latch.engaged


def test_acks_name_the_robots_that_do_not_report_the_state_of_the_command():
    acks = Acks(['a', 'b', 'c'])
    assert acks.missing(True, 10) == ['a', 'b', 'c']
    acks.report('a', True, 10)
    acks.report('b', True, 9)      # an older generation: not this command
    acks.report('c', False, 11)    # another state
    acks.report('zz', True, 10)    # not of the convoy
    assert acks.missing(True, 10) == ['b', 'c']
    acks.report('b', True, 12)     # a newer generation of the same state counts
    assert acks.missing(True, 10) == ['c']
    assert acks.missing(False, 11) == ['a', 'b']


def test_the_estop_tool_takes_robots_as_a_list_or_comma_separated_and_keeps_ros_args():
    from formation_ros.convoy.estop import main, parse_args

    a, ros = parse_args(['--release', '--robots', 'a,b', 'c', '--ros-args', '-p', 'x:=1'])
    assert a.release and a.robots == ['a', 'b', 'c'] and ros == ['--ros-args', '-p', 'x:=1']
    a, ros = parse_args([])
    assert not a.release and a.robots is None and ros == [] and a.timeout == 5.0
    assert main(['--timeout', '0']) == 2 and main(['--bogus']) == 2
