"""config/: parameter files rcl accepts, holding the paper's Table 1 and the robot presets."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import rclpy
import yaml
from rclpy.context import Context

CONFIG = Path(__file__).resolve().parent.parent / 'config'
PARAM_FILES = ['convoy.yaml', 'khepera3.yaml', 'khepera4.yaml']


def ros_parameters(name: str) -> dict[str, Any]:
    data = yaml.safe_load((CONFIG / name).read_text())
    assert list(data) == ['/**'], 'one wildcard section, so every node takes the file'
    return data['/**']['ros__parameters']


def rcl_accepts(path: Path) -> None:
    """What a node does with --params-file: rcl parses the file in rclpy.init (no DDS)."""
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', str(path)], context=context)
    rclpy.shutdown(context=context)


@pytest.mark.parametrize('name', PARAM_FILES)
def test_rcl_parses_the_params_file(name: str) -> None:
    rcl_accepts(CONFIG / name)


def test_rcl_refuses_a_broken_file(tmp_path: Path) -> None:
    """rcl_accepts can fail: a list of lists, as the waypoint file has, is not a parameter."""
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    waypoints: [[0.0, 1.0], [2.0, 3.0]]\n')
    with pytest.raises(Exception, match='Sequences cannot be key'):
        rcl_accepts(bad)


def test_convoy_holds_the_papers_table_1() -> None:
    p = ros_parameters('convoy.yaml')
    assert p['robots'] == ['khepera0', 'khepera1', 'khepera2']
    assert p['world_frame'] == 'world'
    assert p['trajectory'] in ('circle', 'lemniscate', 'waypoints')
    assert p['delay_form'] in ('chain', 'paper')
    expected = {'control_period': 0.02, 'k_a': 3.0, 'k_eta': 4.0, 'k_beta': 3.5, 'k_o': 3.0,
                'lambda_c': 10.0, 'kappa': 20.0, 'zeta': 5.0, 'delay_a': 3.0, 'delay_b': 1.0,
                'delay_gamma': 1.0, 'delay_s0': 0.0}
    assert {k: p[k] for k in expected} == expected
    # ROS parameters are typed: an int here would clash with a node's float declaration.
    assert all(type(p[k]) is float for k in expected)


@pytest.mark.parametrize('name, axle, top_speed, body', [
    ('khepera3.yaml', 0.0885, 0.3, 0.13), ('khepera4.yaml', 0.1054, 0.8, 0.14)])
def test_robot_presets(name: str, axle: float, top_speed: float, body: float) -> None:
    assert ros_parameters(name) == {
        'axle_length': axle, 'max_wheel_speed': top_speed, 'body_diameter': body}


def test_waypoint_example_is_a_closed_lab_path() -> None:
    data = yaml.safe_load((CONFIG / 'waypoints_example.yaml').read_text())
    points = data['waypoints']
    assert data['speed'] == 0.05
    assert len(points) >= 4 and all(len(p) == 2 for p in points)
    assert points[0] == points[-1]
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    assert (max(xs) - min(xs), max(ys) - min(ys)) == pytest.approx((1.2, 0.8))
