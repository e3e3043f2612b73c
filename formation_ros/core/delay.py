"""State-dependent delay (19) and the delay chain passed down the convoy."""
from __future__ import annotations

import math
from typing import NamedTuple

from .errors import ParameterError, all_finite, finite, non_negative, positive

DELAY_FORMS = ('chain', 'paper')


class DelayInfo(NamedTuple):
    """What robot j passes to robot j+1: its delay, the delay's rate, and its own s, ṡ."""

    tau: float = 0.0
    tau_dot: float = 0.0
    s: float = 0.0
    s_dot: float = 0.0


LEADER_DELAY = DelayInfo()


class DelayDynamics:
    """Delay dynamics (19): ``ṡ_j = −γ s_j + a (1 − exp(−b/ρ̃_j))``, ``s_j(0) = s_0 ≥ 0``.

    ``ρ̃_j`` is the distance to the robot ahead. Integrated exactly with ``ρ̃`` held over the
    step: ``s ← s* + (s − s*) e^{−γΔt}``, ``s* = (a/γ)(1 − e^{−b/ρ̃})``. ``xp``: ``math`` or
    ``numpy`` (``ρ̃`` and ``s`` as arrays over many runs).
    """

    __slots__ = ('a', 'b', 'gamma', 's0', 's', 's_dot', 't', 'initialized', 'xp')

    def __init__(self, a: float = 3.0, b: float = 1.0, gamma: float = 1.0, s0: float = 0.0,
                 xp=math):
        self.a = positive('delay a', a)
        self.b = positive('delay b', b)
        self.gamma = positive('delay gamma', gamma)
        self.s0 = non_negative('delay s0', s0)
        self.s = self.s0
        self.s_dot = 0.0
        self.t = 0.0
        self.initialized = False
        self.xp = xp

    def join(self, rho) -> None:
        """Start at the equilibrium ``s* = (a/γ)(1 − e^{−b/ρ̃})`` of the spacing ``ρ̃`` seen
        (an initial ``s_j(0)`` of (19), for a follower that joins a convoy in motion: from
        ``s_0 = 0`` its point would start at the robot ahead's)."""
        self.s = self.drive(rho) / self.gamma

    def pause(self) -> None:
        """Keep ``s`` but do not integrate across the time until the next step (no windup)."""
        self.initialized = False
        self.s_dot = 0.0

    def drive(self, rho):
        """The input term ``a (1 − exp(−b/ρ̃))`` of (19); ``ρ̃ = 0`` counts as touching."""
        return self.a * (1.0 - self.xp.exp(-self.b / (self.xp.fabs(rho) + 1e-300)))

    def step(self, t: float, rho) -> tuple:
        """Advance to time ``t`` with distance ``rho``; returns ``(s, ṡ)``."""
        if self.xp is math:
            if not math.isfinite(rho):
                finite('rho', rho)
        else:
            all_finite(self.xp, rho=rho)
        drive = self.drive(rho)
        if self.initialized:
            dt = t - self.t
            if dt > 0.0:
                star = drive / self.gamma
                self.s = star + (self.s - star) * math.exp(-self.gamma * dt)
                self.t = t
        else:
            self.initialized = True
            self.t = t
        self.s_dot = drive - self.gamma * self.s
        return self.s, self.s_dot


def combine_delay(form: str, upstream: DelayInfo, s: float, s_dot: float) -> DelayInfo:
    """Robot j's delay from robot j−1's :class:`DelayInfo` and its own ``s_j, ṡ_j``.

    - ``chain`` (default): ``τ_j = τ_{j−1} + s_j``, ``τ̇_j = τ̇_{j−1} + ṡ_j``. Each follower
      sits one ``s`` behind the one ahead, for any convoy length.
    - ``paper``: (19b) ``τ_j = s_j + s_{j−1}`` with ``s_0 = 0``. Identical for one or two
      followers; for three or more ``τ_3 − τ_2 = s_3 − s_1 → 0`` and followers 2 and 3 are
      driven onto the same point (the one change a convoy of more than two followers needs).
    """
    if form == 'chain':
        return DelayInfo(upstream.tau + s, upstream.tau_dot + s_dot, s, s_dot)
    if form == 'paper':
        return DelayInfo(upstream.s + s, upstream.s_dot + s_dot, s, s_dot)
    raise ParameterError(f'delay_form must be one of {DELAY_FORMS}, got {form!r}')
