"""The floor of bench_scale: bare relays in place of the robot nodes, bare pose
publishers in place of the simulators, and nothing else.

    python bench/floor_relay.py --role robots|sims|both --n N [--offset K] [--raw]
        (--t0 EPOCH --t1 EPOCH | --go FILE) --out FILE.json

``sims``: N ``PoseStamped`` publishers (sensor-data QoS, as the mocap input), all N
published in one burst every 20 ms from a wall timer, stamped with the system time at the
start of the burst, and N ``Twist`` subscriptions. ``robots``: N subscriptions to those
poses; each callback publishes a ``Twist`` (no computation) and records the system time
after the publish minus the pose's stamp: bench_scale's tick lateness, over the
samples stamped in the window. ``both``: the two
in one node and one executor. ``--raw``: serialized messages in and out (rclpy's
``raw=True`` and ``publish(bytes)``), the least a Python node can do per message.
rclpy's EventsExecutor, no parameter services, no rosout, as ``host --lean``. CPU over
the wall window [t0, t1]; a tick that did not come counts as late, as in bench_scale.
"""
from __future__ import annotations

import argparse
import json
import resource
import struct
import time
from pathlib import Path

import rclpy
from geometry_msgs.msg import PoseStamped, Twist
from rclpy.experimental import EventsExecutor
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions

PERIOD = 0.02
LATE_S = 0.005
_STAMP = struct.Struct("<iI")      # after the 4-byte CDR encapsulation header


def wait_for_go(ex, a) -> None:
    """Spin until the go file (``a.go``, if any) names the measured window: sets ``a.t0``
    and ``a.t1`` (wall seconds) from its two numbers."""
    go = Path(a.go) if a.go else None
    while go is not None:
        ex.spin_once(timeout_sec=0.05)
        if go.is_file():
            text = go.read_text().split()
            if len(text) == 2:
                a.t0, a.t1 = map(float, text)
                go = None


def window_result(lat: list, n: int, t0: float, t1: float) -> dict:
    """The (stamp, latency) samples stamped in [t0, t1), as bench_scale.analyse counts
    them: latencies, commands expected of n robots, late (> LATE_S) and missed ones."""
    window = [x for st, x in lat if t0 <= st < t1]
    expected = int(n * (t1 - t0) / PERIOD)
    return {"lat_s": window, "expected": expected,
            "late": sum(1 for x in window if x > LATE_S),
            "missed": max(0, expected - len(window))}


def finish(ex, node, out: str, res: dict) -> int:
    """Write the figures ``res`` to ``out`` as JSON, then tear the node down; 0."""
    with open(out, "w") as f:
        json.dump(res, f)
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--role", choices=("robots", "sims", "both"), required=True)
    ap.add_argument("--n", type=int, required=True)
    ap.add_argument("--offset", type=int, default=0)
    ap.add_argument("--raw", action="store_true")
    ap.add_argument("--t0", type=float, default=None)
    ap.add_argument("--t1", type=float, default=None)
    ap.add_argument("--go", default=None, help="file that will hold 't0 t1' (epoch seconds): "
                    "serve until it appears, then measure over that window")
    ap.add_argument("--linger", type=float, default=2.0, help="seconds to keep serving after t1")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f"floor_{a.role}_{a.offset}", start_parameter_services=False,
                             enable_rosout=False)
    ex = EventsExecutor()
    ex.add_node(node)
    idx = range(a.offset, a.offset + a.n)
    lat: list[float] = []
    now = time.time
    keep = []
    if a.role in ("sims", "both"):
        pubs = [node.create_publisher(PoseStamped, f"/floor/r{i}/pose", qos_profile_sensor_data)
                for i in idx]
        keep += [node.create_subscription(Twist, f"/floor/r{i}/cmd", lambda m: None, 10,
                                          raw=a.raw) for i in idx]
        msg = PoseStamped()
        msg.header.frame_id = "world"

        def burst() -> None:
            t = now()
            msg.header.stamp.sec = int(t)
            msg.header.stamp.nanosec = int((t - int(t)) * 1e9)
            out = serialize_message(msg) if a.raw else msg
            for p in pubs:
                p.publish(out)
        keep.append(node.create_timer(PERIOD, burst))
    if a.role in ("robots", "both"):
        cmds = [node.create_publisher(Twist, f"/floor/r{i}/cmd", 10) for i in idx]
        tw = Twist()
        tw_raw = serialize_message(tw)

        def relay(p):
            if a.raw:
                def cb(b: bytes) -> None:
                    s, ns = _STAMP.unpack_from(b, 4)
                    p.publish(tw_raw)
                    st = s + ns * 1e-9
                    lat.append((st, now() - st))
            else:
                def cb(m: PoseStamped) -> None:
                    h = m.header.stamp
                    p.publish(tw)
                    st = h.sec + h.nanosec * 1e-9
                    lat.append((st, now() - st))
            return cb
        keep += [node.create_subscription(PoseStamped, f"/floor/r{i}/pose", relay(p),
                                          qos_profile_sensor_data, raw=a.raw)
                 for i, p in zip(idx, cmds)]
    print(f"floor: {a.role} n={a.n} offset={a.offset} raw={a.raw} up", flush=True)
    wait_for_go(ex, a)
    c0 = w0 = c1 = w1 = None
    while now() < a.t1 + a.linger:
        ex.spin_once(timeout_sec=0.05)
        t = now()
        if c0 is None and t >= a.t0:
            c0, w0 = time.process_time(), t
        if c1 is None and t >= a.t1 and c0 is not None:
            c1, w1 = time.process_time(), t
    res = {"role": a.role, "n": a.n, "offset": a.offset, "raw": a.raw,
           "rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if c0 is not None and c1 is not None:
        res["cpu_pct"] = 100.0 * (c1 - c0) / (w1 - w0)
        if a.role != "sims":
            res.update(window_result(lat, a.n, a.t0, a.t1))
    return finish(ex, node, a.out, res)


if __name__ == "__main__":
    raise SystemExit(main())
