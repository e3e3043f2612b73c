"""Latency from a mocap PoseStamped being published to the Twist that answers it, over
Fast DDS on loopback, for the leader and a follower, against a bare rclpy relay measured in
the same run.

The harness (this process) plays mocap at 100 Hz on a circle (for the follower, its own and
its predecessor's rigid bodies in one burst, alternating which comes first), the
predecessor's delay 1 ms after the burst, and the reference at 50 Hz out of phase with the
mocap (the trajectory node runs on its own timer). A Twist is matched to the last pose
published before it arrived (poses are 10 ms apart, latencies well under that). The robot
nodes are event-driven: a pose that finds a control step due is answered at once, so about
every other pose (20 ms control period) gets a command.

Two baselines: a relay run on its own before and after the nodes (the sequential rounds),
and a relay run beside each node on the same pose topic (the paired rounds), which sees the
machine's load at the same instants as the node; see :func:`measure`.
"""
from __future__ import annotations

import math
import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

if "ROS_DOMAIN_ID" not in os.environ:     # 1..100, held until exit (convoy/domains.py)
    from formation_ros.convoy.domains import reserve  # noqa: E402
    _DOMAIN = reserve()
    os.environ["ROS_DOMAIN_ID"] = str(_DOMAIN.domain)
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import rclpy  # noqa: E402
from geometry_msgs.msg import PoseStamped, Transform, Twist  # noqa: E402
from geometry_msgs.msg import Twist as TwistMsg  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from trajectory_msgs.msg import MultiDOFJointTrajectory, MultiDOFJointTrajectoryPoint  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import save  # noqa: E402

N_SAMPLES = int(os.environ.get("LATENCY_SAMPLES", "2500"))
BIN = Path(sys.executable).parent
HERE = Path(__file__).resolve().parent
REL = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)


def _circle(t: float):
    w = math.pi / 15
    return 0.3 * math.cos(w * t), 0.3 * math.sin(w * t), -0.3 * w * math.sin(w * t), 0.3 * w * math.cos(w * t)


class Harness(Node):
    def __init__(self, robot: str, pred: str | None, relay_cmd: str | None = None):
        super().__init__("latency_harness")
        self.pose_pub = self.create_publisher(PoseStamped, f"/vrpn_mocap/{robot}/pose", 10)
        self.pred_pub = self.create_publisher(PoseStamped, f"/vrpn_mocap/{pred}/pose", 10) if pred else None
        self.delay_pub = self.create_publisher(JointState, f"/{pred}/delay", 10) if pred else None
        self.ref_pub = self.create_publisher(MultiDOFJointTrajectory, "/formation/reference", REL)
        self.create_subscription(TwistMsg, f"/{robot}/cmd_vel", self.on_cmd, 100)
        self.lock = threading.Lock()
        self.sent: list[int] = []        # perf_counter_ns at publish, in order
        self.got: list[int] = []
        self.nonzero = 0
        #: paired runs: a bare relay on the same poses answers on ``relay_cmd``
        self.got_relay: list[int] = []
        if relay_cmd:
            self.create_subscription(TwistMsg, relay_cmd, self.on_relay_cmd, 100)

    def on_relay_cmd(self, msg: Twist) -> None:
        now = time.perf_counter_ns()
        with self.lock:
            self.got_relay.append(now)

    def on_cmd(self, msg: Twist) -> None:
        now = time.perf_counter_ns()
        with self.lock:
            self.got.append(now)
            if msg.linear.x != 0.0 or msg.angular.z != 0.0:
                self.nonzero += 1

    def pose(self, pub, t: float, x: float, y: float) -> None:
        m = PoseStamped()
        m.header.frame_id = "world"
        ns = self.get_clock().now().nanoseconds
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.pose.position.x, m.pose.position.y = x, y
        m.pose.orientation.w = 1.0
        pub.publish(m)

    def reference(self, t: float) -> None:
        x, y, vx, vy = _circle(t)
        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = "world"
        ns = self.get_clock().now().nanoseconds
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        p = MultiDOFJointTrajectoryPoint()
        tr = Transform()
        tr.translation.x, tr.translation.y = x, y
        tr.rotation.w = 1.0
        v = TwistMsg()
        v.linear.x, v.linear.y = vx, vy
        p.transforms.append(tr)
        p.velocities.append(v)
        p.accelerations.append(TwistMsg())
        msg.points.append(p)
        self.ref_pub.publish(msg)

    def delay(self) -> None:
        m = JointState()
        ns = self.get_clock().now().nanoseconds
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        m.name = ["tau", "s"]
        m.position = [0.0, 0.0]
        m.velocity = [0.0, 0.0]
        self.delay_pub.publish(m)


