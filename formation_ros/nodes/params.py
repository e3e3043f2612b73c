"""Node parameters: :class:`Param` specs, their value checks, :class:`ParameterSet`.

A spec carries its default, description, check and range; :class:`ParameterSet` declares
the specs on a node, refuses a bad value at start (naming the parameter) and at run time
(with the reason), and :func:`param_table` renders them for docs/nodes.md.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Mapping, Sequence

import rclpy
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.node import Node

from ..core.errors import FormationError, ParameterError
from ..core.robot import PRESETS, RobotModel, preset

Check = Callable[[Any], Any]


# --------------------------------------------------------------------------- value checks

def _number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f'must be a number, got {v!r}')
    return float(v)


def positive_number(v: Any) -> float:
    """A finite number > 0."""
    x = _number(v)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f'must be a finite number > 0, got {v!r}')
    return x


def non_negative(v: Any) -> float:
    """A finite number >= 0."""
    x = _number(v)
    if not math.isfinite(x) or x < 0.0:
        raise ValueError(f'must be a finite number >= 0, got {v!r}')
    return x


def any_number(v: Any) -> float:
    """Any finite number."""
    x = _number(v)
    if not math.isfinite(x):
        raise ValueError(f'must be finite, got {v!r}')
    return x


def one_of(*choices: str) -> Check:
    """One of ``choices`` (listed in the descriptor and the docs)."""
    def check(v: Any) -> str:
        if v not in choices:
            raise ValueError(f"must be one of {', '.join(choices)}, got {v!r}")
        return v
    check.choices = choices  # type: ignore[attr-defined]
    return check


def int_at_least(lo: int) -> Check:
    """An integer >= ``lo``."""
    def check(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f'must be an integer >= {lo}, got {v!r}')
        return v
    return check


def name_list(v: Any) -> list[str]:
    """A non-empty list of distinct, non-empty names."""
    names = list(v)
    if not names or any(not isinstance(n, str) or not n.strip() for n in names):
        raise ValueError(f'must be a non-empty list of non-empty names, got {names!r}')
    if len(set(names)) != len(names):
        raise ValueError(f'names must be distinct, got {names!r}')
    return names


def any_value(v: Any) -> Any:
    """Anything (the descriptor's type is the only check)."""
    return v


# --------------------------------------------------------------------------- specs

@dataclass
class Param:
    """One declared parameter: its default, description, check and descriptor range.

    ``check`` returns the (coerced) value or raises ``ValueError`` with the reason; the
    reason is reported with the parameter's name at start and as the refusal reason of a
    runtime update. ``lo``/``hi`` also go into the descriptor (FloatingPointRange or
    IntegerRange), where tools show them and rclpy enforces them. Floating-point
    parameters accept integers too (``k_a: 3`` in a YAML file means 3.0).
    """

    name: str
    default: Any
    description: str
    check: Check = any_value
    lo: float | int | None = None
    hi: float | int | None = None
    read_only: bool = False
    constraints: str = ''

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(name=self.name, description=self.description,
                                read_only=self.read_only)
        cons = self.constraints
        choices = getattr(self.check, 'choices', None)
        if choices and not cons:
            cons = 'one of: ' + ', '.join(choices)
        d.additional_constraints = cons
        dv = self.default
        if isinstance(dv, bool):
            d.type = ParameterType.PARAMETER_BOOL
        elif isinstance(dv, int):
            d.type = ParameterType.PARAMETER_INTEGER
            if self.lo is not None or self.hi is not None:
                d.integer_range = [IntegerRange(
                    from_value=int(self.lo if self.lo is not None else -2**62),
                    to_value=int(self.hi if self.hi is not None else 2**62), step=0)]
        elif isinstance(dv, float):
            # dynamic typing, so that an integer in a YAML file is accepted (``check``
            # coerces it); rclpy still applies the range to double values
            d.type = ParameterType.PARAMETER_DOUBLE
            d.dynamic_typing = True
            if self.lo is not None or self.hi is not None:
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.lo if self.lo is not None else -1e300),
                    to_value=float(self.hi if self.hi is not None else 1e300), step=0.0)]
        elif isinstance(dv, str):
            d.type = ParameterType.PARAMETER_STRING
        elif isinstance(dv, (list, tuple)):
            if not dv:
                # an empty default means 'not given': a list of any type replaces it
                d.dynamic_typing = True
            elif all(isinstance(x, str) for x in dv):
                d.type = ParameterType.PARAMETER_STRING_ARRAY
            elif all(isinstance(x, float) for x in dv):
                d.type = ParameterType.PARAMETER_DOUBLE_ARRAY
            else:
                d.type = ParameterType.PARAMETER_INTEGER_ARRAY
        return d

    def validate(self, value: Any) -> Any:
        """The checked value, or :class:`ParameterError` naming the parameter."""
        try:
            v = self.check(value)
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                if self.lo is not None and v < self.lo:
                    raise ValueError(f'must be >= {self.lo}, got {value!r}')
                if self.hi is not None and v > self.hi:
                    raise ValueError(f'must be <= {self.hi}, got {value!r}')
        except ValueError as e:
            raise ParameterError(f"parameter '{self.name}': {e}") from None
        return v


