"""What the runner must see on DDS before the convoy moves, and what it says when it does not.

Every child node is looked for by node name with its key endpoints, so that short-lived probe
nodes and stale participants cannot stand in for it.
"""
from __future__ import annotations

import os
import signal
import time

from formation_ros import contract
from formation_ros.contract import mocap_topic, robot_topic

from .plan import Plan, robot_nodes


def expected_endpoints(plan: Plan) -> dict[str, tuple[set, set]]:
    """node name -> (topics it must subscribe, topics it must publish), the key ones."""
    r = plan.robots
    clock = {contract.CLOCK_TOPIC} if plan.sim_time else set()
    out: dict[str, tuple[set, set]] = {}
    for c in plan.children:
        if c.exe == 'sim_clock':
            out[c.name] = (set(), {contract.CLOCK_TOPIC})
        elif c.exe == 'trajectory':
            out[c.name] = (set(clock), {contract.REFERENCE_TOPIC})
        elif c.exe == 'robot_host':
            out[c.name] = (set(), set())
        elif c.exe == 'khepera_sim':
            j = c.params['index']
            out[c.name] = ({robot_topic(contract.CMD_VEL_TOPIC, r[j])} | clock, {mocap_topic(r[j])})
    for name, j, _ in robot_nodes(plan.children):
        subs = {mocap_topic(r[j]), contract.REFERENCE_TOPIC} | clock
        if j > 0:
            subs |= {mocap_topic(r[j - 1]), robot_topic(contract.DELAY_TOPIC, r[j - 1])}
        out[name] = (subs, {robot_topic(t, r[j]) for t in (
            contract.CMD_VEL_TOPIC, contract.DESIRED_POSE_TOPIC, contract.DELAY_TOPIC)})
    return out


def lacking(node, want: dict[str, tuple[set, set]]) -> dict[str, str]:
    """node name -> what ``node`` does not see of it yet (``not seen`` or its missing
    endpoints), for every node of ``want`` not fully discovered."""
    seen = set(node.get_node_names())
    out = {}
    for name, (subs, pubs) in want.items():
        if name not in seen:
            out[name] = 'not seen'
            continue
        try:
            have_s = {t for t, _ in node.get_subscriber_names_and_types_by_node(name, '/')}
            have_p = {t for t, _ in node.get_publisher_names_and_types_by_node(name, '/')}
        except Exception:  # noqa: BLE001 - the node left the graph meanwhile
            out[name] = 'not seen'
            continue
        miss = sorted(subs - have_s) + sorted(pubs - have_p)
        if miss:
            out[name] = ', '.join(miss)
    return out


def other_publishers(node, plan: Plan) -> list[str]:
    """Topics with more publishers than this convoy starts (one each)."""
    topics = [contract.REFERENCE_TOPIC] + [mocap_topic(r) for r in plan.robots] \
        + [robot_topic(contract.CMD_VEL_TOPIC, r) for r in plan.robots]
    if plan.sim_time:
        topics.append(contract.CLOCK_TOPIC)
    return [t for t in topics if node.count_publishers(t) > 1]


def why_unseen(procs, names: list[str], node=None, want: dict | None = None) -> str:
    """For each child (of :class:`~.processes.Processes` ``procs``) the monitor never saw:
    whether its process is alive, how many publishers its topics have here (its DDS
    participant may be known while its node name is not), and the end of its log after it
    was asked (SIGUSR1) to print its threads' stacks."""
    alive = [n for n in names if procs.running(n)]
    for n in alive:
        try:
            os.kill(procs.procs[n].pid, signal.SIGUSR1)
        except ProcessLookupError:
            pass
    if alive:
        time.sleep(1.0)            # let faulthandler write
    lines = []
    for n in names:
        if n not in procs.procs:
            continue
        state = 'running' if n in alive else f'exited ({procs.procs[n].returncode})'
        lines.append(f'  {n}: process {procs.procs[n].pid} {state}; '
                     f'the end of {procs.logs.get(n)}:')
        if node is not None and want and n in want:
            counts = [f'{t} {node.count_publishers(t)}' for t in sorted(want[n][1])]
            lines.insert(len(lines) - 1, f'  {n}: publishers seen here of its topics: '
                         + ', '.join(counts))
        lines += [f'    | {t}' for t in procs.tail(n, 40).splitlines()]
    return ('\n' + '\n'.join(lines)) if lines else ''
