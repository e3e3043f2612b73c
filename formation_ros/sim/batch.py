"""Many offline runs at once: the same agents and robot model on numpy arrays.

Every core class takes ``xp=numpy`` and then holds one value per run, so a batch of runs
steps in lock-step through exactly the lines a single run uses (no second copy of any
equation), in the same event loop (:meth:`.timeline.Timeline.run`). The runs share the timing (mocap instants, control ticks, command latency) and
differ in their initial postures and mocap noise. Mocap dropout makes the timing differ
per run and is not offered here.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from formation_ros.contract import robot_label
from formation_ros.core.agent import RobotAgent
from formation_ros.core.errors import ParameterError
from formation_ros.core.reference import FrozenHistory, ReferenceHistory, make_trajectory
from formation_ros.core.robot import unicycle_step
from .single import SimConfig
from .timeline import Delivery, Timeline


@dataclass
class BatchResult:
    """Per-robot, per-run scores (arrays shaped ``(robots, runs)`` or ``(runs,)``)."""

    names: list[str]
    rms_distance: np.ndarray
    rms_orientation: np.ndarray
    rms_observation: np.ndarray
    converge_time: np.ndarray
    min_spacing: np.ndarray
    min_spacing_formed: np.ndarray
    formed_time: np.ndarray
    initial: np.ndarray          # (runs, robots, 3)
    wall_time: float


def batch_initial(cfg: SimConfig, runs: int, seed: int) -> np.ndarray:
    """Seeded initial postures: the default layout moved up to 4 cm, turned up to 0.8 rad."""
    from .single import default_layout

    ref = make_trajectory(cfg.trajectory) if isinstance(cfg.trajectory, str) else cfg.trajectory
    base = np.array(default_layout(ref, cfg.followers + 1, cfg.spacing, None))
    rng = np.random.default_rng(seed)
    jitter = rng.uniform(-1.0, 1.0, size=(runs,) + base.shape) * np.array([0.04, 0.04, 0.8])
    return base[None, :, :] + jitter


def simulate_batch(cfg: SimConfig, runs: int = 1000, seed: int = 0,
                   initial: np.ndarray | None = None, threshold: float = 0.01) -> BatchResult:
    """Run ``runs`` experiments of ``cfg`` at once; ``initial`` is ``(runs, robots, 3)``."""
    cfg.validate()
    if cfg.mocap_dropout:
        raise ParameterError('mocap_dropout is not offered in a batch (it makes the timing differ per run)')
    if cfg.stream_model is not None or cfg.attitude_observer != 'paper':
        raise ParameterError("a batch runs today's ideal stream and the paper's observers only "
                             '(bursts, gaps and the robust estimator differ per run)')
    t_start = time.perf_counter()
    ref = make_trajectory(cfg.trajectory) if isinstance(cfg.trajectory, str) else cfg.trajectory
    n = cfg.followers + 1
    init = batch_initial(cfg, runs, seed) if initial is None else np.asarray(initial, dtype=float)
    if init.shape != (runs, n, 3):
        raise ParameterError(f'initial must have shape {(runs, n, 3)}, got {init.shape}')
    rng = np.random.default_rng(seed + 1)
    X = [init[:, j, 0].copy() for j in range(n)]
    Y = [init[:, j, 1].copy() for j in range(n)]
    TH = [init[:, j, 2].copy() for j in range(n)]
    NU = [np.zeros(runs) for _ in range(n)]
    OM = [np.zeros(runs) for _ in range(n)]
    guard = cfg.robot.safety_distance if cfg.safety_distance is None else cfg.safety_distance
    agents = [RobotAgent(j, cfg.gains, cfg.robot, cfg.delay_form, cfg.control_period,
                         TH[j].copy() if cfg.heading_guess is None else cfg.heading_guess,
                         guard, xp=np, speed_law=cfg.speed_law,
                         heading_from_motion=cfg.heading_from_motion) for j in range(n)]
    # the reference is published every control period from t = 0, as in simulate()
    tl = Timeline(cfg.duration, cfg.mocap_rate, cfg.control_period, cfg.latency, n)
    history = ReferenceHistory(max(300.0, 2.0 * cfg.duration))
    tl.publish(history, ref, tl.steps * tl.h)
    frozen = FrozenHistory(history)
    sat = cfg.robot.saturate
    noise = cfg.mocap_noise
    err_d, sq_o, sq_b, times, spacing = [[] for _ in range(n)], np.zeros((n, runs)), \
        np.zeros((n, runs)), [[] for _ in range(n)], []
    counts = np.zeros(n)
    stepped = False

    def sense(j, t):
        if noise:
            return (Delivery(t, t, X[j] + rng.normal(0.0, noise, runs), Y[j] + rng.normal(0.0, noise, runs)),)
        return (Delivery(t, t, X[j], Y[j]),)

    def record(j, out):
        nonlocal stepped
        err_d[j].append(np.hypot(out.ref_x - X[j], out.ref_y - Y[j]))
        sq_o[j] += np.arctan2(np.sin(out.theta_d - TH[j]), np.cos(out.theta_d - TH[j])) ** 2
        sq_b[j] += np.arctan2(np.sin(TH[j] - out.theta_hat), np.cos(TH[j] - out.theta_hat)) ** 2
        counts[j] += 1
        times[j].append(out.t)
        stepped = True

    def after(t):
        """The smallest distance between any two robots at each instant a robot stepped."""
        nonlocal stepped
        if stepped and n > 1:
            d = np.full(runs, math.inf)
            for a in range(n):
                for b in range(a + 1, n):
                    d = np.minimum(d, np.hypot(X[a] - X[b], Y[a] - Y[b]))
            spacing.append((t, d))
        stepped = False

    def apply(j, nu, om):
        NU[j], OM[j] = sat(nu, om)

    def move(j, dt):
        X[j], Y[j], TH[j] = unicycle_step(X[j], Y[j], TH[j], NU[j], OM[j], dt, np)

    tl.run(agents, frozen, cfg.guard_ahead, sense, record, apply, move, after=after)
    E = [np.array(e) for e in err_d]                  # (steps, runs) per robot
    rms_d = np.array([np.sqrt(np.mean(e * e, axis=0)) for e in E])
    conv = np.array([_converge(np.array(times[j]), E[j], threshold) for j in range(n)])
    formed = conv.max(axis=0)
    st = np.array([s[0] for s in spacing]) if spacing else np.zeros(0)
    sd = np.array([s[1] for s in spacing]) if spacing else np.zeros((0, runs))
    min_all = sd.min(axis=0) if sd.size else np.full(runs, math.inf)
    mask = st[:, None] >= formed[None, :]
    formed_min = np.where(np.isfinite(formed), np.where(mask, sd, np.inf).min(axis=0), np.nan)
    names = [robot_label(j) for j in range(n)]
    return BatchResult(names, rms_d, np.sqrt(sq_o / counts[:, None]), np.sqrt(sq_b / counts[:, None]),
                       conv, min_all, formed_min, formed, init, time.perf_counter() - t_start)


def _converge(t: np.ndarray, err: np.ndarray, threshold: float) -> np.ndarray:
    """:func:`metrics.converge_time` for every run (column) of ``err`` at once."""
    above = ~(err < threshold)
    k = err.shape[0]
    last = np.where(above.any(axis=0), k - 1 - np.argmax(above[::-1], axis=0), -1)
    out = np.where(last + 1 >= k, math.inf, t[np.minimum(last + 1, k - 1)])
    return np.where(last < 0, t[0], out)
