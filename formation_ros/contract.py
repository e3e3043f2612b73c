"""The convoy's interface (docs/interfaces.md): every topic, its type and QoS, and the robots.

Nodes, bag tools, the convoy runner and the launch file all take names from here. The
module is data and imports no rclpy; the QoS profiles (``SENSOR_QOS`` ...) are built from
rclpy on first use, so the ROS-free tools (report, the plan of the launch file) stay so.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

DEFAULT_ROBOTS: tuple[str, ...] = ('khepera0', 'khepera1', 'khepera2')
ROBOT_EXES = ('leader', 'follower')

# --------------------------------------------------------------------------- message types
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
HEADER = 'std_msgs/msg/Header'
CLOCK = 'rosgraph_msgs/msg/Clock'
IMU = 'sensor_msgs/msg/Imu'

POSE_TYPES = (POSE_STAMPED, POSE_2D, ODOMETRY)
COMMAND_TYPES = (TWIST, TWIST_STAMPED)
MEASURED_RATE_TYPES = (ODOMETRY, IMU)
"""A robot's measured turn rate (``omega_topic``): header-stamped on the robot's clock."""
RATE_TYPES = MEASURED_RATE_TYPES + COMMAND_TYPES

# --------------------------------------------------------------------------- topic names
# Per-robot names are templates: ``{name}`` is the robot's name (``robots[index]``).
MOCAP_TOPIC = '/vrpn_mocap/{name}/pose'   # vrpn_mocap's naming
CMD_VEL_TOPIC = '/{name}/cmd_vel'
DELAY_TOPIC = '/{name}/delay'
ESTIMATED_POSE_TOPIC = '/{name}/estimated_pose'
DESIRED_POSE_TOPIC = '/{name}/desired_pose'
TRACKING_ERROR_TOPIC = '/{name}/tracking_error'
STATUS_TOPIC = '/{name}/status'
ODOM_TOPIC = '/{name}/odom'
#: ``khepera_sim`` in lock step (``std_msgs/Header``, reliable): the simulated instant from
#: which the robot's newest command acts; the sim clock paces on it, so that no clock tick
#: reaches a simulator before the command of the step before it
CMD_TAKEN_TOPIC = '/{name}/cmd_taken'
"""A robot's measured turn rate (``nav_msgs/Odometry``, header on the robot's clock): what
``khepera_sim`` publishes under a lab stream and the robot nodes read with ``omega_topic``."""

REFERENCE_TOPIC = '/formation/reference'
#: The reference's recent past (``MultiDOFJointTrajectory``, latched, refreshed every
#: second: ``header.stamp`` the motion's start, each point's ``time_from_start`` its time
#: since then), for a follower that comes up mid-run and needs ``x_d(t − τ)`` before its
#: own start. Not recorded in bags: the reference stream holds the same samples.
REFERENCE_HISTORY_TOPIC = '/formation/reference_history'
PATH_TOPIC = '/formation/desired_path'
#: The lab's e-stop command (std_msgs/Bool; nodes subscribe reliable + volatile, which
#: matches volatile and transient-local publishers alike).
ESTOP_TOPIC = '/formation/estop'
#: The e-stop state every node passes on (DiagnosticStatus: level ERROR engaged / OK
#: released, value ``generation``), transient local: a node started later learns it.
ESTOP_STATE_TOPIC = '/formation/estop_state'
ESTOP_SERVICE = '/formation/estop'          # std_srvs/SetBool on the trajectory node
START_SERVICE = '/trajectory/start'         # std_srvs/Trigger: start a manual trajectory
DIAGNOSTICS_TOPIC = '/diagnostics'
CLOCK_TOPIC = '/clock'
#: the ``convoy`` runner's monitor: the newest instant every robot has been seen at
PROGRESS_TOPIC = '/convoy_monitor/progress'
#: the recorder's progress in the ``convoy`` runner (``std_msgs/Header``, reliable): the
#: newest instant every per-step topic has reached the bag; the sim clock paces on it
RECORD_PROGRESS_TOPIC = '/convoy_monitor/record_progress'

PER_STEP_TOPICS = (DELAY_TOPIC, ESTIMATED_POSE_TOPIC, DESIRED_POSE_TOPIC, TRACKING_ERROR_TOPIC)
"""A robot's topics with one header-stamped message at every control step."""


def robot_topic(template: str, name: str) -> str:
    """A per-robot topic template filled in for robot ``name``."""
    return template.format(name=name)


def mocap_topic(robot: str) -> str:
    """The mocap pose topic of one rigid body."""
    return robot_topic(MOCAP_TOPIC, robot)


# --------------------------------------------------------------------------- robots

def robot_exe(index: int) -> str:
    """The executable that runs robot ``index``: robot 0 leads."""
    return ROBOT_EXES[0] if index == 0 else ROBOT_EXES[1]


