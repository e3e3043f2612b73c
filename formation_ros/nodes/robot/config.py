"""The robot nodes' parameters: who the robot is (:func:`robot_params`) and how it is
controlled and guarded (:func:`control_params`); docs/nodes.md is rendered from them."""
from __future__ import annotations

from ... import contract
from ...core.agent import Gains
from ...core.delay import DELAY_FORMS
from ...core.robot import RobotModel
from ..params import (Param, any_number, int_at_least, name_list, non_negative, one_of,
                      positive_number, robot_model_params)
from .turn_rate import turn_rate_params

LEADER = contract.ROBOT_EXES[0]
FOLLOWER = contract.ROBOT_EXES[1]

#: Gains that can be changed at runtime (a valid update rebuilds the agent atomically).
GAIN_NAMES = ('k_a', 'k_eta', 'k_beta', 'k_o', 'lambda_c', 'kappa', 'zeta',
              'delay_a', 'delay_b', 'delay_gamma')
GAIN_HI = 1e4
GAIN_DOC = {
    'k_a': 'attitude observer gain k_a of (8), > 0',
    'k_eta': 'position loop K_eta = k_eta I of (21)/(22a), > 0',
    'k_beta': 'auxiliary state K_beta = k_beta I of (21)/(22a), > 0',
    'k_o': "attitude loop gain k_o of (22b)/(24b), > 0 (not in the paper's Table 1)",
    'lambda_c': 'dirty-derivative cutoff lambda of (23) [rad/s], > 0',
    'kappa': 'velocity observer kappa of (28), > 0',
    'zeta': 'velocity observer zeta of (28), > 0',
    'delay_a': 'delay dynamics a of (19) (3 circle, 5 lemniscate), > 0',
    'delay_b': 'delay dynamics b of (19) [m], > 0',
    'delay_gamma': 'delay dynamics gamma of (19) [1/s], > 0',
}
#: the parameters a runtime update of the agent takes (the gains and the proximity guard)
AGENT_NAMES = GAIN_NAMES + ('safety_distance', 'guard_clearance')
TIMEOUT_NAMES = ('pose_timeout', 'predecessor_timeout', 'reference_timeout', 'delay_timeout')


def robot_params(role: str) -> list[Param]:
    """Parameters fixed for the node's life: who the robot is and what it is."""
    return [
        Param('robots', list(contract.DEFAULT_ROBOTS),
              'mocap rigid-body names in convoy order; robots[0] leads', name_list,
              read_only=True),
        Param('index', 0 if role == LEADER else -1,
              "this robot's place in robots (0 = leader; a follower needs -p index:=j, j >= 1)",
              int_at_least(-2**31), read_only=True),
    ] + robot_model_params()


def control_params(model: RobotModel) -> list[Param]:
    """Gains, timing, safety and topic parameters of a robot ``model``."""
    g = Gains()
    gains = [Param(n, float(getattr(g, n)), GAIN_DOC[n], positive_number, lo=0.0, hi=GAIN_HI)
             for n in GAIN_NAMES]
    return gains + [
        Param('delay_s0', g.delay_s0, 'initial delay state s_j(0) >= 0 [s]', non_negative,
              lo=0.0, hi=GAIN_HI, read_only=True),
        Param('delay_form', 'chain', 'chain: tau_j = tau_{j-1} + s_j; paper: tau_j = s_j + s_{j-1}',
              one_of(*DELAY_FORMS), read_only=True),
        Param('control_period', 0.02, "control period [s] (the paper's 20 ms)", positive_number,
              lo=0.001, hi=1.0, read_only=True),
        Param('init_heading', 0.0, 'initial attitude estimate theta_hat(0) [rad]', any_number,
              read_only=True),
        Param('world_frame', 'world', 'frame_id every mocap pose must carry',
              read_only=True),
        Param('history_duration', 300.0,
              'seconds of reference kept (must exceed the largest delay tau)', positive_number,
              lo=1.0, hi=86400.0, read_only=True),
        # safety
        Param('pose_timeout', 0.2, 'own mocap pose watchdog [s]', positive_number, lo=0.0, hi=60.0),
        Param('predecessor_timeout', 0.2, "predecessor's mocap pose watchdog [s]",
              positive_number, lo=0.0, hi=60.0),
        Param('reference_timeout', 0.25, 'reference watchdog [s]', positive_number,
              lo=0.0, hi=60.0),
        Param('delay_timeout', 0.25, "delay-chain watchdog (predecessor's delay) [s]",
              positive_number, lo=0.0, hi=60.0),
        Param('max_speed', 1.0, 'pose gate: fastest credible robot speed [m/s]', positive_number,
              lo=0.0, hi=100.0),
        Param('jump_margin', 0.05, 'pose gate: jump allowance on top of max_speed*dt [m]',
              non_negative, lo=0.0, hi=100.0),
        Param('safety_distance', model.safety_distance,
              'proximity guard: a follower closer than this to a robot ahead is held at '
              'zero [m]; 0 = off; default body diameter + 0.03', non_negative, lo=0.0,
              hi=100.0),
        Param('guard_clearance', 0.02,
              'proximity guard hysteresis: released beyond safety_distance + this [m]',
              non_negative, lo=0.0, hi=100.0),
        Param('shutdown', False, 'set true at run time to stop the robot (zero command) and '
              'end the node, as SIGTERM does'),
        Param('guard_ahead', 3, 'robots ahead the proximity guard watches (1 = predecessor)',
              int_at_least(1), lo=1, hi=1000, read_only=True),
        Param('telemetry_rate', 0.0, 'rate of estimated_pose, desired_pose and '
              'tracking_error [Hz], each only while it has a subscriber; 0 = every control '
              'step (the command and the delay chain always go out every step)',
              non_negative, lo=0.0, hi=1000.0, read_only=True),
        # topics
        Param('cmd_vel_stamped', False, 'publish geometry_msgs/TwistStamped, not Twist',
              read_only=True),
        Param('mocap_topic', contract.MOCAP_TOPIC, 'mocap pose topic; {name} = robot name',
              read_only=True),
        Param('cmd_vel_topic', contract.CMD_VEL_TOPIC, 'velocity command topic', read_only=True),
        Param('reference_topic', contract.REFERENCE_TOPIC, "leader's desired trajectory",
              read_only=True),
        Param('history_topic', contract.REFERENCE_HISTORY_TOPIC, "the reference's latched "
              'recent past: a follower started mid-run fills in x_d(t - tau) from it',
              read_only=True),
        Param('estop_topic', contract.ESTOP_TOPIC, 'convoy e-stop command (std_msgs/Bool; '
              'subscribed reliable + volatile: any publisher matches)', read_only=True),
        Param('estop_state_topic', contract.ESTOP_STATE_TOPIC, 'e-stop state every node passes '
              'on (latched; docs/interfaces.md)', read_only=True),
        Param('estop_required', False, 'never move before the e-stop state is known (a '
              'command or a passed-on state, e.g. a release): for a convoy whose e-stop '
              'publisher always runs', read_only=True),
    ] + turn_rate_params()
