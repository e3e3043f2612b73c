"""Session set-up shared by every test.

DDS isolation: each pytest session gets its own ROS_DOMAIN_ID and keeps discovery on
loopback, set in os.environ at import time of this conftest, i.e. before any test
module imports rclpy, so every rclpy context and every subprocess (the installed
executables) of the session share the domain and no other session sees them.
FORMATION_TEST_DOMAIN=<id> pins the domain (e.g. to watch a test from another shell).
"""
from __future__ import annotations

import os

import pytest

#: This session's domain, reserved (formation_ros.convoy.domains) for as long as it runs:
#: 1..100, clear of 0 (everyone's default) and of Linux's ephemeral port range, and of
#: every other session on this machine that reserves its domain the same way.
_RESERVATION = None


def _session_domain() -> int:
    global _RESERVATION
    pinned = os.environ.get('FORMATION_TEST_DOMAIN')
    if pinned is not None:
        if not pinned.isdigit() or not 0 <= int(pinned) <= 232:
            raise pytest.UsageError(f'FORMATION_TEST_DOMAIN={pinned!r}: want 0..232')
        return int(pinned)
    from formation_ros.convoy.domains import reserve

    _RESERVATION = reserve()
    return _RESERVATION.domain


os.environ['ROS_DOMAIN_ID'] = str(_session_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line('markers', 'slow: long test (builds, installs or long DDS runs)')
    config.addinivalue_line('markers', 'dds: needs rclpy and a working DDS on loopback')
    for name in ('linter', 'flake8', 'pep257'):
        config.addinivalue_line('markers', f'{name}: a code style check (ament_{name})'
                                if name != 'linter' else 'linter: a code style check')


def pytest_report_header(config: pytest.Config) -> str:
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """Order and group the tests for pytest-xdist (pytest.ini runs two workers).

    - A module whose tests share a module-scoped fixture (one convoy run, one bag) stays on
      one worker (``--dist loadgroup``), so that fixture runs once, not once per worker.
    - Tests marked ``slow`` go first: a long convoy started last would leave one worker
      running it alone at the end.
    Both are no-ops for a one-process run (``-n 0``), apart from the order.
    """
    for item in items:
        defs = getattr(item, '_fixtureinfo', None)
        if defs is None:
            continue
        if any(fd and fd[-1].scope in ('module', 'package', 'class')
               for fd in defs.name2fixturedefs.values()):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    items.sort(key=lambda it: it.get_closest_marker('slow') is None)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto``: a worker more than the cores, at most four. A serial run keeps one
    core busy and waits the rest of the time (measured on 2 cores: 372 CPU s in 295 s of
    wall with two workers, 235 s with three)."""
    return min(4, len(os.sched_getaffinity(0)) + 1)
