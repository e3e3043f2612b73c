"""formation_ros.paths finds the share directory for colcon, pip and source-tree installs."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from formation_ros import paths

REPO = Path(__file__).resolve().parent.parent


def fake_share(prefix: Path, *, indexed: bool) -> Path:
    share = prefix / 'share' / 'formation_ros'
    (share / 'config').mkdir(parents=True)
    (share / 'config' / 'convoy.yaml').write_text('/**: {ros__parameters: {}}\n')
    if indexed:
        marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages'
        marker.mkdir(parents=True)
        (marker / 'formation_ros').write_text('')
    return share


@pytest.fixture
def no_install(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No ament index on the path and an empty sys.prefix: only the source tree is left."""
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    empty = tmp_path / 'empty_prefix'
    empty.mkdir()
    monkeypatch.setattr(sys, 'prefix', str(empty))
    return tmp_path


def test_ament_index_comes_first(no_install: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    colcon = fake_share(no_install / 'install' / 'formation_ros', indexed=True)
    fake_share(Path(sys.prefix), indexed=False)
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(colcon.parent.parent))
    assert paths.share_dir() == colcon
    assert paths.config_file() == colcon / 'config' / 'convoy.yaml'


def test_pip_prefix_share_when_not_in_the_ament_index(no_install: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    other = no_install / 'other_ws'
    (other / 'share').mkdir(parents=True)  # an ament prefix without formation_ros
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(other))
    pip_share = fake_share(Path(sys.prefix), indexed=False)
    assert paths.share_dir() == pip_share


def test_source_tree_last(no_install: Path) -> None:
    assert paths.share_dir() == REPO
    assert paths.config_file('khepera3.yaml') == REPO / 'config' / 'khepera3.yaml'


def test_nothing_found_says_where_it_looked(no_install: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(paths, 'SOURCE_ROOT', no_install / 'not_a_checkout')
    with pytest.raises(FileNotFoundError, match='AMENT_PREFIX_PATH'):
        paths.share_dir()


def test_missing_config_file_is_an_error(no_install: Path) -> None:
    with pytest.raises(FileNotFoundError, match='no_such.yaml'):
        paths.config_file('no_such.yaml')


def test_installed_package_finds_its_config_in_a_fresh_interpreter() -> None:
    """As a console script would: a new process, whatever this venv's install mode."""
    code = 'from formation_ros.paths import config_file; print(config_file())'
    out = subprocess.run([sys.executable, '-c', code], check=True, capture_output=True,
                         text=True, cwd='/', env={'PATH': '/usr/bin:/bin'}).stdout
    assert Path(out.strip()).read_text() == (REPO / 'config' / 'convoy.yaml').read_text()
