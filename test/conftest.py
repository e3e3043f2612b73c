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


#: Seconds (setup + call + teardown) of the longest tests, from one full run with
#: ``--durations=0`` (2 shared cores, three workers, 445 s; the largest of a test's
#: parameters). Only the order uses them: the longest first. A key is a node id's start.
SECONDS = {
    'test_install.py::test_fresh_venv_with_wheel_installed': 90,
    'test_faults_dds.py::test_wall_clock_faults_in_a_row': 64,
    'test_e2e_convoy.py::test_convoy_forms_over_dds': 42,
    'test_bag_roundtrip.py::test_bag_opens_with_rosbags': 39,       # with the bag's recording
    'test_bag_io.py::test_truncation_anywhere': 33,
    'test_estop_dds.py::test_missing_robot_is_named': 33,
    'test_lock_step_stall.py::test_a_robot_that_stalls': 32,
    'test_dds_discovery.py::test_localhost_discovery_past_32': 28,
    'test_multihost.py::test_wifi_dropout': 27,
    'test_soak_short.py::test_short_soak': 27,
    'test_multihost.py::test_multicast_blocked': 21,
    'test_robot_host.py::test_a_hosted_robots_exception': 21,
    'test_flake8.py::test_flake8': 19,
    'test_convoy_runner.py::test_a_convoy_that_does_not_start': 19,
    'test_reference_source.py::test_a_refused_trajectory_node': 18,
    'test_core_batch.py::test_batch_matches_single_runs': 18,
    'test_convoy_runner.py::test_a_child_nobody_discovers': 17,
    'test_convoy_runner.py::test_a_monitor_slower': 16,
    'test_convoy_runner.py::test_sigint_sigterm_and_sigkill': 16,
    'test_bag_report.py::test_simulated_run_through_a_bag': 16,
    'test_multihost.py::test_convoy_across_four_hosts': 15,
    'test_sample_bags.py::test_readme_counts_and_table': 15,
    'test_bag_replay.py::test_replay_sqlite3_odometry': 14,
    'test_host.py::test_three_robots_and_sims': 13,
    'test_sample_bags.py::test_every_control_step': 13,
    'test_robot_host.py::test_three_hosted_robots': 13,
    'test_convoy_runner.py::test_wall_clock_run_holds': 13,
    'test_bag_record.py::test_a_best_effort_mocap': 13,
    'test_convoy_runner.py::test_record_writes': 13,
    'test_bag_record.py::test_record_then_stop': 13,
    'test_layout.py::test_colcon_build_layout': 12,
    'test_bag_record.py::test_record_killed': 12,
    'test_bag_roundtrip.py::test_replay_sends': 12,
    'test_core_heading.py::test_turns_in_place': 11,
    'test_convoy_runner.py::test_a_crashed_child': 11,
    'test_multihost.py::test_udp_only': 11,
    'test_bag_replay.py::test_replay_ros1_pose2d': 11,
    'test_estop_dds.py::test_a_once_published_volatile': 10,
    'test_core_batch.py::test_batch_is_seeded': 10,
    'test_sim_clock.py::test_clock_holds_for_subscribers': 10,
    'test_bag_kill.py::test_sigkill_mid_run': 10,
    'test_bag_replay.py::test_replay_paces_a_2s_bag': 9,
    'test_bag_roundtrip.py::test_report_prints': 9,
    'test_bag_report.py::test_foreign_ros1': 9,
    'test_core_heading.py::test_paper_circle_without': 9,
    'test_core_observers.py::test_attitude_observer_stays': 9,
    'test_core_sim.py::test_three_followers_paper': 8,
}


def _seconds(item) -> float:
    """The measured figure of the longest matching :data:`SECONDS` key; else 3 s for a
    test marked ``slow`` and 0.5 s for the rest."""
    nodeid = item.nodeid.rsplit('/', 1)[-1]
    keys = [k for k in SECONDS if nodeid.startswith(k)]
    if keys:
        return SECONDS[max(keys, key=len)]
    return 5.0 if item.get_closest_marker('slow') else 0.5


def pytest_collection_modifyitems(config: pytest.Config, items: list) -> None:
    """Order and group the tests for pytest-xdist (pytest.ini runs three workers on 2 cores).

    - A module whose tests share a module-scoped fixture (one convoy run, one bag) stays on
      one worker (``--dist loadgroup``), so that fixture runs once, not once per worker.
    - Tests marked ``slow`` first, the longest of them first (a group counts with the sum
      of its tests, :data:`SECONDS`): a long convoy started last would leave one worker
      running it alone at the end. The rest follow in their order.
      pytest.ini turns off xdist's own reordering (``--no-loadscope-reorder``, which puts
      the groups with the most tests first), so xdist hands out the units in this order.
    Both are no-ops for a one-process run (``-n 0``), apart from the order.
    """
    group = {}
    for item in items:
        group[item.nodeid] = item.nodeid
        defs = getattr(item, '_fixtureinfo', None)
        if defs is None:
            continue
        if any(fd and fd[-1].scope in ('module', 'package', 'class')
               for fd in defs.name2fixturedefs.values()):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
            group[item.nodeid] = item.module.__name__
    total: dict[str, float] = {}
    first: dict[str, int] = {}
    slow: dict[str, bool] = {}
    for i, item in enumerate(items):
        g = group[item.nodeid]
        total[g] = total.get(g, 0.0) + _seconds(item)
        first.setdefault(g, i)
        slow[g] = slow.get(g, False) or item.get_closest_marker('slow') is not None
    order = {item.nodeid: i for i, item in enumerate(items)}

    def key(it):
        g = group[it.nodeid]
        # the rest keep their order after the slow ones: CPU-bound tests (batch runs, bag
        # cuts) pulled to the front beside the first convoys likely starved them (2 of 2
        # full runs under load: the round trip's lock step let go after 3 s wall of quiet)
        return (not slow[g], -total[g] if slow[g] else 0.0, first[g], order[it.nodeid])
    items.sort(key=key)


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int:
    """``-n auto``: a worker more than the cores, at most four. A serial run keeps one
    core busy and waits the rest of the time (measured on 2 cores: 372 CPU s in 295 s of
    wall with two workers, 235 s with three)."""
    return min(4, len(os.sched_getaffinity(0)) + 1)
