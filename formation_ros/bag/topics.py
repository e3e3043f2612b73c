"""The convoy's topics, from docs/interfaces.md: what ``record`` subscribes to.

No rclpy here: the list is data, used by the recorder, the replay and the report.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

DEFAULT_ROBOTS: tuple[str, ...] = ('khepera0', 'khepera1', 'khepera2')

POSE_STAMPED = 'geometry_msgs/msg/PoseStamped'
POSE_2D = 'geometry_msgs/msg/Pose2D'
ODOMETRY = 'nav_msgs/msg/Odometry'
TWIST = 'geometry_msgs/msg/Twist'
TWIST_STAMPED = 'geometry_msgs/msg/TwistStamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
DIAGNOSTIC_STATUS = 'diagnostic_msgs/msg/DiagnosticStatus'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
MULTI_DOF_TRAJECTORY = 'trajectory_msgs/msg/MultiDOFJointTrajectory'
PATH = 'nav_msgs/msg/Path'
BOOL = 'std_msgs/msg/Bool'
CLOCK = 'rosgraph_msgs/msg/Clock'
IMU = 'sensor_msgs/msg/Imu'

#: The lab's e-stop command (std_msgs/Bool; nodes subscribe reliable + volatile, which
#: matches volatile and transient-local publishers alike).
ESTOP_TOPIC = '/formation/estop'
#: The e-stop state every node passes on (DiagnosticStatus: level ERROR engaged / OK
#: released, value ``generation``), transient local: a node started later learns it.
ESTOP_STATE_TOPIC = '/formation/estop_state'

POSE_TYPES = (POSE_STAMPED, POSE_2D, ODOMETRY)
COMMAND_TYPES = (TWIST, TWIST_STAMPED)
MEASURED_RATE_TYPES = (ODOMETRY, IMU)
"""A robot's measured turn rate (``omega_topic``): header-stamped on the robot's clock."""
RATE_TYPES = MEASURED_RATE_TYPES + COMMAND_TYPES


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract.

    ``qos`` is ``'sensor'`` (best effort, depth 5: mocap), ``'latched'`` (reliable,
    transient local) or ``'reliable'`` (reliable, volatile).
    """

    name: str
    msgtype: str
    qos: str = 'reliable'
    depth: int = 10


ODOM_TOPIC = '/{name}/odom'
"""A robot's measured turn rate (``nav_msgs/Odometry``, header on the robot's clock): what
``khepera_sim`` publishes under a lab stream and the robot nodes read with ``omega_topic``."""


def odom_topics(robots: Sequence[str] = DEFAULT_ROBOTS, topic: str = ODOM_TOPIC) -> list[TopicSpec]:
    """The robots' odometry topics, for a recorder of a lab-stream run (not in
    :func:`convoy_topics`: a robot without odometry has none)."""
    return [TopicSpec(topic.format(name=name), ODOMETRY, 'sensor', 10) for name in robots]


def mocap_topic(robot: str) -> str:
    """The mocap pose topic of one rigid body (vrpn_mocap's naming)."""
    return f'/vrpn_mocap/{robot}/pose'


#: the recorder's progress in the ``convoy`` runner (``std_msgs/Header``, reliable): the
#: newest instant every per-step topic has reached the bag; the sim clock paces on it
RECORD_PROGRESS_TOPIC = '/convoy_monitor/record_progress'


def step_topics(robots: Sequence[str] = DEFAULT_ROBOTS) -> list[str]:
    """The topics with one header-stamped message (or more) at every control instant."""
    per_robot = [mocap_topic(r) for r in robots] + [
        f'/{r}/{t}' for r in robots
        for t in ('delay', 'estimated_pose', 'desired_pose', 'tracking_error')]
    return per_robot + ['/formation/reference']


def convoy_topics(
    robots: Sequence[str] = DEFAULT_ROBOTS,
    *,
    cmd_vel_stamped: bool = False,
    include_clock: bool = True,
) -> list[TopicSpec]:
    """Every convoy topic of the contract, for ``robots`` (robot 0 is the leader)."""
    specs: list[TopicSpec] = []
    for name in robots:
        specs += [
            TopicSpec(mocap_topic(name), POSE_STAMPED, 'sensor', 5),
            TopicSpec(f'/{name}/cmd_vel', TWIST_STAMPED if cmd_vel_stamped else TWIST),
            TopicSpec(f'/{name}/delay', JOINT_STATE),
            TopicSpec(f'/{name}/estimated_pose', POSE_STAMPED),
            TopicSpec(f'/{name}/desired_pose', POSE_STAMPED),
            TopicSpec(f'/{name}/tracking_error', VECTOR3_STAMPED),
            TopicSpec(f'/{name}/status', DIAGNOSTIC_STATUS, 'latched', 1),
        ]
    specs += [
        TopicSpec('/diagnostics', DIAGNOSTIC_ARRAY),
        TopicSpec('/formation/reference', MULTI_DOF_TRAJECTORY, 'reliable', 50),
        TopicSpec('/formation/desired_path', PATH, 'latched', 1),
        TopicSpec(ESTOP_TOPIC, BOOL, 'latched', 1),
        TopicSpec(ESTOP_STATE_TOPIC, DIAGNOSTIC_STATUS, 'latched', 1),
    ]
    if include_clock:
        specs.append(TopicSpec('/clock', CLOCK, 'sensor', 10))
    return specs
