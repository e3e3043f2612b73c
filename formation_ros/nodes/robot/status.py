"""What a robot node reports: its latched status (``/<name>/status``) and its diagnostics."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from ...core.safety import FAULT, REASONS, RUNNING, WAITING
from ..estop import status_values

LEVEL = {RUNNING: DiagnosticStatus.OK, WAITING: DiagnosticStatus.WARN,
         FAULT: DiagnosticStatus.ERROR}


def status(node) -> DiagnosticStatus:
    """The robot's health as a status; a running robot held by the proximity guard warns."""
    h = node.sup.health
    level = LEVEL[h.state]
    msg = h.message
    if h.state == RUNNING and node._waiting:
        level = DiagnosticStatus.WARN
        msg = 'running: held until the reference history reaches t - tau'
    elif h.state == RUNNING and node._held:
        level = DiagnosticStatus.WARN
        msg = 'running: held by the proximity guard'
    elif h.state == WAITING and node._source_note:
        msg = f'{msg}; {node._source_note}'
    return DiagnosticStatus(level=level, name=node.get_fully_qualified_name(),
                            message=msg, hardware_id=node.name_,
                            values=status_values(node.estop.latch))


def shutdown_status(node) -> DiagnosticStatus:
    """The ERROR status a robot leaves with: the robot behind stops on it at once."""
    return DiagnosticStatus(level=DiagnosticStatus.ERROR, name=node.get_fully_qualified_name(),
                            message='fault: node shutting down', hardware_id=node.name_)


def diagnostic_values(node, now: float) -> dict[str, str]:
    """Counts, gate rejections, watchdog ages and the delay state, as strings."""
    sup = node.sup
    v = {'state': sup.health.state, 'faults': str(sup.faults),
         'estop': str('estop' in sup.flags).lower(),
         'estop_generation': str(node.estop.latch.generation),
         'held': str(node._held).lower()}
    v.update({k: str(c) for k, c in node.counts.items()})
    for inp in node._pose_inputs():
        key = inp.name.replace(' ', '_')
        v[f'{key}.accepted'] = str(inp.gate.accepted)
        for r in REASONS:
            v[f'{key}.rejected_{r}'] = str(inp.gate.counts[r])
    v['reference_samples'] = str(len(node.history))
    v['reference_dropped'] = str(node.history.dropped)
    v['reference_trimmed'] = str(node.history.trimmed)
    for w in sup.watchdogs:
        key = w.name.replace(' ', '_')
        v[f'{key}.age'] = f'{w.age(now):.3f}'
        v[f'{key}.stale_count'] = str(w.stale_count)
    v['own_pose.stamp_age'] = f'{node._last_own_age:.4f}'
    lock = node.lock
    v['lockstep_forced'] = str(lock.forced)     # held steps run without their inputs
    v['lockstep_rechecks'] = str(node._rechecks)   # held steps run by the re-check
    if lock.first_forced is not None:
        v['lockstep_first_forced'] = f'{lock.first_forced:.3f}'
    if node.starving is not None:
        v['starvations'] = str(node.starving.starvations)
        v['starved_s'] = f'{node.starving.starved:.3f}'
    if node.turn_rate is not None:
        v.update(node.turn_rate.diagnostic_values())
    d = node.agent.delay
    v['tau'] = f'{d.tau:.4f}'
    v['s'] = f'{d.s:.4f}'
    return v


def diagnostics(node, stamp) -> DiagnosticArray:
    """The status with every :func:`diagnostic_values` entry, for ``/diagnostics``."""
    st = status(node)
    st.values = [KeyValue(key=k, value=val) for k, val in node.diagnostic_values().items()]
    arr = DiagnosticArray(status=[st])
    arr.header.stamp = stamp
    return arr
