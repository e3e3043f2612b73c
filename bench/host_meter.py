"""The tick meter of ``bench/host.py --meter``: per robot node, each command's lateness."""
from __future__ import annotations

import time
from array import array
from pathlib import Path

from formation_ros.nodes.cdr import header_stamp_ns


class TickMeter:
    """Per robot node: for every command published in response to an own mocap sample,
    ``(stamp_ns, lateness_ns, |x~|)``. Lateness = system time right after the own-pose
    callback returned (command, delay and telemetry published) minus the sample's header
    stamp (its capture instant). Wraps the subscription's callback; the node is unchanged."""

    def __init__(self, node) -> None:
        self.node = node
        self.stamp = array('q')
        self.late = array('q')
        self.err = array('d')
        self.wait = array('q')      # callback entry minus stamp: transport and queueing
        own = node.get_parameter('mocap_topic').value.format(name=node.name_)
        subs = [s for s in node.subscriptions if s.topic_name == own]
        if len(subs) != 1:
            raise RuntimeError(f'{node.get_name()}: no unique subscription on {own}')
        sub = subs[0]
        inner = sub.callback
        counts = node.counts
        err_msg = node._err.vector          # the node's preallocated tracking-error message
        time_ns = time.time_ns
        st_a, la_a, er_a = self.stamp.append, self.late.append, self.err.append
        wa_a = self.wait.append

        def timed(msg, inner=inner):
            before = counts['steps']
            t0 = time_ns()
            inner(msg)
            if counts['steps'] != before:
                t = time_ns()
                ts = header_stamp_ns(msg)      # the pose comes serialized (raw=True)
                st_a(ts)
                la_a(t - ts)
                wa_a(t0 - ts)
                er_a(err_msg.z)

        sub.callback = timed


def save_meters(path: str | Path, meters: dict[str, TickMeter], robot_nodes: list) -> None:
    """Every meter's arrays and the robot nodes' own counters, as one ``.npz``."""
    import numpy as np

    data = {}
    for name, m in meters.items():
        data[f'stamp_{name}'] = np.frombuffer(m.stamp, dtype=np.int64).copy()
        data[f'late_{name}'] = np.frombuffer(m.late, dtype=np.int64).copy()
        data[f'err_{name}'] = np.frombuffer(m.err, dtype=np.float64).copy()
        data[f'wait_{name}'] = np.frombuffer(m.wait, dtype=np.int64).copy()
    data['names'] = np.array(list(meters))
    data['counts'] = np.array([str({n.name_: n.counts for n in robot_nodes})])
    np.savez(path, **data)
