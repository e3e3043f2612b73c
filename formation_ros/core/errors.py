"""Typed errors and the input checks every core entry point uses."""
from __future__ import annotations

import math


class FormationError(ValueError):
    """Base class of the core's documented errors (a ``ValueError``)."""


class NonFiniteError(FormationError):
    """A position, rate, time or gain is NaN or infinite."""


class TimeStepError(FormationError):
    """A time step is zero or negative where a positive one is required."""


class ParameterError(FormationError):
    """A gain or option is out of its documented range."""


def finite(name: str, value: float) -> float:
    """Return ``value`` as float, or raise :class:`NonFiniteError` naming it."""
    v = float(value)
    if not math.isfinite(v):
        raise NonFiniteError(f'{name} must be finite, got {value!r}')
    return v


def positive(name: str, value: float) -> float:
    """Return ``value`` as float if finite and > 0, else raise :class:`ParameterError`."""
    v = float(value)
    if not math.isfinite(v) or v <= 0.0:
        raise ParameterError(f'{name} must be a finite number > 0, got {value!r}')
    return v


def non_negative(name: str, value: float) -> float:
    """Return ``value`` as float if finite and >= 0, else raise :class:`ParameterError`."""
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f'{name} must be a finite number >= 0, got {value!r}')
    return v


def all_finite(xp, **values) -> None:
    """Array form of :func:`finite`: raise naming the first argument with a NaN or Inf."""
    for name, v in values.items():
        if not xp.all(xp.isfinite(v)):
            raise NonFiniteError(f'{name} must be finite, got {v!r}')


def lookup(what: str, table: dict, name: str, error: type = ParameterError):
    """``table[name]``, or raise ``error`` naming ``what`` and the choices."""
    try:
        return table[name]
    except KeyError:
        raise error(f'unknown {what} {name!r}: use one of {sorted(table)}') from None
