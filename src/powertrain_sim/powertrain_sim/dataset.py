"""Raw pulse data sets (SPEC.md section 3): writing.

A data set is a folder with ``engine_pulses.csv``, ``wheel_pulses.csv``
(column ``t``, s, ascending), ``ecs.csv`` (``t, torque_request,
engine_torque, engine_speed``), ``vehicle.yaml`` and, for simulations,
``truth.csv`` (``t, theta_m, omega_m, theta_l, omega_l, T_m, theta_b,
theta_d, alpha``) and ``generation.json`` (the generator's settings).

The data set is written whole or not at all
(:class:`backlash_common.outdir.ResultDir`): every file goes into a
temporary folder beside the target, renamed onto it at the end, so that an
interrupted run leaves the previous data set untouched and a new one
replaces it as a whole (no ``truth.csv`` of an older drive left beside a
``--no-truth`` one).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np
import yaml

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.outdir import ResultDir
from backlash_common.vehicle import Vehicle

__all__ = ['write_dataset', 'TRUTH_COLUMNS', 'ECS_COLUMNS']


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
                  vehicle_file: Vehicle, truth: Mapping[str, np.ndarray] | None = None,
                  meta: Optional[Mapping[str, Any]] = None, force: bool = False,
                  option: str = 'OUT_DIR', command: str = 'generate') -> Path:
    """Write a raw pulse data set, whole or not at all.

    Parameters
    ----------
    out_dir : path-like
        Folder to create, or to replace as a whole if a backlash command
        wrote it (see :class:`backlash_common.outdir.ResultDir`).
    engine_edges_ns, wheel_edges_ns : array of int
        Edge stamps (ns).
    ecs : mapping of arrays
        Keys of :data:`ECS_COLUMNS` (SI units).
    vehicle_file : Vehicle
        Written as ``vehicle.yaml`` (its ``alpha`` is the estimator's initial
        guess, not the truth).
    truth : mapping of arrays, optional
        Plant truth with keys t, theta_m, omega_m, theta_l, omega_l, t_m,
        theta_b, theta_d, alpha; None: no ``truth.csv``.
    meta : mapping, optional
        Written as ``generation.json`` (JSON-ready values).
    force : bool
        Replace a non-empty folder that no backlash command wrote.
    option, command : str
        Name of the option naming ``out_dir`` and of the command, for
        messages and the result marker.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    backlash_common.outdir.OutputError
        ``out_dir`` is a file, or a foreign non-empty folder without ``force``.
    """
    with ResultDir(out_dir, command=command, force=force, option=option) as tmp:
        _write_files(tmp, engine_edges_ns, wheel_edges_ns, ecs, vehicle_file, truth)
        if meta is not None:
            (tmp / 'generation.json').write_text(json.dumps(meta, indent=2) + '\n')
    return Path(out_dir)


def _write_files(out: Path, engine_edges_ns, wheel_edges_ns, ecs, vehicle_file: Vehicle,
                 truth) -> None:
    """The CSV files and ``vehicle.yaml`` of a data set, into the (temporary) folder ``out``."""
    (out / 'engine_pulses.csv').write_text(_edges_csv(engine_edges_ns))
    (out / 'wheel_pulses.csv').write_text(_edges_csv(wheel_edges_ns))
    (out / 'ecs.csv').write_text(_csv(ECS_COLUMNS, [np.asarray(ecs[c], float) for c in ECS_COLUMNS],
                                      ['%.9f', '%.6f', '%.6f', '%.6f']))
    (out / 'vehicle.yaml').write_text(yaml.safe_dump(vehicle_file.as_dict(), sort_keys=False))
    if truth is not None:
        cols = [truth['t'], truth['theta_m'], truth['omega_m'], truth['theta_l'], truth['omega_l'],
                truth['t_m'], truth['theta_b'], truth['theta_d'], truth['alpha']]
        (out / 'truth.csv').write_text(_csv(TRUTH_COLUMNS, [np.asarray(c, float) for c in cols],
                                            ['%.6f'] + ['%.9g'] * 8))
