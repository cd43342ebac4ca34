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

__all__ = ['write_dataset', 'DatasetWriter', 'TRUTH_COLUMNS', 'ECS_COLUMNS']


#: number formats of the CSV columns (the files are byte-identical however they are chunked)
_ECS_FMTS = ('%.9f', '%.6f', '%.6f', '%.6f')
_TRUTH_FMTS = ('%.6f',) + ('%.9g',) * 8
_TRUTH_KEYS = ('t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 't_m', 'theta_b', 'theta_d', 'alpha')


def _rows(columns: list, fmts: tuple) -> str:
    """Rows of a CSV body, each ending in a newline ('' for no row)."""
    if not columns or not len(columns[0]):
        return ''
    fmt = ','.join(fmts)
    return ''.join(fmt % tuple(row) + '\n' for row in np.column_stack(columns))


def _edge_rows(stamps_ns) -> str:
    """Edge stamps (ns) as ``s.nnnnnnnnn`` rows, each ending in a newline (exact: no float on the way)."""
    return ''.join(f'{"-" if s < 0 else ""}{abs(s) // 1_000_000_000}.{abs(s) % 1_000_000_000:09d}\n'
                   for s in np.asarray(stamps_ns, dtype=np.int64).tolist())


class DatasetWriter:
    """A data set written chunk by chunk, whole or not at all: a long drive in bounded memory.

    The files are opened in a :class:`~backlash_common.outdir.ResultDir` folder at ``__enter__`` and
    each :meth:`write` appends rows; the folder replaces ``out_dir`` at a clean ``__exit__`` (with
    ``vehicle.yaml`` and, if :attr:`meta` was set, ``generation.json``), and is removed on an exception.
    However the drive is cut into chunks the files are byte-identical (the same row formats).

    Parameters
    ----------
    out_dir, vehicle_file, force, option, command
        As :func:`write_dataset`.
    truth : bool
        Write ``truth.csv`` (then every :meth:`write` gives the truth of its chunk).

    Attributes
    ----------
    meta : dict or None
        Written as ``generation.json`` at the end (JSON-ready values).
    counts : dict of int
        Rows written: ``engine_edges``, ``wheel_edges``, ``ecs_samples``, ``truth_samples``.
    """

    def __init__(self, out_dir: str | os.PathLike, vehicle_file: Vehicle, truth: bool = True,
                 force: bool = False, option: str = 'OUT_DIR', command: str = 'generate'):
        self.vehicle_file = vehicle_file
        self.truth = truth
        self.meta: Optional[Mapping[str, Any]] = None
        self.counts = {'engine_edges': 0, 'wheel_edges': 0, 'ecs_samples': 0, 'truth_samples': 0}
        self._dir = ResultDir(out_dir, command=command, force=force, option=option)
        self._files: dict = {}

    def __enter__(self) -> 'DatasetWriter':
        tmp = self._dir.__enter__()
        try:
            heads = {'engine_pulses.csv': 't', 'wheel_pulses.csv': 't', 'ecs.csv': ','.join(ECS_COLUMNS)}
            if self.truth:
                heads['truth.csv'] = ','.join(TRUTH_COLUMNS)
            for name, head in heads.items():
                f = self._files[name] = open(tmp / name, 'w', encoding='utf-8', newline='\n')
                f.write(head + '\n')
        except BaseException as exc:
            self._close_files()
            self._dir.__exit__(type(exc), exc, exc.__traceback__)
            raise
        return self

    def write(self, engine_edges_ns, wheel_edges_ns, ecs: Mapping[str, np.ndarray],
              truth: Optional[Mapping[str, np.ndarray]] = None) -> None:
        """Append a chunk: edge stamps (ns), ECS samples (keys of :data:`ECS_COLUMNS`) and, with
        ``truth``, the truth (keys of :func:`write_dataset`'s ``truth``), each in time order."""
        f = self._files
        f['engine_pulses.csv'].write(_edge_rows(engine_edges_ns))
        f['wheel_pulses.csv'].write(_edge_rows(wheel_edges_ns))
        f['ecs.csv'].write(_rows([np.asarray(ecs[c], float) for c in ECS_COLUMNS], _ECS_FMTS))
        c = self.counts
        c['engine_edges'] += len(engine_edges_ns)
        c['wheel_edges'] += len(wheel_edges_ns)
        c['ecs_samples'] += len(ecs[ECS_COLUMNS[0]])
        if self.truth:
            if truth is None:
                raise ValueError('DatasetWriter(truth=True): a chunk without its truth')
            f['truth.csv'].write(_rows([np.asarray(truth[k], float) for k in _TRUTH_KEYS], _TRUTH_FMTS))
            c['truth_samples'] += len(truth['t'])

    def _close_files(self) -> None:
        for f in self._files.values():
            f.close()
        self._files = {}

    def __exit__(self, exc_type, exc, tb) -> bool:
        tmp = self._dir.path
        try:
            self._close_files()
            if exc_type is None:
                (tmp / 'vehicle.yaml').write_text(yaml.safe_dump(self.vehicle_file.as_dict(), sort_keys=False))
                if self.meta is not None:
                    (tmp / 'generation.json').write_text(json.dumps(self.meta, indent=2) + '\n')
        except BaseException as err:
            self._dir.__exit__(type(err), err, err.__traceback__)
            raise
        return self._dir.__exit__(exc_type, exc, tb)


def write_dataset(out_dir: str | os.PathLike, engine_edges_ns: np.ndarray,
                  wheel_edges_ns: np.ndarray, ecs: Mapping[str, np.ndarray],
                  vehicle_file: Vehicle, truth: Mapping[str, np.ndarray] | None = None,
                  meta: Optional[Mapping[str, Any]] = None, force: bool = False,
                  option: str = 'OUT_DIR', command: str = 'generate') -> Path:
    """Write a raw pulse data set, whole or not at all (one chunk of :class:`DatasetWriter`).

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
    with DatasetWriter(out_dir, vehicle_file, truth is not None, force, option, command) as w:
        w.write(engine_edges_ns, wheel_edges_ns, ecs, truth)
        w.meta = meta
    return Path(out_dir)
