"""Where the package's data (package.xml, config/, launch/) is, however it was installed.

* colcon build (and ``ros2 run``/``ros2 launch``): the ament index, found through
  ``AMENT_PREFIX_PATH`` after ``source install/setup.bash``.
* ``pip install .``: setup.py's data_files land under ``<sys.prefix>/share/formation_ros``;
  no ament index is on the search path.
* ``pip install -e .`` or a plain checkout: nothing is copied anywhere (setuptools'
  editable wheels carry no data_files), so the source tree itself, the folder that holds
  ``config/`` next to the ``formation_ros`` package.
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = 'formation_ros'

#: The folder holding the ``formation_ros`` package: the repository root in a checkout.
SOURCE_ROOT = Path(__file__).resolve().parent.parent


def _ament_share() -> Path | None:
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError:
        return None
    try:
        return Path(get_package_share_directory(PACKAGE, print_warning=False))
    except (LookupError, OSError):  # PackageNotFoundError, or AMENT_PREFIX_PATH unset
        return None


def share_dir() -> Path:
    """The share directory: ament index, then ``<sys.prefix>/share``, then the source tree."""
    ament = _ament_share()
    if ament is not None and ament.is_dir():
        return ament
    prefix_share = Path(sys.prefix) / 'share' / PACKAGE
    if prefix_share.is_dir():
        return prefix_share
    if (SOURCE_ROOT / 'config').is_dir():
        return SOURCE_ROOT
    raise FileNotFoundError(
        f'no share directory for {PACKAGE}: not in the ament index (AMENT_PREFIX_PATH), '
        f'not at {prefix_share}, and no config/ in {SOURCE_ROOT}')


def config_file(name: str = 'convoy.yaml') -> Path:
    """The path of ``config/<name>`` in :func:`share_dir`; FileNotFoundError if absent."""
    path = share_dir() / 'config' / name
    if not path.is_file():
        raise FileNotFoundError(f'{path} does not exist')
    return path
