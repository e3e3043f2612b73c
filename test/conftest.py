"""Session set-up shared by every test.

DDS isolation: each pytest session gets its own ROS_DOMAIN_ID and keeps discovery on
loopback, set in os.environ at import time of this conftest, i.e. before any test
module imports rclpy, so every rclpy context and every subprocess (the installed
executables) of the session share the domain and no other session sees them.
FORMATION_TEST_DOMAIN=<id> pins the domain (e.g. to watch a test from another shell).
"""
from __future__ import annotations

import os
import random

import pytest

DOMAIN_RANGE = range(1, 102)  # 1..101; keeps clear of 0, the default everyone else uses


def _session_domain() -> int:
    pinned = os.environ.get('FORMATION_TEST_DOMAIN')
    if pinned is not None:
        if not pinned.isdigit() or not 0 <= int(pinned) <= 232:
            raise pytest.UsageError(f'FORMATION_TEST_DOMAIN={pinned!r}: want 0..232')
        return int(pinned)
    offset = random.SystemRandom().randrange(len(DOMAIN_RANGE))
    return DOMAIN_RANGE[(os.getpid() + offset) % len(DOMAIN_RANGE)]


os.environ['ROS_DOMAIN_ID'] = str(_session_domain())
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line('markers', 'slow: long test (builds, installs or long DDS runs)')
    config.addinivalue_line('markers', 'dds: needs rclpy and a working DDS on loopback')


def pytest_report_header(config: pytest.Config) -> str:
    return (f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}")
