"""The one event loop of the offline runs: command timing between instants, and the order of a step."""
import pytest

from formation_ros.core.agent import RobotAgent
from formation_ros.core.reference import Circle, ReferenceHistory
from formation_ros.core.robot import KHEPERA_III, SimRobot
from formation_ros.sim.timeline import Delivery, Timeline


def test_advance_applies_each_queued_command_at_its_instant():
    tl = Timeline(1.0, 50.0, 0.02, 0.03, 1)
    log = []

    def apply(j, nu, om):
        log.append(('apply', nu))

    def move(j, dt):
        log.append(('move', pytest.approx(dt, abs=1e-12)))

    for t_apply, nu in ((0.03, 1.0), (0.04, 2.0), (0.05, 3.0)):
        tl.queue(0, t_apply, nu, 0.0)
    tl.advance(0, 0.02, 0.04, apply, move)
    assert log == [('move', 0.01), ('apply', 1.0), ('move', 0.01)]
    log.clear()
    tl.advance(0, 0.04, 0.06, apply, move)      # 0.04 is due at the instant: before moving
    assert log == [('apply', 2.0), ('move', 0.01), ('apply', 3.0), ('move', 0.01)]
    assert tl.pending == [[]]


def test_run_steps_on_the_control_grid_and_commands_arrive_latency_later():
    """A leader on 100 Hz mocap, 20 ms control, 30 ms latency: a step every other instant,
    each on a reference already published up to it, its command applied 30 ms later."""
    tl = Timeline(2.0, 100.0, 0.02, 0.03, 1)
    ref = Circle()
    history = ReferenceHistory()
    robot = SimRobot(KHEPERA_III, 0.3, 0.0, 1.57)
    clock = [0.0]
    steps, applied, instants = [], [], []

    def sense(j, t):
        # published every control period up to t before the agents read it
        assert t - 0.02 < history.span[1] <= t + 1e-9
        return (Delivery(t, t, robot.x, robot.y),)

    def apply(j, nu, om):
        applied.append(clock[0])
        robot.command(nu, om)

    def move(j, dt):
        clock[0] += dt
        robot.advance(dt)

    tl.run([RobotAgent(0)], history, 3, sense, lambda j, out: steps.append(out.t), apply, move,
           ref=ref, after=instants.append)
    assert instants == pytest.approx([k * 0.01 for k in range(201)])
    assert steps == pytest.approx([k * 0.02 for k in range(101)])
    # commands of the last step or so are still in flight when the run ends
    assert applied == pytest.approx([t + 0.03 for t in steps if t + 0.03 < 2.01], abs=1e-12)
