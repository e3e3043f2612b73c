"""``--lab`` for the simulated convoy (``convoy --lab``, ``convoy.launch.py lab:=true``): the
simulated robots on the ``lab`` stream model, the robots on the robust heading estimator
with their measured odometry (issue 13).

Data only, so the runner and the launch file set the same parameters.
"""
from __future__ import annotations

from formation_ros.bag.topics import ODOM_TOPIC
from formation_ros.core.streams import stream_preset

STREAM = "lab"
SIM_PARAMS = {"stream": STREAM}
"""khepera_sim: bursts, gaps, pivot lever arm, glitches, noise, motor lag; odometry on
``/{name}/odom`` stamped by the robot's clock."""
ROBOT_PARAMS = {"attitude_observer": "robust", "omega_topic": ODOM_TOPIC, "omega_type": "odometry"}
"""leader / follower: the robust estimator, fed the measured turn rate."""
OFFLINE = {"stream": STREAM, "attitude_observer": "robust", "measured_omega": True}
"""``core.sim.SimConfig`` fields of the same set-up offline."""


def pace_lag(control_period: float, clock_step: float) -> float:
    """The lock-step clock's ``max_lag`` under lab streams: the robots step once per mocap
    burst (an unstamped burst's frames share one receive instant), so the clock may run one
    burst period and one control period ahead of them; a delivery gap (1-5 s) silences a
    robot, and the clock stops waiting for it after ``silent_after``."""
    return stream_preset(STREAM).burst_period + control_period + clock_step
