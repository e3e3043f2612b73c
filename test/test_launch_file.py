"""launch/convoy.launch.py against stand-ins for `launch`/`launch_ros` (not installable here).

The stand-ins take only the keyword arguments the real classes take, record what the
launch file builds, and evaluate its OpaqueFunction the way `ros2 launch` does: every
declared argument gets its default unless the command line set it. rclpy is blocked
while the launch file loads, so this runs on a machine without it.
"""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path
from typing import Any, Callable

import pytest

from formation_ros.paths import config_file
from formation_ros import contract
from formation_ros.convoy.cli import parse_args
from formation_ros.convoy.dds import PROFILE, PROFILE_VARS
from formation_ros.convoy.plan import MONITOR_LAG, file_params, make_plan

LAUNCH_FILE = Path(__file__).resolve().parent.parent / 'launch' / 'convoy.launch.py'


class DeclareLaunchArgument:
    def __init__(self, name: str, *, default_value: str | None = None,
                 description: str | None = None, choices: list[str] | None = None) -> None:
        if choices is not None and default_value not in choices:
            raise ValueError(f'{name}: default {default_value!r} not in {choices}')
        self.name, self.default_value, self.choices = name, default_value, choices


class OpaqueFunction:
    def __init__(self, *, function: Callable[..., Any], args: Any = None,
                 kwargs: Any = None) -> None:
        self.function = function


class LaunchConfiguration:
    def __init__(self, variable_name: str, *, default: str | None = None) -> None:
        self.variable_name = variable_name

    def perform(self, context: types.SimpleNamespace) -> str:
        return context.launch_configurations[self.variable_name]


class LaunchDescription:
    def __init__(self, initial_entities: list[Any] | None = None) -> None:
        self.entities = list(initial_entities or [])


class Node:
    def __init__(self, *, executable: str, package: str | None = None, name: str | None = None,
                 namespace: str | None = None, parameters: list[Any] | None = None,
                 remappings: list[Any] | None = None, ros_arguments: list[str] | None = None,
                 arguments: list[str] | None = None, output: str = 'log',
                 additional_env: dict[str, str] | None = None) -> None:
        self.executable, self.package, self.name = executable, package, name
        self.parameters = parameters or []
        self.additional_env = additional_env

    @property
    def overrides(self) -> dict[str, Any]:
        merged: dict[str, Any] = {}
        for item in self.parameters:
            if isinstance(item, dict):
                merged.update(item)
        return merged


def _module(name: str, **attrs: Any) -> types.ModuleType:
    module = types.ModuleType(name)
    module.__dict__.update(attrs)
    return module


