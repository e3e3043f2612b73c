"""pip installs: the console scripts land in the environment's bin/, not in lib/formation_ros/.

setup.cfg's [develop]/[install] sections exist for colcon (`ros2 run` looks in
lib/formation_ros/). pyproject.toml keeps pip on PEP 517/660, where they do not apply;
without it, `pip install -e .` with `wheel` present runs legacy `setup.py develop` and
the scripts go to <venv>/lib/formation_ros/. The slow test reproduces that set-up.
"""
from __future__ import annotations

import importlib.metadata as metadata
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

from console_scripts import CONSOLE_SCRIPTS

REPO = Path(__file__).resolve().parent.parent
# What pip installed into this environment (`python -m pytest` also puts the checkout on
# sys.path, and with it the formation_ros.egg-info that `pip install -e .` leaves there).
SITE = Path(sysconfig.get_path('purelib'))
PIP_DIST = next(iter(metadata.distributions(name='formation_ros', path=[str(SITE)])), None)


def entry_points() -> dict[str, metadata.EntryPoint]:
    dist = PIP_DIST or metadata.distribution('formation_ros')
    return {e.name: e for e in dist.entry_points if e.group == 'console_scripts'}


def test_metadata_declares_exactly_the_console_scripts() -> None:
    assert {name: e.value for name, e in entry_points().items()} == CONSOLE_SCRIPTS


def check_scripts(scripts_dir: Path) -> None:
    for name, target in CONSOLE_SCRIPTS.items():
        script = scripts_dir / name
        assert script.is_file() and os.access(script, os.X_OK), script
        module, func = target.split(':')
        assert f'from {module} import {func}' in script.read_text(), script


def test_this_venv_has_every_console_script_in_bin() -> None:
    installer = PIP_DIST and (PIP_DIST.read_text('INSTALLER') or '').strip()
    if installer != 'pip':
        pytest.skip(f'formation_ros is not pip-installed in {sys.prefix} '
                    '(a colcon build? test_layout checks that layout)')
    check_scripts(Path(sysconfig.get_path('scripts')))
    assert not (Path(sys.prefix) / 'lib' / 'formation_ros').exists()


@pytest.mark.parametrize('name', sorted(CONSOLE_SCRIPTS))
def test_console_script_target_loads(name: str) -> None:
    """The module and function each executable runs exist (written in nodes/, bag/, ...)."""
    assert callable(entry_points()[name].load())


def copy_of_repo(dest: Path) -> Path:
    """The package sources only, so an in-tree pip build cannot write into the repo."""
    dest.mkdir()
    keep = ['setup.py', 'setup.cfg', 'pyproject.toml', 'package.xml', 'resource',
            'formation_ros', 'config', 'launch']
    for name in keep:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns('__pycache__'))
        else:
            shutil.copy2(src, dest / name)
    return dest


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_fresh_venv_with_wheel_installed(tmp_path: Path) -> None:
    """pip install -e . and pip install . in a new venv that has `wheel`: scripts in bin/."""
    src = copy_of_repo(tmp_path / 'src')
    venv = tmp_path / 'venv'
    subprocess.run([sys.executable, '-m', 'venv', str(venv)], check=True)
    pip = [str(venv / 'bin' / 'python'), '-m', 'pip', 'install', '-q', '--no-deps']

    def run(*args: str) -> None:
        done = subprocess.run([*pip, *args], cwd=src, capture_output=True, text=True)
        assert done.returncode == 0, done.stdout + done.stderr

    run('wheel')
    run('-e', '.')
    check_scripts(venv / 'bin')
    assert not (venv / 'lib' / 'formation_ros').exists()
    subprocess.run([str(venv / 'bin' / 'python'), '-m', 'pip', 'uninstall', '-q', '-y',
                    'formation_ros'], check=True)
    run('.')
    check_scripts(venv / 'bin')
    assert not (venv / 'lib' / 'formation_ros').exists()
    share = venv / 'share' / 'formation_ros'
    assert (share / 'config' / 'convoy.yaml').is_file()
    assert (share / 'config' / 'fastdds_localhost.xml').is_file()
    assert (share / 'launch' / 'convoy.launch.py').is_file()
    assert (venv / 'share' / 'ament_index' / 'resource_index' / 'packages'
            / 'formation_ros').is_file()
