"""colcon build lays the package out the way `ros2 run` and `ros2 launch` expect.

Builds this checkout with the venv's colcon into tmp_path (never into the repo), plain and
--symlink-install, then checks the files and, in a shell that sourced the workspace as a
user would, that the installed metadata and formation_ros.paths find the right things.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from console_scripts import CONSOLE_SCRIPTS

REPO = Path(__file__).resolve().parent.parent

PROBE = """
import importlib.metadata as m, json, formation_ros, formation_ros.paths as p
d = m.distribution("formation_ros")
print(json.dumps({"entry_points": {e.name: e.value for e in d.entry_points
                                   if e.group == "console_scripts"},
                  "module": formation_ros.__file__, "share": str(p.share_dir())}))
"""


def colcon_build(tmp_path: Path, *extra: str) -> Path:
    env = {k: v for k, v in os.environ.items()
           if k not in ('AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH', 'PYTHONPATH')}
    env['COLCON_HOME'] = str(tmp_path / 'colcon_home')  # no ~/.colcon/defaults.yaml
    cmd = [sys.executable, '-m', 'colcon', '--log-base', str(tmp_path / 'log'), 'build',
           '--paths', str(REPO), '--build-base', str(tmp_path / 'build'),
           '--install-base', str(tmp_path / 'install'), *extra]
    done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=240)
    assert done.returncode == 0, done.stdout + done.stderr
    return tmp_path / 'install'


def sourced_probe(install: Path, cwd: Path) -> dict:
    """Run PROBE in `sh` after `. install/local_setup.sh`, from outside the repo."""
    env = {'PATH': os.environ['PATH'], 'HOME': str(cwd)}
    script = f'. "{install}/local_setup.sh" && exec "{sys.executable}" -c \'{PROBE}\''
    done = subprocess.run(['sh', '-c', script], cwd=cwd, env=env, capture_output=True,
                          text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize('mode', [[], ['--symlink-install']], ids=['copy', 'symlink'])
def test_colcon_build_layout(tmp_path: Path, mode: list[str]) -> None:
    before = {p.name for p in REPO.iterdir()}
    install = colcon_build(tmp_path, *mode)
    assert {p.name for p in REPO.iterdir()} == before, 'colcon wrote into the repo'

    prefix = install / 'formation_ros'
    for name in CONSOLE_SCRIPTS:
        script = prefix / 'lib' / 'formation_ros' / name
        assert script.is_file() and os.access(script, os.X_OK), script
        assert f"'console_scripts','{name}'" in script.read_text()
    share = prefix / 'share' / 'formation_ros'
    for rel in ('package.xml', 'config/convoy.yaml', 'config/khepera3.yaml',
                'config/khepera4.yaml', 'config/waypoints_example.yaml',
                'launch/convoy.launch.py'):
        assert (share / rel).is_file(), rel
        assert (share / rel).read_bytes() == (REPO / rel).read_bytes(), rel
    assert (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'formation_ros').is_file()

    seen = sourced_probe(install, tmp_path)
    assert seen['entry_points'] == CONSOLE_SCRIPTS
    assert seen['share'] == str(share)  # the ament index wins once the workspace is sourced
    assert Path(seen['module']).is_relative_to(tmp_path)  # the built copy, not the checkout