def launch(monkeypatch: pytest.MonkeyPatch, **argv: str) -> list[Node]:
    """`ros2 launch formation_ros convoy.launch.py k:=v ...`: the Node actions it starts."""
    fakes = {
        'launch': _module('launch', LaunchDescription=LaunchDescription),
        'launch.actions': _module('launch.actions', DeclareLaunchArgument=DeclareLaunchArgument,
                                  OpaqueFunction=OpaqueFunction),
        'launch.substitutions': _module('launch.substitutions',
                                        LaunchConfiguration=LaunchConfiguration),
        'launch_ros': _module('launch_ros'),
        'launch_ros.actions': _module('launch_ros.actions', Node=Node),
        'rclpy': None,  # importing it would raise ImportError
    }
    for name, module in fakes.items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location('convoy_launch', LAUNCH_FILE)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)

    description = module.generate_launch_description()
    declared = {e.name: e for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    assert set(declared) == {'sim', 'params_file', 'trajectory', 'waypoints_file',
                             'use_sim_time', 'clock_speed', 'lab', 'host'}
    assert set(argv) <= set(declared), f'unknown launch arguments {set(argv) - set(declared)}'
    context = types.SimpleNamespace(
        launch_configurations={n: argv.get(n, d.default_value) for n, d in declared.items()})
    nodes: list[Node] = []
    for entity in description.entities:
        if isinstance(entity, OpaqueFunction):
            nodes += entity.function(context) or []
        elif isinstance(entity, Node):
            nodes.append(entity)
    assert all(isinstance(n, Node) for n in nodes)
    return nodes


def started(nodes: list[Node]) -> list[tuple[str, int | None]]:
    return [(n.executable, n.overrides.get('index')) for n in nodes]


def test_default_is_the_simulated_three_robot_convoy(monkeypatch: pytest.MonkeyPatch) -> None:
    nodes = launch(monkeypatch)
    assert started(nodes) == [
        ('trajectory', None), ('leader', 0), ('follower', 1), ('follower', 2),
        ('khepera_sim', 0), ('khepera_sim', 1), ('khepera_sim', 2)]
    default_params = str(config_file('convoy.yaml'))
    for n in nodes:
        assert n.package == 'formation_ros'
        assert n.parameters[0] == default_params
        assert n.overrides['use_sim_time'] is False
    assert nodes[0].overrides['trajectory'] == 'circle'   # the params file's
    assert 'delay_a' not in nodes[0].overrides              # the params file's 3
    assert len({n.name for n in nodes}) == len(nodes)


def five_robots(tmp_path: Path) -> str:
    path = tmp_path / 'five.yaml'
    path.write_text('/**:\n  ros__parameters:\n'
                    '    robots: [r0, r1, r2, r3, r4]\n    control_period: 0.02\n')
    return str(path)


def test_five_robot_params_file_on_real_robots(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: Path) -> None:
    params = five_robots(tmp_path)
    nodes = launch(monkeypatch, params_file=params, sim='false')
    assert started(nodes) == [('trajectory', None), ('leader', 0), ('follower', 1),
                              ('follower', 2), ('follower', 3), ('follower', 4)]
    assert all(n.parameters[0] == params for n in nodes)


def test_five_robot_simulation_with_overrides(monkeypatch: pytest.MonkeyPatch,
                                              tmp_path: Path) -> None:
    nodes = launch(monkeypatch, params_file=five_robots(tmp_path), trajectory='lemniscate',
                   use_sim_time='true')
    sims = [index for executable, index in started(nodes) if executable == 'khepera_sim']
    assert sims == [0, 1, 2, 3, 4]
    assert nodes[0].executable == 'sim_clock'         # use_sim_time:=true brings the clock
    assert nodes[1].overrides['trajectory'] == 'lemniscate'
    assert nodes[0].overrides['use_sim_time'] is False          # the clock runs on wall time
    assert all(n.overrides['use_sim_time'] is True for n in nodes[1:])
    assert len({n.name for n in nodes}) == len(nodes)


def test_lab_streams(monkeypatch: pytest.MonkeyPatch) -> None:
    """lab:=true: the simulators on the lab stream model, the robots on the robust estimator
    and the aligned speed law (the parameters convoy --lab sets); off by default."""
    nodes = launch(monkeypatch, lab='true')
    for n in nodes:
        o = n.overrides
        if n.executable == 'khepera_sim':
            assert o['stream'] == 'lab' and 'attitude_observer' not in o
        elif n.executable in ('leader', 'follower'):
            assert (o['attitude_observer'], o['speed_law']) == ('robust', 'aligned') \
                and 'stream' not in o and 'omega_topic' not in o
        else:
            assert not {'stream', 'attitude_observer', 'omega_topic'} & set(o)
    for n in launch(monkeypatch):
        assert not {'stream', 'attitude_observer', 'omega_topic'} & set(n.overrides)


def test_params_file_without_robots_is_refused(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: Path) -> None:
    path = tmp_path / 'norobots.yaml'
    path.write_text('/**:\n  ros__parameters:\n    control_period: 0.02\n')
    with pytest.raises(ValueError, match='robots'):
        launch(monkeypatch, params_file=str(path))


def test_localhost_discovery_gets_the_wide_peer_profile(monkeypatch: pytest.MonkeyPatch,
                                                        tmp_path: Path) -> None:
    """16 simulated robots are 33 processes: past the 32 that LOCALHOST discovery reaches
    without the package's profile (test_dds_discovery.py), so every node gets it; the
    default 3-robot convoy (7 processes) keeps Fast DDS's stock settings."""
    for var in PROFILE_VARS:
        monkeypatch.delenv(var, raising=False)
    monkeypatch.delenv('RMW_IMPLEMENTATION', raising=False)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    sixteen = tmp_path / 'sixteen.yaml'
    sixteen.write_text('/**:\n  ros__parameters:\n    robots: ['
                       + ', '.join(f'r{i}' for i in range(16)) + ']\n')
    nodes = launch(monkeypatch, params_file=str(sixteen))
    assert len(nodes) == 33
    assert not any(n.executable == 'sim_clock' for n in nodes)
    assert all(n.additional_env == {PROFILE_VARS[0]: str(config_file(PROFILE))} for n in nodes)
    assert Path(nodes[0].additional_env[PROFILE_VARS[0]]).is_file()
    assert all(n.additional_env is None for n in launch(monkeypatch))          # 7 processes
    # without simulators the same 16 robots are 17 processes
    assert all(n.additional_env is None
               for n in launch(monkeypatch, params_file=str(sixteen), sim='false'))

    # a profile of the user's own wins; other discovery ranges need none
    monkeypatch.setenv(PROFILE_VARS[0], str(tmp_path / 'mine.xml'))
    assert all(n.additional_env is None for n in launch(monkeypatch, params_file=str(sixteen)))
    monkeypatch.delenv(PROFILE_VARS[0])
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    assert all(n.additional_env is None for n in launch(monkeypatch, params_file=str(sixteen)))


# ---------------------------------------------------------------- the launch file = the runner
def effective(parameters: list[Any]) -> dict[str, Any]:
    """What a node ends up with: each params file's wildcard section, then each dict."""
    out: dict[str, Any] = {}
    for item in parameters:
        out.update(file_params(item) if isinstance(item, str) else item)
    return out


def runner_nodes(tmp_path: Path, *argv: str) -> dict[str, tuple[str, dict[str, Any]]]:
    plan = make_plan(parse_args(list(argv)), tmp_path)
    files = [] if not plan.params_files else plan.params_files
    return {c.name: (c.exe, c.params if c.exe == 'sim_clock' else effective([*files, c.params]))
            for c in plan.children}


#: what only the runner sets, and why: it scores every step (telemetry_rate), starts the
#: paused clock itself after discovery, and its monitor is one more /clock subscriber and
#: one more stream the clock paces on
RUNNER_ONLY_COMMON = {'telemetry_rate': 0.0}


@pytest.mark.parametrize('trajectory,host', [('circle', False), ('lemniscate', False),
                                             ('waypoints', False), ('circle', True)])
def test_the_launch_file_runs_the_runners_convoy(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path, trajectory: str,
                                                 host: bool) -> None:
    """`ros2 launch ... trajectory:=T use_sim_time:=true [host:=true]` and `convoy
    --trajectory T [--host]` start the same nodes with the same parameters, but for what
    only the runner adds. robot_host is not renamed (its name would rename every node)."""
    launched = {n.name or n.executable: (n.executable, effective(n.parameters))
                for n in launch(monkeypatch, trajectory=trajectory, use_sim_time='true',
                                host=str(host).lower())}
    ran = runner_nodes(tmp_path, '--trajectory', trajectory, *(['--host'] if host else []))
    assert list(launched) == list(ran)
    assert [exe for exe, _ in launched.values()] == [exe for exe, _ in ran.values()]
    for name, (exe, params) in ran.items():
        mine = dict(launched[name][1])
        if exe == 'sim_clock':
            assert (params.pop('paused'), mine.pop('paused')) == (True, False)
            assert params.pop('min_subscribers') == mine.pop('min_subscribers') + 1
            assert params['pace_topics'].pop() == (
                f'std_msgs/msg/Header:{contract.PROGRESS_TOPIC}:{MONITOR_LAG:g}')
        else:
            for key, value in RUNNER_ONLY_COMMON.items():
                assert params.pop(key) == value and key not in mine, name
        assert mine == params, name
    trajectory_params = launched['trajectory'][1]
    assert trajectory_params['trajectory'] == trajectory
    assert trajectory_params['delay_a'] == (5.0 if trajectory == 'lemniscate' else 3.0)
    if trajectory == 'waypoints':
        assert Path(trajectory_params['waypoints_file']).is_file()


def test_the_lemniscate_keeps_a_params_files_own_delay_a(monkeypatch: pytest.MonkeyPatch,
                                                         tmp_path: Path) -> None:
    mine = tmp_path / 'mine.yaml'
    mine.write_text('/**:\n  ros__parameters:\n    robots: [a, b]\n    delay_a: 4.0\n')
    nodes = launch(monkeypatch, params_file=str(mine), trajectory='lemniscate')
    assert all('delay_a' not in n.overrides for n in nodes)
    assert effective(nodes[1].parameters)['delay_a'] == 4.0


def test_waypoints_file_argument(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    path = tmp_path / 'square.yaml'
    path.write_text('speed: 0.05\nclosed: true\nwaypoints:\n'
                    '  - [0.0, 0.0]\n  - [0.4, 0.0]\n  - [0.4, 0.4]\n  - [0.0, 0.4]\n')
    nodes = launch(monkeypatch, trajectory='waypoints', waypoints_file=str(path))
    assert all(n.overrides['waypoints_file'] == str(path) for n in nodes)
    sims = [n.overrides for n in nodes if n.executable == 'khepera_sim']
    # the simulators start behind the first waypoint along the first leg, 0.2 m apart,
    # each moved up to 4 cm at random (sim.single.default_layout)
    assert (sims[0]['x'], sims[0]['y']) == (pytest.approx(0.0, abs=0.05),) * 2
    assert (sims[1]['x'], sims[1]['y']) == (pytest.approx(-0.2, abs=0.05),
                                            pytest.approx(0.0, abs=0.05))


def test_sim_time_starts_the_clock_at_the_asked_speed(monkeypatch: pytest.MonkeyPatch) -> None:
    nodes = launch(monkeypatch, use_sim_time='true', clock_speed='4.0')
    clock = nodes[0]
    assert clock.executable == 'sim_clock' and clock.name == 'sim_clock'
    assert clock.parameters == [clock.overrides]       # no params file: not a convoy node
    assert clock.overrides['speed'] == 4.0 and clock.overrides['use_sim_time'] is False
    assert clock.overrides['paused'] is False
    assert clock.overrides['min_subscribers'] == len(nodes) - 1   # every other node
    assert all(n.overrides['use_sim_time'] is True for n in nodes[1:])
    assert not any(n.executable == 'sim_clock' for n in launch(monkeypatch))


def test_host_runs_every_robot_in_one_robot_host(monkeypatch: pytest.MonkeyPatch,
                                                 tmp_path: Path) -> None:
    """host:=true: one robot_host for the five robots, not renamed, with the indices and
    the lab parameters the separate robot nodes get; the clock still waits for every
    node's /clock subscription (each hosted robot has its own)."""
    separate = launch(monkeypatch, params_file=five_robots(tmp_path), use_sim_time='true',
                      lab='true')
    nodes = launch(monkeypatch, params_file=five_robots(tmp_path), use_sim_time='true',
                   lab='true', host='true')
    assert [n.executable for n in nodes] == ['sim_clock', 'trajectory', 'robot_host'] + [
        'khepera_sim'] * 5
    host = nodes[2]
    assert host.name is None
    assert host.overrides['indices'] == [0, 1, 2, 3, 4]
    robot = separate[3].overrides
    assert separate[3].executable == 'follower'
    assert {k: v for k, v in host.overrides.items() if k != 'indices'} == {
        k: v for k, v in robot.items() if k != 'index'}
    assert nodes[0].overrides['min_subscribers'] == separate[0].overrides['min_subscribers']
    assert host.parameters[0] == separate[3].parameters[0]
