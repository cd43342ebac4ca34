"""Validated parameter dataclasses for the estimators.

Each parameter class lists ``SPEC = {name: ParamSpec(description, check,
must, lo=..., hi=...)}``; :func:`params_from_mapping` refuses unknown keys
and non-finite or out-of-range values with a message naming the section and
key. The nodes declare the same names as ROS parameters (``size.rate`` ...),
with the same ranges in their descriptors.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, Optional

__all__ = ['ParamSpec', 'ValidatedParams', 'params_from_mapping', 'load_estimator_config']


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """Description, check and range of one parameter.

    Attributes
    ----------
    description : str
        Meaning and unit (the ROS parameter's description).
    check : callable, optional
        Predicate the value must satisfy (e.g. an open bound ``v > 0``).
    must : str
        What ``check`` asks, for the message (``'> 0'``).
    lo, hi : float, optional
        Closed plausibility range of a numeric parameter (both or neither):
        validated by :func:`params_from_mapping` and put into the nodes'
        ROS parameter descriptors (``ros2 param describe`` shows it, rclpy
        enforces it on every set). ``check`` may narrow it.
    """

    description: str
    check: Optional[Callable[[float], bool]] = None
    must: str = ''
    lo: Optional[float] = None
    hi: Optional[float] = None

    def range_text(self) -> str:
        """``[lo, hi]`` ('' without a range)."""
        if self.lo is None:
            return ''
        return f'[{_short(self.lo)}, {_short(self.hi)}]'


def _short(x: float) -> str:
    return f'{x:g}'.replace('e+0', 'e').replace('e+', 'e').replace('e-0', 'e-')


class ValidatedParams:
    """Base of the parameter dataclasses: ``from_mapping`` with validation."""

    SPEC: dict = {}
    SOURCE = 'parameters'  # section named in error messages

    @classmethod
    def from_mapping(cls, data: Optional[Mapping[str, Any]], source: Optional[str] = None):
        """Validated parameters from a mapping (unknown keys refused)."""
        return params_from_mapping(cls, data, source or cls.SOURCE)


def params_from_mapping(cls, data: Optional[Mapping[str, Any]], source: str):
    """Build ``cls`` from a mapping, validating every value."""
    data = dict(data or {})
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            raise ValueError(f'{source}: unknown parameter {key!r} (known: {", ".join(fields)})')
    values = {}
    for key, raw in data.items():
        default = fields[key].default
        if isinstance(default, bool):
            if not isinstance(raw, bool):
                raise ValueError(f'{source}: parameter {key!r}: expected true/false, got {raw!r}')
            values[key] = raw
            continue
        if isinstance(default, str):
            if not isinstance(raw, str):
                raise ValueError(f'{source}: parameter {key!r}: expected a string, got {raw!r}')
            spec = cls.SPEC.get(key)
            if spec and spec.check and not spec.check(raw):
                raise ValueError(f'{source}: parameter {key!r}: must be {spec.must}, got {raw!r}')
            values[key] = raw
            continue
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ValueError(f'{source}: parameter {key!r}: expected a number, got {raw!r}')
        if isinstance(default, int):        # a count: 20.0 is 20, 2.5 is refused (it is no count)
            if isinstance(raw, float) and not raw.is_integer():
                raise ValueError(f'{source}: parameter {key!r}: expected a whole number, got {raw!r}')
            raw = int(raw)
        try:
            value = float(raw) if isinstance(default, float) else raw
        except OverflowError:  # an integer beyond float range
            raise ValueError(f'{source}: parameter {key!r}: must be finite, got an integer of '
                             f'{len(str(abs(raw)))} digits') from None
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f'{source}: parameter {key!r}: must be finite, got {raw!r}')
        spec = cls.SPEC.get(key)
        if spec and spec.check and not spec.check(value):
            raise ValueError(f'{source}: parameter {key!r}: must be {spec.must}, got {raw!r}')
        if spec and spec.lo is not None and not spec.lo <= value <= spec.hi:
            raise ValueError(f'{source}: parameter {key!r}: must be within {spec.range_text()} '
                             f'({spec.description}), got {raw!r}')
        values[key] = value
    return cls(**values)


def load_estimator_config(path) -> dict:
    """Sections of an estimator parameter file (ROS 2 format or plain).

    Accepts ``/**: {ros__parameters: {prefilter: {...}, size: {...}, state: {...}}}``
    or the plain mapping of sections.

    Raises
    ------
    ValueError
        The file cannot be read or is not valid YAML (the message names the
        file, and the line and column of a parse error), is not a mapping of
        sections, or has an unknown section or a section that is not a
        mapping.
    """
    from pathlib import Path

    from backlash_common.yamlio import load_yaml_file
    path = Path(path)
    data = load_yaml_file(path)  # YamlError (a ValueError) names file, line and column
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping of sections (prefilter, size, state, replay), '
                         f'got {type(data).__name__}')
    for value in list(data.values()):
        if isinstance(value, dict) and 'ros__parameters' in value:
            data = value['ros__parameters']
            break
    if not isinstance(data, dict):
        raise ValueError(f'{path}: ros__parameters must be a mapping of sections, got '
                         f'{type(data).__name__}')
    sections = ('prefilter', 'size', 'state', 'replay')
    unknown = [k for k in data if k not in sections]
    if unknown:
        raise ValueError(f'{path}: unknown section {str(sorted(unknown, key=str)[0])!r} '
                         '(expected prefilter, size, state, replay)')
    for key, value in data.items():
        if value is not None and not isinstance(value, dict):
            raise ValueError(f'{path}: section {key!r} must be a mapping of parameters, got '
                             f'{value!r}')
    return {k: dict(v or {}) for k, v in data.items()}
