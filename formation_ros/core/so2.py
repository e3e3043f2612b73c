"""Small SO(2) helpers: a rotation is kept as its first column ``Θ = (cos θ, sin θ)``."""
from __future__ import annotations

import math

TWO_PI = 2.0 * math.pi


def wrap(angle: float) -> float:
    """Wrap an angle to (-π, π]."""
    a = math.fmod(angle + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def rotate(c, s, angle, xp=math):
    """Compose ``Rot(angle)`` with the rotation (c, s), then project back onto SO(2).

    The projection (divide by the norm) removes rounding drift, so after any number of
    updates ``R = [[c, -s], [s, c]]`` is orthonormal with det +1 to machine precision.
    ``xp``: ``math`` for floats, ``numpy`` for arrays.
    """
    ca = xp.cos(angle)
    sa = xp.sin(angle)
    c2 = ca * c - sa * s
    s2 = sa * c + ca * s
    n = xp.sqrt(c2 * c2 + s2 * s2)
    return c2 / n, s2 / n
