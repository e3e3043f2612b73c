"""``report``'s figures (matplotlib, non-interactive Agg backend): PNGs like the paper's."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    return plt


def _label(s: Any, names: Sequence[str], j: int) -> str:
    return f'{s.name} ({names[j]})' if names else s.name


def write_convoy_figures(series: Sequence[Any], names: Sequence[str], out: Path) -> list[Path]:
    """PNGs like the paper's Figures 3–10."""
    plt = _plt()
    paths = []
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=120)
        plt.close(fig)
        paths.append(p)

    # paths with the robots drawn at two instants
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    lead = series[0]
    ax.plot(lead.ref_x, lead.ref_y, 'k--', lw=1, label='desired path $x_d(t)$')
    t_all = np.concatenate([s.t for s in series if s.t.size])
    instants = [float(np.nanmin(t_all)) + 0.25 * float(np.nanmax(t_all) - np.nanmin(t_all)),
                float(np.nanmax(t_all))]
    for j, s in enumerate(series):
        c = colors[j % len(colors)]
        ax.plot(s.x, s.y, color=c, lw=1.2, label=_label(s, names, j))
        for k, ti in enumerate(instants):
            if not s.t.size:
                continue
            i = int(np.argmin(np.abs(s.t - ti)))
            ax.add_patch(plt.Circle((s.x[i], s.y[i]), 0.065, fill=k == 1, alpha=0.35 if k == 1 else 0.9,
                                    color=c, lw=1.2))
            if np.isfinite(s.theta[i]):
                ax.annotate('', xy=(s.x[i] + 0.08 * math.cos(s.theta[i]), s.y[i] + 0.08 * math.sin(s.theta[i])),
                            xytext=(s.x[i], s.y[i]), arrowprops=dict(arrowstyle='->', color=c))
    ax.set_aspect('equal', adjustable='datalim')
    ax.set_xlabel('x [m]')
    ax.set_ylabel('y [m]')
    ax.set_title(f'Paths; robots drawn at t = {instants[0]:.1f} s (outline) and {instants[1]:.1f} s (filled)')
    ax.legend(loc='upper right', fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, 'paths.png')

    def over_time(name: str, key: Any, ylabel: str, title: str, skip_leader: bool = False) -> None:
        fig, ax = plt.subplots(figsize=(7.0, 3.6))
        for j, s in enumerate(series):
            if skip_leader and j == 0:
                continue
            ax.plot(s.t, key(s), color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
        ax.set_xlabel('t [s]')
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.legend(fontsize=8)
        ax.grid(True, alpha=0.3)
        save(fig, name)

    over_time('distance_error.png', lambda s: s.distance_error, r'$\|\tilde{x}\|$ [m]', 'Distance error')
    over_time('orientation_error.png', lambda s: s.orientation_error, r'$\tilde{\theta} = \theta_d - \theta$ [rad]',
              'Orientation error')
    over_time('observation_error.png', lambda s: s.observation_error, r'$\bar{\theta} = \theta - \hat{\theta}$ [rad]',
              'Observation error')
    over_time('delays.png', lambda s: s.tau, r'$\tau_j$ [s]', 'Delays', skip_leader=len(series) > 1)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7.0, 5.4), sharex=True)
    for j, s in enumerate(series):
        a1.plot(s.t, s.nu, color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
        a2.plot(s.t, s.omega, color=colors[j % len(colors)], lw=1.0, label=_label(s, names, j))
    a1.set_ylabel(r'$\nu$ [m/s]')
    a2.set_ylabel(r'$\omega$ [rad/s]')
    a2.set_xlabel('t [s]')
    a1.set_title('Linear and angular velocity commands')
    a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(True, alpha=0.3)
    save(fig, 'velocities.png')
    return paths


def write_foreign_figures(scores: Sequence[Any], out: Path) -> list[Path]:
    """paths.png and heading.png (the recorded yaw and each estimator) of ``foreign`` scores."""
    plt = _plt()
    paths = []
    colors = plt.rcParams['axes.prop_cycle'].by_key()['color']
    fig, ax = plt.subplots(figsize=(6.0, 6.0))
    for j, s in enumerate(scores):
        ax.plot(s.x, s.y, color=colors[j % len(colors)], lw=1.0, label=s.topic)
    ax.set_aspect('equal', adjustable='datalim')
    ax.set(xlabel='x [m]', ylabel='y [m]', title='Recorded paths')
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / 'paths.png', dpi=120)
    plt.close(fig)
    paths.append(out / 'paths.png')
    fig, axes = plt.subplots(max(len(scores), 1), 1, figsize=(7.0, 3.2 * max(len(scores), 1)), squeeze=False)
    for a, s in zip(axes[:, 0], scores):
        truth = np.arctan2(np.sin(s.yaw - s.offset), np.cos(s.yaw - s.offset)) if s.fit else s.yaw
        a.plot(s.t, truth, 'k', lw=1.0, label='recorded yaw − offset')
        for k, (name, th) in enumerate(s.headings.items()):
            a.plot(s.t, th, color=colors[k % len(colors)], lw=0.8, ls='--', label=name)
        a.set(ylabel='heading [rad]', title=s.topic)
        a.legend(fontsize=7)
        a.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel('t [s] (receive clock, from the first sample)')
    fig.tight_layout()
    fig.savefig(out / 'heading.png', dpi=120)
    plt.close(fig)
    paths.append(out / 'heading.png')
    return paths