def robot_node_name(index: int) -> str:
    """The ROS node name of robot ``index`` (``leader``, ``follower_1``, ...)."""
    return 'leader' if index == 0 else f'follower_{index}'


def robot_label(index: int) -> str:
    """How reports and tables name robot ``index`` (``leader``, ``follower 1``, ...)."""
    return 'leader' if index == 0 else f'follower {index}'


# --------------------------------------------------------------------------- QoS
# Named profiles; :func:`qos` (or the module attributes below) turns them into rclpy's.
QOS_SPECS = {
    # mocap input: qos_profile_sensor_data (best effort, volatile, depth 5)
    'sensor': ('best_effort', 'volatile', 5),
    'reliable': ('reliable', 'volatile', 10),
    # the reference stream: deep enough for a catch-up burst of a held clock
    'reference': ('reliable', 'volatile', 50),
    # statuses, the desired path, the e-stop state: a late subscriber still gets the last
    'latched': ('reliable', 'transient_local', 1),
    # subscriptions to several latched publishers: every one's sample
    'latched_sub': ('reliable', 'transient_local', 50),
    # /clock: reliable matches rclpy's best-effort TimeSource and any reliable recorder
    'clock': ('reliable', 'volatile', 10),
}
_QOS_NAMES = {'SENSOR_QOS': 'sensor', 'RELIABLE_QOS': 'reliable', 'REFERENCE_QOS': 'reference',
              'LATCHED_QOS': 'latched', 'LATCHED_SUB_QOS': 'latched_sub', 'CLOCK_QOS': 'clock'}
_built: dict = {}


def qos(name: str, depth: int | None = None):
    """The rclpy ``QoSProfile`` of profile ``name`` (keep last ``depth``, default the profile's)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliability, durability, default_depth = QOS_SPECS[name]
    return QoSProfile(history=HistoryPolicy.KEEP_LAST,
                      depth=default_depth if depth is None else depth,
                      reliability=ReliabilityPolicy[reliability.upper()],
                      durability=DurabilityPolicy[durability.upper()])


def __getattr__(attr: str):
    """``contract.SENSOR_QOS`` and the like: the profile, built once on first use."""
    if attr not in _QOS_NAMES:
        raise AttributeError(f'module {__name__!r} has no attribute {attr!r}')
    if attr not in _built:
        _built[attr] = qos(_QOS_NAMES[attr])
    return _built[attr]


# --------------------------------------------------------------------------- topic lists

@dataclass(frozen=True)
class TopicSpec:
    """One topic of the contract: its name, type and named QoS profile (:data:`QOS_SPECS`)."""

    name: str
    msgtype: str
    qos: str = 'reliable'
    depth: int = 10


def odom_topics(robots: Sequence[str] = DEFAULT_ROBOTS, topic: str = ODOM_TOPIC) -> list[TopicSpec]:
    """The robots' odometry topics, for a recorder of a lab-stream run (not in
    :func:`convoy_topics`: a robot without odometry has none)."""
    return [TopicSpec(robot_topic(topic, name), ODOMETRY, 'sensor', 10) for name in robots]


def step_topics(robots: Sequence[str] = DEFAULT_ROBOTS) -> list[str]:
    """The topics with one header-stamped message (or more) at every control instant."""
    per_robot = [mocap_topic(r) for r in robots] + [
        robot_topic(t, r) for r in robots for t in PER_STEP_TOPICS]
    return per_robot + [REFERENCE_TOPIC]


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
            TopicSpec(robot_topic(CMD_VEL_TOPIC, name), TWIST_STAMPED if cmd_vel_stamped else TWIST),
            TopicSpec(robot_topic(DELAY_TOPIC, name), JOINT_STATE),
            TopicSpec(robot_topic(ESTIMATED_POSE_TOPIC, name), POSE_STAMPED),
            TopicSpec(robot_topic(DESIRED_POSE_TOPIC, name), POSE_STAMPED),
            TopicSpec(robot_topic(TRACKING_ERROR_TOPIC, name), VECTOR3_STAMPED),
            TopicSpec(robot_topic(STATUS_TOPIC, name), DIAGNOSTIC_STATUS, 'latched', 1),
        ]
    specs += [
        TopicSpec(DIAGNOSTICS_TOPIC, DIAGNOSTIC_ARRAY),
        TopicSpec(REFERENCE_TOPIC, MULTI_DOF_TRAJECTORY, 'reference', 50),
        TopicSpec(PATH_TOPIC, PATH, 'latched', 1),
        TopicSpec(ESTOP_TOPIC, BOOL, 'latched', 1),
        TopicSpec(ESTOP_STATE_TOPIC, DIAGNOSTIC_STATUS, 'latched', 1),
    ]
    if include_clock:
        specs.append(TopicSpec(CLOCK_TOPIC, CLOCK, 'sensor', 10))
    return specs
