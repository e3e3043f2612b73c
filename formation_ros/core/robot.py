"""Differential-drive robot model (1): unicycle kinematics with wheel-speed limits."""
from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import FormationError, finite, lookup, positive

SAFETY_MARGIN = 0.03   # the default safety distance is the body diameter and this [m]


@dataclass(frozen=True)
class RobotModel:
    """Geometry and limits of a differential-drive robot (SI units)."""

    name: str
    axle_length: float       # distance between the wheels [m]
    max_wheel_speed: float   # top speed of one wheel [m/s]
    body_diameter: float     # for the safety distance [m]
    wheel_radius: float = 0.021

    def __post_init__(self) -> None:
        positive('axle_length', self.axle_length)
        positive('max_wheel_speed', self.max_wheel_speed)
        positive('body_diameter', self.body_diameter)
        positive('wheel_radius', self.wheel_radius)

    @property
    def safety_distance(self) -> float:
        """The default safety distance: the body diameter and a margin [m]."""
        return round(self.body_diameter + SAFETY_MARGIN, 6)

    @property
    def max_omega(self) -> float:
        """Top turn rate on the spot [rad/s]."""
        return 2.0 * self.max_wheel_speed / self.axle_length

    def saturate(self, nu: float, omega: float) -> tuple[float, float]:
        """Scale ``(ν, ω)`` so that neither wheel exceeds its top speed.

        Both wheels are scaled by the same factor, so the turning radius ``ν/ω`` is kept
        (clipping one wheel would bend the path). Floats or numpy arrays.
        """
        vmax = self.max_wheel_speed
        m = abs(nu) + abs(0.5 * self.axle_length * omega)   # = max(|ν + Lω/2|, |ν − Lω/2|)
        k = 2.0 * vmax / (m + vmax + abs(m - vmax))          # = vmax / max(m, vmax), branch-free
        return nu * k, omega * k

    def wheel_speeds(self, nu: float, omega: float) -> tuple[float, float]:
        """``(left, right)`` wheel rim speeds [m/s] for ``(ν, ω)``."""
        half = 0.5 * self.axle_length * omega
        return nu - half, nu + half


KHEPERA_III = RobotModel('khepera3', axle_length=0.0885, max_wheel_speed=0.3, body_diameter=0.13)
KHEPERA_IV = RobotModel('khepera4', axle_length=0.1054, max_wheel_speed=0.8, body_diameter=0.14)
PRESETS = {'khepera3': KHEPERA_III, 'khepera4': KHEPERA_IV}


def preset(name: str) -> RobotModel:
    return lookup('robot model', PRESETS, name, FormationError)


def unicycle_step(x, y, theta, nu, omega, dt: float, xp=math):
    """Exact solution of the unicycle (1) ``ẋ = νΘ``, ``θ̇ = ω`` for ``(ν, ω)`` held ``dt``.

    Written as ``Δx = ν dt sinc(ω dt/2) Θ(θ + ω dt/2)``, exact for any step and smooth
    through ``ω = 0``. ``xp``: ``math`` for floats, ``numpy`` for arrays.
    """
    half = 0.5 * omega * dt
    hs = half + (half == 0.0) * 1e-300       # sin(h)/h → 1 at h = 0, no branch
    k = nu * dt * xp.sin(hs) / hs
    mid = theta + half
    return x + k * xp.cos(mid), y + k * xp.sin(mid), theta + 2.0 * half


class SimRobot:
    """A simulated robot: a pose integrated exactly under piecewise-constant commands."""

    __slots__ = ('model', 'x', 'y', 'theta', 'nu', 'omega')

    def __init__(self, model: RobotModel, x: float = 0.0, y: float = 0.0, theta: float = 0.0):
        self.model = model
        self.x = finite('x', x)
        self.y = finite('y', y)
        self.theta = finite('theta', theta)
        self.nu = 0.0
        self.omega = 0.0

    def command(self, nu: float, omega: float) -> None:
        """Apply a command; it is saturated like the real robot's firmware would."""
        if not (math.isfinite(nu) and math.isfinite(omega)):
            finite('nu', nu), finite('omega', omega)
        self.nu, self.omega = self.model.saturate(nu, omega)

    def advance(self, dt: float) -> None:
        if dt > 0.0:
            self.x, self.y, self.theta = unicycle_step(self.x, self.y, self.theta,
                                                       self.nu, self.omega, dt)
