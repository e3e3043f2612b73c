"""``khepera_sim`` under a stream model (``stream:=lab``): the robot, its mocap channel and its
odometry from ``core.streams``, the model ``sim.single`` runs offline.

The seeds are drawn as ``sim.single.simulate`` draws them for robot ``index`` (one stream of
random numbers per robot from ``seed * 7919 + 3 * index + 1``: the robot's slip, then the
mocap channel's seed, then the odometry's), and each capture instant samples the odometry,
captures the frame and delivers what has arrived in the same order, so a DDS run and
``formation_sim`` with the same seed and stream see the same frames.
"""
from __future__ import annotations

import random
from typing import Any

from formation_ros.core.streams import LabRobot, MocapChannel, OmegaSensor, StreamModel


class SimStream:
    """One simulated robot's lab stream: :attr:`robot` moves, :meth:`capture` samples."""

    def __init__(self, model: StreamModel, robot_model: Any, seed: int, index: int,
                 x: float, y: float, theta: float):
        self.model = model
        srng = random.Random(seed * 7919 + 3 * index + 1)
        self.robot = LabRobot(robot_model, model, srng, x, y, theta)
        self.channel = MocapChannel(model, random.Random(srng.random()))
        self.gyro = OmegaSensor(model, random.Random(srng.random()))

    def capture(self, t: float):
        """Capture instant ``t`` [s]: (the mocap frames delivered by ``t``, an odometry sample
        or None). Frames carry the pivot position, the rigid body's yaw, their header stamp
        (capture time, or receive time for an unstamped model) and receive time."""
        rb = self.robot
        w = self.gyro.sample(t, rb.true_omega)
        self.channel.capture(t, rb.x, rb.y, rb.theta)
        return self.channel.deliver(t), w

    @property
    def lost(self) -> int:
        """Frames lost in delivery gaps and dropouts."""
        return self.channel.lost