def _play(h: Harness, follower: bool, n: int, record: bool, stop: threading.Event) -> None:
    """Mocap at 100 Hz as a burst of rigid bodies (own and, for a follower, predecessor,
    alternating which comes first); the predecessor's delay 1 ms after its pose (it
    publishes it after its own command); the reference at 50 Hz from its own timer, 5 ms
    out of phase with the mocap (the trajectory node is not synchronised with the cameras).
    Deadline sleeps on perf_counter."""
    events = []                                   # (time, order within the instant, kind, k)
    for k in range(n):
        t = k * 0.01
        if follower:
            first, second = ("own", "pred") if k % 2 == 0 else ("pred", "own")
            events += [(t, 0, first, k), (t, 1, second, k)]
        else:
            events.append((t, 0, "own", k))
        if k % 2 == 0:
            events.append((t + 0.005, 0, "ref", k))
            if follower:
                events.append((t + 0.001, 0, "delay", k))
    events.sort()
    t0 = time.perf_counter()
    for te, _, kind, k in events:
        if stop.is_set():
            return
        target = t0 + te
        while True:
            d = target - time.perf_counter()
            if d <= 0:
                break
            time.sleep(min(d, 0.002))
        t = k * 0.01
        if kind == "ref":
            h.reference(t)
        elif kind == "delay":
            h.delay()
        elif kind == "pred":
            px, py, _, _ = _circle(t)
            h.pose(h.pred_pub, t, px, py)
        else:
            x, y, _, _ = _circle(t - (3.0 if follower else 0.0))
            stamp = time.perf_counter_ns()
            h.pose(h.pose_pub, t, x + 0.002, y)
            if record:
                with h.lock:
                    h.sent.append(stamp)


def _pairs(sent: list[int], got: list[int]):
    """For each command, ``(i, µs)``: the index of the last pose published before it
    arrived, and the µs since (none if that is over 10 ms: not an answer to that pose)."""
    i = 0
    for g in got:
        while i + 1 < len(sent) and sent[i + 1] <= g:
            i += 1
        if sent and sent[i] <= g and g - sent[i] < 10_000_000:
            yield i, (g - sent[i]) / 1000.0


def _match_index(sent: list[int], got: list[int]) -> dict[int, float]:
    """Pose index → µs to the first command after it (for pairing two answerers)."""
    out: dict[int, float] = {}
    for i, us in _pairs(sent, got):
        out.setdefault(i, us)
    return out


def _match(sent: list[int], got: list[int]) -> list[float]:
    """For each command, µs since the last pose published before it arrived."""
    return [us for _, us in _pairs(sent, got)]


def _pct(v: list[float], q: float) -> float:
    s = sorted(v)
    return s[min(len(s) - 1, int(q * len(s)))]


RELAY_CMD = "/latency_relay/cmd_vel"


