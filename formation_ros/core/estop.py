"""The convoy e-stop's state, free of ROS: which command is newest, and who has acknowledged.

Every node of the convoy holds an :class:`EstopLatch`. A command heard on the e-stop topic
(a plain ``std_msgs/Bool`` from ``ros2 topic pub``) gets a *generation*:
``max(wall time in ns, newest generation known + 1)`` (:meth:`EstopLatch.hear`). The node
passes it on over the latched relay topic, and every node that adopts a newer state passes
it on in turn, so one node hearing the command is enough and a node started later learns
the newest state from whichever node it meets first.

Ordering: the newest generation wins (:meth:`EstopLatch.offer`), so a stale latched sample
can neither re-engage nor re-release. On equal generations with different states (two
commands at the same nanosecond) engaged wins. The wall-time part orders commands heard by
nodes that have not yet heard from each other; the ``+ 1`` orders a command after every
state the node already knows. Two opposite commands closer together than the delivery
time between nodes (milliseconds on one host) may resolve either way; the convoy still
ends in one state.
"""
from __future__ import annotations

from typing import Iterable, NamedTuple


class EstopCommand(NamedTuple):
    """One e-stop state: engaged or released, with its generation (ns) and its origin."""

    engaged: bool
    generation: int
    origin: str = ''

    def newer_than(self, other: 'EstopCommand | None') -> bool:
        if other is None:
            return True
        if self.generation != other.generation:
            return self.generation > other.generation
        return self.engaged and not other.engaged


class EstopLatch:
    """The newest e-stop state a node knows (None until it knows one)."""

    def __init__(self) -> None:
        self.state: EstopCommand | None = None

    @property
    def known(self) -> bool:
        return self.state is not None

    @property
    def engaged(self) -> bool:
        return self.state is not None and self.state.engaged

    @property
    def generation(self) -> int:
        return self.state.generation if self.state is not None else 0

    def hear(self, engaged: bool, now_ns: int, origin: str = '',
             force: bool = False) -> EstopCommand | None:
        """A command heard directly (the e-stop topic, a service, a tool) at wall time
        ``now_ns``: the new state to adopt and pass on, or None if it changes nothing
        (the same state again, e.g. a publisher repeating at 1 Hz). ``force``: a new
        generation even so (a tool that may not know the newest state yet)."""
        engaged = bool(engaged)
        if not force and self.state is not None and self.state.engaged == engaged:
            return None
        cmd = EstopCommand(engaged, max(int(now_ns), self.generation + 1), origin)
        self.state = cmd
        return cmd

    def offer(self, cmd: EstopCommand) -> bool:
        """A state passed on by another node: adopted (True) if newer than ours."""
        if not cmd.newer_than(self.state):
            return False
        self.state = cmd
        return True


class Acks:
    """Which robots report a wanted e-stop state: each robot's newest (engaged,
    generation) from its status; a robot acknowledges a command once its status shows the
    command's state at the command's generation or a newer one."""

    def __init__(self, robots: Iterable[str]) -> None:
        self.robots = list(robots)
        self.reported: dict[str, tuple[bool, int]] = {}

    def report(self, robot: str, engaged: bool, generation: int) -> None:
        if robot in self.robots:
            self.reported[robot] = (bool(engaged), int(generation))

    def missing(self, engaged: bool, generation: int = 0) -> list[str]:
        """The robots (in convoy order) whose status does not yet show the state."""
        out = []
        for r in self.robots:
            got = self.reported.get(r)
            if got is None or got[0] != bool(engaged) or got[1] < generation:
                out.append(r)
        return out
