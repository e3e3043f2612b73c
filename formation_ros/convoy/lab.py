"""``--lab`` for the simulated convoy (``convoy --lab``, ``convoy.launch.py lab:=true``): the
simulated robots on the ``lab`` stream model, the robots on the robust heading estimator and
the aligned speed law (docs/heading.md, "The convoy under --lab", has the figures).

Data only, so the runner and the launch file set the same parameters.
"""
from __future__ import annotations

from formation_ros.core.streams import stream_preset

STREAM = 'lab'
SIM_PARAMS = {'stream': STREAM}
"""khepera_sim: bursts, gaps, pivot lever arm, glitches, noise, motor lag; odometry on
``/{name}/odom`` stamped by the robot's clock."""
ROBOT_PARAMS = {'attitude_observer': 'robust', 'speed_law': 'aligned'}
"""leader / follower: the robust estimator on the commanded ω (the simulated robot does what
it is told, and its 10 Hz odometry lags the controller's steps: docs/heading.md), ν scaled by
the heading's alignment; watchdogs as by default (0.2 s, the pose timeout ``sim.single`` holds
a robot at under a stream model)."""
SILENT_AFTER = 3.0
"""sim_clock ``silent_after`` [s wall]: a delivery gap of the lab stream (1-5 s) silences its
robot, and the clock waits for it no longer than this (the default, 10 s, is for lost
messages of a lock-stepped run, which Fast DDS resends within its 3 s heartbeat period)."""
OFFLINE = {'stream': STREAM, 'attitude_observer': 'robust', 'measured_omega': False,
           'speed_law': 'aligned'}
"""``sim.single.SimConfig`` fields of the same set-up offline."""


def pace_lag(control_period: float, clock_step: float) -> float:
    """The lock-step clock's ``max_lag`` under lab streams: a robot steps once per mocap burst
    (an unstamped burst's frames share one receive instant), and a follower's step at its
    burst waits for its predecessor's data of that instant, which comes with the
    predecessor's next burst (another phase) or, failing that, is taken at its own next
    burst: two burst periods, plus a control period and a clock step. A delivery gap
    (1-5 s) silences a robot; the clock stops waiting for it after ``silent_after``."""
    return 2.0 * stream_preset(STREAM).burst_period + control_period + clock_step