def measure(kind: str, paired: bool = False) -> dict:
    """One process's latency over ``N_SAMPLES`` poses. ``paired``: a bare relay runs at the
    same time on the same pose topic and answers on :data:`RELAY_CMD`; both latencies are
    kept for the poses both answered, so node and relay see the same machine at the same
    instants (the sequential relay runs see it seconds apart)."""
    if kind == "relay":
        cmd = [sys.executable, str(HERE / "relay.py")]
        robot, pred = "khepera0", None
    else:
        exe = BIN / kind
        robot, pred = ("khepera0", None) if kind == "leader" else ("khepera1", "khepera0")
        idx = "0" if kind == "leader" else "1"
        cmd = [str(exe), "--ros-args", "-p", f"index:={idx}", "--log-level", "warn"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    relay = None
    if paired:
        relay = subprocess.Popen([sys.executable, str(HERE / "relay.py"),
                                  f"/vrpn_mocap/{robot}/pose", RELAY_CMD],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                 start_new_session=True)
    h = Harness(robot, pred, RELAY_CMD if paired else None)
    ex = rclpy.executors.SingleThreadedExecutor()
    ex.add_node(h)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    stop = threading.Event()
    try:
        # warm up until the node answers with real commands (deadline 30 s)
        warm = threading.Thread(target=_play, args=(h, pred is not None, 3000, False, stop), daemon=True)
        warm.start()
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and (h.nonzero < 50 or (paired and len(h.got_relay) < 50)):
            time.sleep(0.05)
        stop.set()
        warm.join()
        if h.nonzero < 50:
            err = proc.stderr.read1(4000).decode(errors="replace") if proc.poll() is not None else ""
            raise RuntimeError(f"{kind}: no commands within 30 s {err}")
        with h.lock:
            h.sent.clear()
            h.got.clear()
            h.got_relay.clear()
        stop.clear()
        _play(h, pred is not None, N_SAMPLES, True, stop)
        time.sleep(0.2)
        with h.lock:
            sent, got, got_relay = list(h.sent), list(h.got), list(h.got_relay)
    finally:
        ex.shutdown()
        h.destroy_node()
        for p in (proc, relay):
            if p is None:
                continue
            os.killpg(p.pid, signal.SIGINT)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
    if not paired:
        lat = _match(sent, got)
        return {"median_us": statistics.median(lat), "p99_us": _pct(lat, 0.99), "n": len(lat),
                "poses": N_SAMPLES}
    node, base = _match_index(sent, got), _match_index(sent, got_relay)
    both = sorted(set(node) & set(base))
    a, b = [node[i] for i in both], [base[i] for i in both]
    return {"median_us": statistics.median(a), "p99_us": _pct(a, 0.99),
            "relay_median_us": statistics.median(b), "relay_p99_us": _pct(b, 0.99),
            "median_ratio": statistics.median(a) / statistics.median(b),
            "p99_ratio": _pct(a, 0.99) / _pct(b, 0.99), "n": len(both), "poses": N_SAMPLES}


ROUNDS = int(os.environ.get("LATENCY_ROUNDS", "3"))


def main() -> dict:
    """``ROUNDS`` rounds of relay, leader, follower, relay; each node is compared with the
    mean of the two relay runs around it in its own round (the machine's load drifts), and
    the figures are the medians over the rounds."""
    rclpy.init()
    rounds = []
    try:
        for _ in range(ROUNDS):
            r = {"relay_before": measure("relay"), "leader": measure("leader"),
                 "follower": measure("follower"), "relay_after": measure("relay")}
            base_m = (r["relay_before"]["median_us"] + r["relay_after"]["median_us"]) / 2
            base_p = (r["relay_before"]["p99_us"] + r["relay_after"]["p99_us"]) / 2
            for k in ("leader", "follower"):
                r[k]["median_ratio"] = r[k]["median_us"] / base_m
                r[k]["p99_ratio"] = r[k]["p99_us"] / base_p
            rounds.append(r)
        # the control: node and relay at once on the same poses, ratio per pose set
        paired = {k: [measure(k, paired=True) for _ in range(ROUNDS)] for k in ("leader", "follower")}
    finally:
        rclpy.try_shutdown()
    med = statistics.median
    res = {"rounds": rounds, "paired_rounds": paired}
    res["paired"] = {k: {"median_us": med(x["median_us"] for x in v),
                         "relay_median_us": med(x["relay_median_us"] for x in v),
                         "p99_us": med(x["p99_us"] for x in v),
                         "relay_p99_us": med(x["relay_p99_us"] for x in v),
                         "median_ratio": med(x["median_ratio"] for x in v),
                         "p99_ratio": med(x["p99_ratio"] for x in v),
                         "n": sum(x["n"] for x in v),
                         "ratios_per_round": [(round(x["median_ratio"], 2), round(x["p99_ratio"], 2))
                                              for x in v]}
                     for k, v in paired.items()}
    for x in res["paired"].values():
        x["meets_target"] = x["median_ratio"] <= 1.3 and x["p99_ratio"] <= 2.0
    for k in ("relay_before", "relay_after", "leader", "follower"):
        res[k] = {"median_us": med(r[k]["median_us"] for r in rounds),
                  "p99_us": med(r[k]["p99_us"] for r in rounds),
                  "n": sum(r[k]["n"] for r in rounds)}
    for k in ("leader", "follower"):
        x = res[k]
        x["median_ratio"] = med(r[k]["median_ratio"] for r in rounds)
        x["p99_ratio"] = med(r[k]["p99_ratio"] for r in rounds)
        x["meets_target"] = x["median_ratio"] <= 1.3 and x["p99_ratio"] <= 2.0
        x["ratios_per_round"] = [(round(r[k]["median_ratio"], 2), round(r[k]["p99_ratio"], 2)) for r in rounds]
    res["command"] = "python bench/bench_latency.py"
    res["note"] = (f"{ROUNDS} rounds of {N_SAMPLES} poses per process; median / p99 ratio per round, "
                   f"leader {res['leader']['ratios_per_round']}, follower {res['follower']['ratios_per_round']}.")
    print("mocap sample -> command latency over Fast DDS (loopback), medians over rounds:")
    for k in ("relay_before", "relay_after", "leader", "follower"):
        r = res[k]
        extra = "" if k.startswith("relay") else (
            f"   median {r['median_ratio']:.2f}x relay (target <= 1.3x), p99 {r['p99_ratio']:.2f}x "
            f"(target <= 2x): {'met' if r['meets_target'] else 'MISSED'}; per round {r['ratios_per_round']}")
        print(f"  {k:12s} median {r['median_us']:7.0f} us  p99 {r['p99_us']:7.0f} us  (n={r['n']}){extra}")
    for k, r in res["paired"].items():
        print(f"  {k:8s} paired with a relay on the same poses: median {r['median_us']:.0f} us vs "
              f"{r['relay_median_us']:.0f} ({r['median_ratio']:.2f}x), p99 {r['p99_us']:.0f} vs "
              f"{r['relay_p99_us']:.0f} ({r['p99_ratio']:.2f}x): "
              f"{'met' if r['meets_target'] else 'MISSED'}; per round {r['ratios_per_round']} (n={r['n']})")
    save("latency", res)
    return res


if __name__ == "__main__":
    main()
