"""Raw pulse data sets (SPEC.md section 3): writing.

A data set is a folder with ``engine_pulses.csv``, ``wheel_pulses.csv``
(column ``t``, s, ascending), ``ecs.csv`` (``t, torque_request,
engine_torque, engine_speed``), ``vehicle.yaml`` and, for simulations,
``truth.csv`` (``t, theta_m, omega_m, theta_l, omega_l, T_m, theta_b,
theta_d, alpha``). Files are written to a temporary name and renamed, so
that an interrupted run never leaves a half-written file under the final
name.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Mapping

import numpy as np
import yaml

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.vehicle import Vehicle

__all__ = ['write_dataset', 'TRUTH_COLUMNS', 'ECS_COLUMNS']



def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + '.part')
    tmp.write_text(text)
    os.replace(tmp, path)


def _csv(header: tuple, columns: list, fmts: list) -> str:
    lines = [','.join(header)]
    rows = np.column_stack(columns) if columns and len(columns[0]) else np.zeros((0, len(header)))
    fmt = ','.join(fmts)
    lines.extend(fmt % tuple(row) for row in rows)
    return '\n'.join(lines) + '\n'


def _edges_csv(stamps_ns: np.ndarray) -> str:
    stamps = np.asarray(stamps_ns, dtype=np.int64).tolist()
    body = '\n'.join(f'{"-" if s < 0 else ""}{abs(s) // 1_000_000_000}.{abs(s) % 1_000_000_000:09d}'
                      for s in stamps)
    return 't\n' + body + ('\n' if len(stamps) else '')


def write_dataset(out_dir: str | os.PathLike, engine_edges_ns: np.ndarray,
                  wheel_edges_ns: np.ndarray, ecs: Mapping[str, np.ndarray],
                  vehicle_file: Vehicle, truth: Mapping[str, np.ndarray] | None = None) -> Path:
    """Write a raw pulse data set.

    Parameters
    ----------
    out_dir : path-like
        Folder to create or fill.
    engine_edges_ns, wheel_edges_ns : array of int
        Edge stamps (ns).
    ecs : mapping of arrays
        Keys of :data:`ECS_COLUMNS` (SI units).
    vehicle_file : Vehicle
        Written as ``vehicle.yaml`` (its ``alpha`` is the estimator's initial
        guess, not the truth).
    truth : mapping of arrays, optional
        Plant truth with keys t, theta_m, omega_m, theta_l, omega_l, t_m,
        theta_b, theta_d, alpha.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _atomic_write(out / 'engine_pulses.csv', _edges_csv(engine_edges_ns))
    _atomic_write(out / 'wheel_pulses.csv', _edges_csv(wheel_edges_ns))
    _atomic_write(out / 'ecs.csv', _csv(ECS_COLUMNS, [np.asarray(ecs[c], float) for c in ECS_COLUMNS],
                                        ['%.9f', '%.6f', '%.6f', '%.6f']))
    data = vehicle_file.as_dict()
    _atomic_write(out / 'vehicle.yaml', yaml.safe_dump(data, sort_keys=False))
    if truth is not None:
        cols = [truth['t'], truth['theta_m'], truth['omega_m'], truth['theta_l'], truth['omega_l'],
                truth['t_m'], truth['theta_b'], truth['theta_d'], truth['alpha']]
        _atomic_write(out / 'truth.csv', _csv(TRUTH_COLUMNS, [np.asarray(c, float) for c in cols],
                                              ['%.6f'] + ['%.9g'] * 8))
    return out
