"""Validated parameter dataclasses for the estimators.

Each parameter class lists ``SPEC = {name: ParamSpec(description, check,
must)}``; :func:`params_from_mapping` refuses unknown keys and non-finite
or out-of-range values with a message naming the section and key. The
nodes declare the same names as ROS parameters (``size.rate`` ...).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Mapping, Optional

__all__ = ['ParamSpec', 'ValidatedParams', 'params_from_mapping', 'load_estimator_config']


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """Description and check of one parameter."""

    description: str
    check: Optional[Callable[[float], bool]] = None
    must: str = ''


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
        value = float(raw) if isinstance(default, float) else raw
        if isinstance(value, float) and not math.isfinite(value):
            raise ValueError(f'{source}: parameter {key!r}: must be finite, got {raw!r}')
        spec = cls.SPEC.get(key)
        if spec and spec.check and not spec.check(value):
            raise ValueError(f'{source}: parameter {key!r}: must be {spec.must}, got {raw!r}')
        values[key] = value
    return cls(**values)


def load_estimator_config(path) -> dict:
    """Sections of an estimator parameter file (ROS 2 format or plain).

    Accepts ``/**: {ros__parameters: {prefilter: {...}, size: {...}, state: {...}}}``
    or the plain mapping of sections.
    """
    from pathlib import Path

    from backlash_common.yamlio import safe_load
    path = Path(path)
    try:
        data = safe_load(path.read_text())
    except OSError as exc:
        raise ValueError(f'{path}: cannot read ({exc.strerror or exc})') from exc
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping')
    for value in list(data.values()):
        if isinstance(value, dict) and 'ros__parameters' in value:
            data = value['ros__parameters']
            break
    unknown = set(data) - {'prefilter', 'size', 'state', 'replay'}
    if unknown:
        raise ValueError(f'{path}: unknown section {sorted(unknown)[0]!r} '
                         '(expected prefilter, size, state, replay)')
    return {k: dict(v or {}) for k, v in data.items()}
