"""The test-only clock offset of robot nodes (formation_ros/nodes/robot/clock_offset.py)."""
from __future__ import annotations

from rclpy.clock import Clock, ClockType

from formation_ros.nodes.robot.clock_offset import ENV, OffsetClock, node_clock


class FakeNode:
    def __init__(self):
        self.clock = Clock(clock_type=ClockType.STEADY_TIME)

    def get_clock(self):
        return self.clock


def test_unset_the_node_reads_its_own_clock(monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    n = FakeNode()
    assert node_clock(n) is n.clock


def test_set_the_node_reads_its_clock_that_far_ahead(monkeypatch):
    monkeypatch.setenv(ENV, '0.05')
    n = FakeNode()
    c = node_clock(n)
    assert isinstance(c, OffsetClock) and c.offset_ns == 50_000_000
    before = n.clock.now().nanoseconds
    got = c.now()
    after = n.clock.now().nanoseconds
    assert before + 50_000_000 <= got.nanoseconds <= after + 50_000_000
    assert got.clock_type == ClockType.STEADY_TIME and c.clock_type == ClockType.STEADY_TIME
