"""Controller parameter files: one YAML per law under ``config/controllers/``.

Format (ROS 2 parameter file, read by the ``arbiter`` node and by the
evaluate / tune / bench tools)::

    /**:
      ros__parameters:
        laws:
          pid_comp: {kp: 25.0, ki: 180.0, ...}

Every key is validated by the law's parameter class (unknown keys and
values out of range are refused, naming the file, the law and the key); a
file that is not valid YAML is refused naming the file, line and column.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterable, Optional, Union

from backlash_common.vehicle import config_dir
from backlash_common.yamlio import load_yaml_file

from .laws import CONTROLLERS

__all__ = ['default_params_dir', 'load_law_params', 'write_law_params']


def default_params_dir() -> Path:
    """The shipped tuned parameters (``config/controllers``)."""
    return config_dir() / 'controllers'


def _files(where: Union[str, Path, Iterable]) -> list[Path]:
    if isinstance(where, (str, Path)):
        p = Path(where)
        if p.is_dir():
            return sorted(p.glob('*.yaml'))
        if not p.is_file():
            raise FileNotFoundError(f'controller parameters: {p} does not exist')
        return [p]
    out = []
    for w in where:
        out += _files(w)
    return out


def load_law_params(where: Optional[Union[str, Path, Iterable]] = None) -> dict:
    """Validated parameters per law from files or directories (default: the shipped ones).

    Returns ``{law name: parameter object}``; later files override earlier ones.
    """
    out = {}
    for f in _files(default_params_dir() if where is None else where):
        data = load_yaml_file(f)  # YamlError (a ValueError) names file, line and column
        if isinstance(data, dict) and len(data) == 1 and isinstance(next(iter(data.values())), dict) \
                and 'ros__parameters' in next(iter(data.values())):
            data = next(iter(data.values()))['ros__parameters']
        if not isinstance(data, dict) or not isinstance(data.get('laws'), dict):
            raise ValueError(f"{f}: expected a mapping with a 'laws' section")
        for name, values in data['laws'].items():
            if name not in CONTROLLERS:
                raise ValueError(f'{f}: unknown law {name!r} (known: {", ".join(CONTROLLERS)})')
            if values is not None and not isinstance(values, dict):
                raise ValueError(f'{f}: laws.{name} must be a mapping of parameters, got {values!r}')
            pcls = CONTROLLERS[name][1]
            try:
                out[name] = pcls.from_mapping(values or {}, f'laws.{name}')
            except ValueError as exc:
                raise ValueError(f'{f}: {exc}') from exc
    return out


def write_law_params(path: Union[str, Path], name: str, values: dict, header: str = '') -> Path:
    """Write one law's parameters as a ROS 2 parameter file (validated first)."""
    CONTROLLERS[name][1].from_mapping(values, f'laws.{name}')
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [f'# {h}' for h in header.splitlines()] + ['/**:', '  ros__parameters:', '    laws:',
                                                       f'      {name}:']
    for k, v in values.items():
        if isinstance(v, bool):
            text = 'true' if v else 'false'
        elif isinstance(v, str):
            text = v
        else:
            text = repr(float(v)) if isinstance(v, float) else str(v)
        lines.append(f'        {k}: {text}')
    path.write_text('\n'.join(lines) + '\n')
    return path
