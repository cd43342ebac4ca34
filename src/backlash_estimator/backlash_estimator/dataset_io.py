"""Reading and validating a raw pulse data set (SPEC.md section 3).

A data set is a folder with

- ``engine_pulses.csv`` and ``wheel_pulses.csv``: column ``t`` (s), one row
  per tooth edge, strictly increasing;
- ``ecs.csv``: columns ``t`` (s, strictly increasing), ``torque_request``
  (Nm), ``engine_torque`` (Nm) and optionally ``engine_speed`` (rad/s);
- ``vehicle.yaml``: the vehicle parameter file (SPEC section 2); not needed
  when a ``vehicle_file`` is given, which then overrides it;
- optionally ``truth.csv``: ``t, theta_m, omega_m, theta_l, omega_l, T_m,
  theta_b, theta_d, alpha`` (SI units), ``t`` strictly increasing.

Conventions of this reader
--------------------------
- **Rows.** Error messages name the file (its path), the row and the column. Rows are
  counted two ways and both are given: the *data row* (1-based, the header
  is not counted, blank and comment lines are skipped and not counted) and
  the *file line* (1-based, as an editor shows it). Example:
  ``ecs.csv: data row 5 (file line 6), column 'engine_torque': 'abc' is not
  a number``.
- **Comments.** A line whose first non-blank character is ``#`` is a
  comment, anywhere in the file, also before the header (a logger's
  preamble); the header is the first line that is neither blank nor a
  comment. A ``#`` later in a line is not special (the cell is then not a
  number).
- **Delimiter.** Cells are separated by ``,`` and the decimal separator is
  a point. A header that holds more ``;``, tabs or ``|`` than commas (a
  spreadsheet export) is refused with that hint.
- **Unknown columns** are tolerated and ignored (a logger may write a
  counter or a status column); their names are kept in
  :attr:`Dataset.ignored_columns`. A column that is a near miss of an
  expected name (``Engine_Speed``, ``engine_sped``) is refused instead,
  because ignoring it would silently drop the data it was meant to carry.
  A column name that appears twice is refused.
- **Cells** must be finite decimal numbers; NaN, inf, empty cells and
  ragged rows are refused.
- **Ranges.** Every cell of a known column must lie in its plausible range
  (:data:`CELL_RANGES`): time stamps within [-1e10, 1e10] s, torques within
  [-5000, 5000] Nm, the ECS engine speed within [-100, 2000] rad/s, the
  truth's speeds, angles, theta_b and alpha likewise (a single ``1e300``
  would otherwise reach the estimators). The first cell outside (in file
  order) is named with its file, data row, file line, column and the range.
- **Times** are float64 seconds. Absolute times as large as a Unix epoch
  (1.7e9 s) keep only about 0.2 us of resolution in float64, below the
  2 us pulse-timer resolution but not by much.
- **Vehicle.** ``vehicle.yaml`` (or the ``vehicle_file`` given) is loaded
  for offline use (``load_vehicle(path, purpose='offline')``): the wheel
  radius and the torque limits, which a replay does not use, may be absent.

Parsing uses :func:`numpy.loadtxt` (about 10 ms per 100 000 rows; a file with
comment lines is first copied with them blanked); only when that fails is the
file scanned row by row to find the first bad cell.
:func:`load_dataset` checks everything before it returns, so a caller that
loads first and writes afterwards never presents a half-written result;
:func:`validate_dataset` runs the same checks and returns only a summary.
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Dict, Optional, Tuple

import numpy as np

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.vehicle import Vehicle, VehicleError, load_vehicle

from .table_io import CellRange, DatasetError, TableStream, _where, read_table  # noqa: F401

__all__ = ['Dataset', 'DatasetError', 'DatasetInfo', 'load_dataset', 'validate_dataset',
           'read_table', 'EDGE_FILES', 'ECS_FILE', 'TRUTH_FILE', 'VEHICLE_FILE',
           'ECS_REQUIRED', 'ECS_OPTIONAL', 'TRUTH_COLUMNS', 'CellRange', 'CELL_RANGES', 'TIME_RANGE']

ENGINE_FILE = 'engine_pulses.csv'
WHEEL_FILE = 'wheel_pulses.csv'
EDGE_FILES = (ENGINE_FILE, WHEEL_FILE)
ECS_FILE = 'ecs.csv'
TRUTH_FILE = 'truth.csv'
VEHICLE_FILE = 'vehicle.yaml'
ECS_REQUIRED = ('t', 'torque_request', 'engine_torque')
ECS_OPTIONAL = ('engine_speed',)


@dataclasses.dataclass
class Dataset:
    """A validated raw pulse data set (SPEC section 3).

    Attributes
    ----------
    folder : Path
        The data-set folder.
    name : str
        Name of the folder.
    engine_t, wheel_t : ndarray of float64
        Edge time stamps of the engine and wheel sensors (s), strictly
        increasing.
    ecs : dict of ndarray
        ``t`` (s, ECS clock), ``torque_request`` (Nm), ``engine_torque``
        (Nm), ``engine_speed`` (rad/s; all NaN when the file has no such
        column, see :attr:`has_engine_speed`).
    vehicle : Vehicle
        From ``vehicle.yaml`` or from the ``vehicle_file`` given to
        :func:`load_dataset`; its ``alpha`` is only an initial guess.
    truth : dict of ndarray or None
        Columns of ``truth.csv`` (SI units) when the file exists.
    has_engine_speed : bool
        Whether ``ecs.csv`` has an ``engine_speed`` column.
    vehicle_path : Path
        File the vehicle was read from.
    ignored_columns : dict of str to tuple of str
        Unknown columns that were ignored, by file name.
    """

    folder: Path
    name: str
    engine_t: np.ndarray
    wheel_t: np.ndarray
    ecs: Dict[str, np.ndarray]
    vehicle: Vehicle
    truth: Optional[Dict[str, np.ndarray]]
    has_engine_speed: bool
    vehicle_path: Path
    ignored_columns: Dict[str, Tuple[str, ...]] = dataclasses.field(default_factory=dict)

    @property
    def has_truth(self) -> bool:
        """Whether the data set carries ``truth.csv``."""
        return self.truth is not None

    def info(self) -> 'DatasetInfo':
        """Summary of the data set (counts and time spans)."""
        return DatasetInfo(
            name=self.name, folder=self.folder, engine_edges=len(self.engine_t),
            wheel_edges=len(self.wheel_t), ecs_samples=len(self.ecs['t']),
            truth_samples=None if self.truth is None else len(self.truth['t']),
            has_engine_speed=self.has_engine_speed,
            engine_span=_span(self.engine_t), wheel_span=_span(self.wheel_t),
            ecs_span=_span(self.ecs['t']), vehicle_path=self.vehicle_path,
            ignored_columns=dict(self.ignored_columns))


@dataclasses.dataclass(frozen=True)
class DatasetInfo:
    """Summary of a validated data set.

    Attributes
    ----------
    name : str
        Folder name.
    folder : Path
        Folder.
    engine_edges, wheel_edges, ecs_samples : int
        Row counts.
    truth_samples : int or None
        Rows of ``truth.csv``, None without it.
    has_engine_speed : bool
        ``ecs.csv`` has an ``engine_speed`` column.
    engine_span, wheel_span, ecs_span : tuple of float
        First and last time stamp of each file (s).
    vehicle_path : Path
        Vehicle file used.
    ignored_columns : dict of str to tuple of str
        Unknown columns ignored, by file name.
    """

    name: str
    folder: Path
    engine_edges: int
    wheel_edges: int
    ecs_samples: int
    truth_samples: Optional[int]
    has_engine_speed: bool
    engine_span: Tuple[float, float]
    wheel_span: Tuple[float, float]
    ecs_span: Tuple[float, float]
    vehicle_path: Path
    ignored_columns: Dict[str, Tuple[str, ...]]

    def __str__(self) -> str:
        truth = 'no truth' if self.truth_samples is None else f'{self.truth_samples} truth rows'
        speed = '' if self.has_engine_speed else ' (no engine_speed)'
        return (f'{self.name}: {self.engine_edges} engine edges, {self.wheel_edges} wheel '
                f'edges over {self.engine_span[0]:.3f}..{self.engine_span[1]:.3f} s, '
                f'{self.ecs_samples} ECS samples{speed}, {truth}')


def _span(t: np.ndarray) -> Tuple[float, float]:
    return (float(t[0]), float(t[-1]))


#: time stamps: |t| <= 1e10 s (a Unix epoch is 1.7e9 s; beyond 1e10 s float64 keeps
#: under 2 us of resolution, the pulse-timer's)
TIME_RANGE = CellRange(-1e10, 1e10, 's', 'time stamp')
#: 5000 Nm: above every passenger car's and light truck's engine (25x the reference car's
#: T_m_max), and 10x the reference car's lowest request
_TORQUE = 5000.0
#: plausible ranges of the data cells, by file and column (checked after parsing)
CELL_RANGES: Dict[str, Dict[str, CellRange]] = {
    ENGINE_FILE: {'t': TIME_RANGE},
    WHEEL_FILE: {'t': TIME_RANGE},
    ECS_FILE: {
        't': TIME_RANGE,
        'torque_request': CellRange(-_TORQUE, _TORQUE, 'Nm', 'torque request u'),
        'engine_torque': CellRange(-_TORQUE, _TORQUE, 'Nm', 'calculated delivered engine torque'),
        # 2000 rad/s = 19 000 rpm; a little negative for an engine rocking back when stalled
        'engine_speed': CellRange(-100.0, 2000.0, 'rad/s', 'engine speed'),
    },
    TRUTH_FILE: {
        't': TIME_RANGE,
        # cumulative angles: 1e9 rad is 5 days at 2000 rad/s
        'theta_m': CellRange(-1e9, 1e9, 'rad', 'engine angle'),
        'omega_m': CellRange(-2000.0, 2000.0, 'rad/s', 'engine speed'),
        'theta_l': CellRange(-1e9, 1e9, 'rad', 'wheel angle'),
        # 500 rad/s: 165 m/s on the reference car's wheels
        'omega_l': CellRange(-500.0, 500.0, 'rad/s', 'wheel speed'),
        'T_m': CellRange(-_TORQUE, _TORQUE, 'Nm', 'delivered engine torque'),
        # the vehicle file's range of alpha is [0, 0.5] rad
        'theta_b': CellRange(-0.5, 0.5, 'rad', 'backlash position (|theta_b| <= alpha)'),
        'theta_d': CellRange(-10.0, 10.0, 'rad', 'shaft twist plus backlash, load side'),
        'alpha': CellRange(0.0, 0.5, 'rad', 'half the backlash gap'),
    },
}


# ----------------------------------------------------------------- the data set
def _folder(folder: str | os.PathLike) -> Path:
    path = Path(folder)
    if not path.exists():
        raise DatasetError(f'{path}: missing data-set folder')
    if not path.is_dir():
        raise DatasetError(f'{path}: not a folder (a data set is a folder with '
                           f'{", ".join(EDGE_FILES + (ECS_FILE, VEHICLE_FILE))})')
    return path


def _vehicle(folder: Path, vehicle_file: Optional[str | os.PathLike]) -> Tuple[Vehicle, Path]:
    path = Path(vehicle_file) if vehicle_file is not None else folder / VEHICLE_FILE
    if not path.is_file():
        where = 'vehicle file' if vehicle_file is not None else VEHICLE_FILE
        raise DatasetError(f'{path}: missing {where}')
    try:
        # a replay needs no torque limits nor wheel radius: filled in from the reference car
        return load_vehicle(path, purpose='offline'), path
    except VehicleError as exc:  # names the file and key
        raise DatasetError(str(exc)) from exc


def table_stream(path: Path, kind: str) -> TableStream:
    """The checked block reader of one data-set file: ``kind`` 'edges', 'ecs' or 'truth'."""
    if kind == 'edges':
        return TableStream(path, ('t',), ranges=CELL_RANGES.get(path.name, {'t': TIME_RANGE}), increasing='t')
    if kind == 'ecs':
        return TableStream(path, ECS_REQUIRED, ECS_OPTIONAL, ranges=CELL_RANGES[ECS_FILE], increasing='t')
    return TableStream(path, TRUTH_COLUMNS, ranges=CELL_RANGES[TRUTH_FILE], increasing='t')


def _whole(stream: TableStream) -> Dict[str, np.ndarray]:
    parts = list(stream.blocks())
    return {n: np.concatenate([p[n] for p in parts]) if len(parts) > 1 else parts[0][n] for n in stream.wanted}


def _edges(path: Path) -> Tuple[np.ndarray, Tuple[str, ...]]:
    stream = table_stream(path, 'edges')
    return _whole(stream)['t'], stream.ignored


def _ecs(path: Path) -> Tuple[Dict[str, np.ndarray], bool, Tuple[str, ...]]:
    stream = table_stream(path, 'ecs')
    cols = _whole(stream)
    has_speed = 'engine_speed' in cols
    if not has_speed:
        cols['engine_speed'] = np.full(len(cols['t']), np.nan)
    return {c: cols[c] for c in ECS_COLUMNS}, has_speed, stream.ignored


def _truth(path: Path) -> Tuple[Optional[Dict[str, np.ndarray]], Tuple[str, ...]]:
    if not path.exists():
        return None, ()
    stream = table_stream(path, 'truth')
    cols = _whole(stream)
    return {c: cols[c] for c in TRUTH_COLUMNS}, stream.ignored


def load_dataset(folder: str | os.PathLike,
                 vehicle_file: Optional[str | os.PathLike] = None) -> Dataset:
    """Read and validate a raw pulse data set (SPEC section 3).

    Every file is read and checked before anything is returned; on the first
    problem a :class:`DatasetError` is raised and nothing is returned.

    Parameters
    ----------
    folder : path-like
        The data-set folder.
    vehicle_file : path-like, optional
        Vehicle parameter file to use instead of the folder's
        ``vehicle.yaml`` (which then need not exist).

    Returns
    -------
    Dataset
        Edge stamps (s), ECS log, vehicle and optional truth.

    Raises
    ------
    DatasetError
        Missing folder or file (``truth.csv`` and the ECS ``engine_speed``
        column are optional), missing column, bad cell, non-finite value,
        times not strictly increasing, empty file, invalid vehicle file. The
        message names the file, row and column.
    """
    path = _folder(folder)
    vehicle, vehicle_path = _vehicle(path, vehicle_file)
    ignored: Dict[str, Tuple[str, ...]] = {}
    engine_t, ignored[ENGINE_FILE] = _edges(path / ENGINE_FILE)
    wheel_t, ignored[WHEEL_FILE] = _edges(path / WHEEL_FILE)
    ecs, has_speed, ignored[ECS_FILE] = _ecs(path / ECS_FILE)
    truth, ignored[TRUTH_FILE] = _truth(path / TRUTH_FILE)
    return Dataset(folder=path, name=path.resolve().name, engine_t=engine_t, wheel_t=wheel_t,
                   ecs=ecs, vehicle=vehicle, truth=truth, has_engine_speed=has_speed,
                   vehicle_path=vehicle_path,
                   ignored_columns={k: v for k, v in ignored.items() if v})


def validate_dataset(folder: str | os.PathLike,
                     vehicle_file: Optional[str | os.PathLike] = None) -> DatasetInfo:
    """Check a data set without keeping its arrays.

    Runs exactly the checks of :func:`load_dataset`, so a tool can refuse a
    bad data set before it creates any output.

    Parameters
    ----------
    folder : path-like
        The data-set folder.
    vehicle_file : path-like, optional
        Vehicle file overriding the folder's ``vehicle.yaml``.

    Returns
    -------
    DatasetInfo
        Counts and time spans; ``str()`` of it is a one-line summary.

    Raises
    ------
    DatasetError
        As :func:`load_dataset`.
    """
    return load_dataset(folder, vehicle_file).info()
