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
  is not counted, blank lines are skipped and not counted) and the *file
  line* (1-based, as an editor shows it; the header is line 1). Example:
  ``ecs.csv: data row 5 (file line 6), column 'engine_torque': 'abc' is not
  a number``.
- **Unknown columns** are tolerated and ignored (a logger may write a
  counter or a status column); their names are kept in
  :attr:`Dataset.ignored_columns`. A column that is a near miss of an
  expected name (``Engine_Speed``, ``engine_sped``) is refused instead,
  because ignoring it would silently drop the data it was meant to carry.
  A column name that appears twice is refused.
- **Cells** must be finite decimal numbers; NaN, inf, empty cells and
  ragged rows are refused. There are no comment lines.
- **Times** are float64 seconds. Absolute times as large as a Unix epoch
  (1.7e9 s) keep only about 0.2 us of resolution in float64, below the
  2 us pulse-timer resolution but not by much.

Parsing uses :func:`numpy.loadtxt` (about 10 ms per 100 000 rows); only when
that fails is the file scanned row by row to find the first bad cell.
:func:`load_dataset` checks everything before it returns, so a caller that
loads first and writes afterwards never presents a half-written result;
:func:`validate_dataset` runs the same checks and returns only a summary.
"""
from __future__ import annotations

import dataclasses
import difflib
import os
import warnings
from pathlib import Path
from typing import Dict, Iterator, Optional, Sequence, Tuple

import numpy as np

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.vehicle import Vehicle, VehicleError, load_vehicle

__all__ = ['Dataset', 'DatasetError', 'DatasetInfo', 'load_dataset', 'validate_dataset',
           'read_table', 'EDGE_FILES', 'ECS_FILE', 'TRUTH_FILE', 'VEHICLE_FILE',
           'ECS_REQUIRED', 'ECS_OPTIONAL', 'TRUTH_COLUMNS']

ENGINE_FILE = 'engine_pulses.csv'
WHEEL_FILE = 'wheel_pulses.csv'
EDGE_FILES = (ENGINE_FILE, WHEEL_FILE)
ECS_FILE = 'ecs.csv'
TRUTH_FILE = 'truth.csv'
VEHICLE_FILE = 'vehicle.yaml'
ECS_REQUIRED = ('t', 'torque_request', 'engine_torque')
ECS_OPTIONAL = ('engine_speed',)


class DatasetError(ValueError):
    """A data set is missing or invalid.

    The message names the file and, where it applies, the row (data row and
    file line) and the column.
    """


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


# ----------------------------------------------------------------- generic CSV table
def _where(path: Path, row: Optional[int] = None, line: Optional[int] = None,
           column: Optional[str] = None) -> str:
    """'path: data row R (file line L), column 'c'' prefix of a message."""
    text = str(path)
    if row is not None:
        text += f': data row {row}' + (f' (file line {line})' if line is not None else '')
    elif line is not None:
        text += f': file line {line}'
    if column is not None:
        text += f', column {column!r}' if (row is not None or line is not None) \
            else f': column {column!r}'
    return text


def _data_lines(text: str) -> Iterator[Tuple[int, int, str]]:
    """Yield (data row, file line, text) of the non-blank lines after the header."""
    row = 0
    for line_no, line in enumerate(text.splitlines(), start=1):
        if line_no == 1 or not line.strip():
            continue
        row += 1
        yield row, line_no, line


def _line_of_row(text: str, row: int) -> Optional[int]:
    """File line (1-based) of a data row (1-based)."""
    for r, line_no, _ in _data_lines(text):
        if r == row:
            return line_no
    return None


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as exc:
        raise DatasetError(f'{_where(path)}: not a UTF-8 text file ({exc.reason} at byte '
                           f'{exc.start})') from exc
    except OSError as exc:
        raise DatasetError(f'{_where(path)}: cannot read ({exc.strerror or exc})') from exc


def _first_line(path: Path) -> str:
    try:
        with open(path, encoding='utf-8-sig', newline='') as stream:
            return stream.readline()
    except UnicodeDecodeError as exc:
        raise DatasetError(f'{_where(path)}: not a UTF-8 text file ({exc.reason} at byte '
                           f'{exc.start})') from exc
    except OSError as exc:
        raise DatasetError(f'{_where(path)}: cannot read ({exc.strerror or exc})') from exc


def _parse_header(path: Path, required: Sequence[str], optional: Sequence[str]) -> list:
    first = _first_line(path).rstrip('\r\n')
    if not first.strip():
        raise DatasetError(f'{_where(path, line=1)}: no header (expected a header line with '
                           f'the columns {", ".join(required)}; the file is empty or starts '
                           'with a blank line)')
    names = [c.strip() for c in first.split(',')]
    for k, name in enumerate(names, start=1):
        if not name:
            raise DatasetError(f'{_where(path, line=1)}: header cell {k} is empty '
                               f'(header {first.strip()!r})')
    seen = set()
    for name in names:
        if name in seen:
            raise DatasetError(f'{_where(path, line=1, column=name)}: column appears twice '
                               'in the header')
        seen.add(name)
    known = tuple(required) + tuple(optional)
    for name in names:
        if name in known:
            continue
        near = [k for k in known if k.lower() == name.lower()] or \
            difflib.get_close_matches(name, known, n=1, cutoff=0.9)
        if near and near[0] not in names:
            raise DatasetError(f'{_where(path, line=1, column=name)}: unknown column; did you '
                               f'mean {near[0]!r}? (expected {", ".join(known)})')
    missing = [c for c in required if c not in names]
    if missing:
        raise DatasetError(f'{_where(path, line=1, column=missing[0])}: missing column '
                           f'(header {first.strip()!r}, required {", ".join(required)})')
    return names


def _is_number(cell: str) -> bool:
    """Whether a cell is a decimal number as numpy.loadtxt reads it."""
    if '_' in cell:  # float() accepts '1_000', loadtxt does not
        return False
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _scan_for_bad_cell(path: Path, text: str, names: Sequence[str], reason: str) -> DatasetError:
    """Row-by-row scan after a failed fast parse: error naming the first bad cell."""
    ncol = len(names)
    for row, line_no, line in _data_lines(text):
        cells = line.split(',')
        if len(cells) != ncol:
            return DatasetError(f'{_where(path, row, line_no)}: {len(cells)} cells, the header '
                                f'has {ncol} ({", ".join(names)})')
        for name, cell in zip(names, cells):
            value = cell.strip()
            if not value:
                return DatasetError(f'{_where(path, row, line_no, name)}: empty cell')
            if not _is_number(value):
                return DatasetError(f'{_where(path, row, line_no, name)}: {value!r} is not a '
                                    'number')
    return DatasetError(f'{_where(path)}: cannot parse ({reason})')


def read_table(path: str | os.PathLike, required: Sequence[str],
               optional: Sequence[str] = ()) -> Tuple[Dict[str, np.ndarray], Tuple[str, ...]]:
    """Read a numeric CSV file with a header line.

    Parameters
    ----------
    path : path-like
        The CSV file.
    required : sequence of str
        Columns that must be present.
    optional : sequence of str
        Columns that may be present.

    Returns
    -------
    columns : dict of ndarray
        The required and present optional columns (float64, contiguous).
    ignored : tuple of str
        Names of the unknown columns that were ignored.

    Raises
    ------
    DatasetError
        Missing file, empty file or no data rows, missing or duplicated
        column, a near miss of an expected column name, ragged row, empty or
        non-numeric cell, NaN or infinity; the message names the file, the
        row (data row and file line) and the column.
    """
    path = Path(path)
    if not path.is_file():
        what = 'is not a file' if path.exists() else 'missing file'
        raise DatasetError(f'{_where(path)}: {what}')
    names = _parse_header(path, required, optional)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')  # "input contained no data": checked below
            data = np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2, comments=None,
                              dtype=np.float64, encoding='utf-8-sig')
    except ValueError as exc:
        raise _scan_for_bad_cell(path, _read_text(path), names, str(exc)) from None
    if data.size == 0:
        raise DatasetError(f'{_where(path)}: no data rows after the header')
    if data.shape[1] != len(names):
        raise _scan_for_bad_cell(path, _read_text(path), names,
                                 f'{data.shape[1]} cells per row, the header has {len(names)}')
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
        row = int(r) + 1
        line = _line_of_row(_read_text(path), row)
        raise DatasetError(f'{_where(path, row, line, names[c])}: {float(data[r, c])!r} is '
                           'not finite')
    wanted = [n for n in names if n in tuple(required) + tuple(optional)]
    columns = {n: np.ascontiguousarray(data[:, names.index(n)]) for n in wanted}
    ignored = tuple(n for n in names if n not in wanted)
    return columns, ignored


def _check_increasing(path: Path, t: np.ndarray, column: str = 't') -> None:
    """Refuse times that are not strictly increasing (first offending row)."""
    d = np.diff(t)
    bad = np.flatnonzero(~(d > 0))
    if not len(bad):
        return
    k = int(bad[0]) + 1          # 0-based index of the offending (later) row
    row = k + 1
    line = _line_of_row(_read_text(path), row)
    prev, cur = float(t[k - 1]), float(t[k])
    if cur == prev:
        what = f'duplicate time {cur!r} s (same as data row {row - 1})'
    else:
        what = f'time {cur!r} s is before the previous row\'s {prev!r} s'
    raise DatasetError(f'{_where(path, row, line, column)}: {what}; times must strictly '
                       'increase')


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
        return load_vehicle(path), path
    except VehicleError as exc:  # names the file and key
        raise DatasetError(str(exc)) from exc


def _edges(path: Path) -> Tuple[np.ndarray, Tuple[str, ...]]:
    cols, ignored = read_table(path, ('t',))
    _check_increasing(path, cols['t'])
    return cols['t'], ignored


def _ecs(path: Path) -> Tuple[Dict[str, np.ndarray], bool, Tuple[str, ...]]:
    cols, ignored = read_table(path, ECS_REQUIRED, ECS_OPTIONAL)
    _check_increasing(path, cols['t'])
    has_speed = 'engine_speed' in cols
    if not has_speed:
        cols['engine_speed'] = np.full(len(cols['t']), np.nan)
    return {c: cols[c] for c in ECS_COLUMNS}, has_speed, ignored


def _truth(path: Path) -> Tuple[Optional[Dict[str, np.ndarray]], Tuple[str, ...]]:
    if not path.exists():
        return None, ()
    cols, ignored = read_table(path, TRUTH_COLUMNS)
    _check_increasing(path, cols['t'])
    return {c: cols[c] for c in TRUTH_COLUMNS}, ignored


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