MODEL_OVERRIDES = ('max_wheel_speed', 'axle_length', 'body_diameter')


def robot_model_params() -> list[Param]:
    """``robot_model`` and its overrides: the same on the robot nodes and the simulators,
    so one ``--params-file`` describes the robot to both."""
    return [
        Param('robot_model', 'khepera3', 'robot preset: wheel-speed limits and body size',
              one_of(*sorted(PRESETS)), read_only=True),
        Param('max_wheel_speed', 0.0, "top wheel rim speed [m/s]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=100.0, read_only=True),
        Param('axle_length', 0.0, "wheel separation [m]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=10.0, read_only=True),
        Param('body_diameter', 0.0, "robot body diameter [m]; 0 = the robot_model's",
              non_negative, lo=0.0, hi=10.0, read_only=True),
    ]


def robot_model(values) -> tuple[RobotModel, list[str]]:
    """The model :func:`robot_model_params` describe, and the overrides that were given."""
    model = preset(values['robot_model'])
    over = {k: values[k] for k in MODEL_OVERRIDES if values[k] > 0}
    return (dataclasses.replace(model, **over) if over else model), list(over)


@dataclass
class _Listener:
    names: frozenset
    apply: Callable[[dict], None]
    validate: Callable[[dict], None] | None = None


class ParameterSet:
    """Declares ``params`` on ``node`` with descriptors and validates them at once.

    Any bad value raises :class:`ParameterError` naming the parameter (the caller lets it
    end the node: ``runtime.run`` prints it and exits with code 2). Afterwards, runtime
    updates go through the same checks in an on-set-parameters callback: a bad value is
    refused with the reason and the running values stay as they were. Listeners
    registered with :meth:`on_change` validate a whole candidate set (e.g. all gains
    together) and then apply it after rclpy has stored the new values.
    """

    def __init__(self, node: Node, params: Iterable[Param]):
        self._node = node
        self._specs: dict[str, Param] = {}
        self.values: dict[str, Any] = {}
        self._listeners: list[_Listener] = []
        for p in params:
            self._specs[p.name] = p
            try:
                value = node.declare_parameter(p.name, p.default, p.descriptor()).value
            except ParameterException as e:
                raise ParameterError(f"parameter '{p.name}': {e}") from None
            self.values[p.name] = p.validate(value)
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def on_change(self, names: Iterable[str], apply: Callable[[dict], None],
                  validate: Callable[[dict], None] | None = None) -> None:
        """Call ``validate(candidate)`` before and ``apply(values)`` after an update that
        touches any of ``names``; both get the full value dict."""
        self._listeners.append(_Listener(frozenset(names), apply, validate))

    def _candidate(self, params: Sequence[rclpy.parameter.Parameter]) -> tuple[dict, set]:
        cand = dict(self.values)
        changed = set()
        for prm in params:
            spec = self._specs.get(prm.name)
            if spec is None:
                continue
            cand[prm.name] = spec.validate(prm.value)
            changed.add(prm.name)
        return cand, changed

    def _on_set(self, params) -> SetParametersResult:
        try:
            cand, changed = self._candidate(params)
            for li in self._listeners:
                if li.validate is not None and li.names & changed:
                    li.validate(cand)
        except FormationError as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _post_set(self, params) -> None:
        cand, changed = self._candidate(params)
        self.values = cand
        for li in self._listeners:
            if li.names & changed:
                li.apply(cand)


# --------------------------------------------------------------------------- docs

def param_values(specs: Iterable[Param]) -> Mapping[str, Any]:
    """The defaults of ``specs`` (for documentation and tests)."""
    return {p.name: p.default for p in specs}


def param_table(specs: Iterable[Param]) -> str:
    """A Markdown table of ``specs`` (docs/nodes.md is generated from the nodes' specs)."""
    rows = ['| parameter | default | range | runtime | description |',
            '|---|---|---|---|---|']
    for p in specs:
        rng = ''
        if p.lo is not None or p.hi is not None:
            rng = f"[{'' if p.lo is None else p.lo}, {'' if p.hi is None else p.hi}]"
        choices = getattr(p.check, 'choices', None)
        if choices:
            rng = ' \\| '.join(choices)
        default = p.default
        if isinstance(default, bool):
            default = str(default).lower()
        elif default == '':
            default = '""'
        elif isinstance(default, list):
            default = '[' + ', '.join(map(str, default)) + ']'
        desc = (p.description + (f' ({p.constraints})' if p.constraints else '')).replace('|', '\\|')
        rows.append(f'| `{p.name}` | `{default}` | {rng} | '
                    f"{'read-only' if p.read_only else 'yes'} | {desc} |")
    return '\n'.join(rows) + '\n'
