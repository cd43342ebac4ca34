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
import difflib
import io
import os
import re
import warnings
from pathlib import Path
from typing import Dict, Iterator, Optional, Sequence, Tuple

import numpy as np

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.vehicle import Vehicle, VehicleError, load_vehicle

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


#: a line the reader skips: blank, or a comment (first non-blank character '#')
_SKIPPED_LINE = re.compile(r'^[ \t\f\v]*(?:#[^\n]*)?$', re.M)


#: what counts as blank (ASCII only, as numpy.loadtxt and _SKIPPED_LINE see it)
_BLANK = ' \t\f\v\r'


def _skipped(line: str) -> bool:
    """Whether a line is blank or a comment (its first non-blank character is '#')."""
    stripped = line.strip(_BLANK)
    return not stripped or stripped.startswith('#')


def _header_line(text: str) -> Tuple[int, str]:
    """(file line, text) of the header: the first line that is neither blank nor a comment.

    (0, '') when there is none.
    """
    for line_no, line in enumerate(text.split('\n'), start=1):
        if not _skipped(line):
            return line_no, line
    return 0, ''


def _data_lines(text: str) -> Iterator[Tuple[int, int, str]]:
    """Yield (data row, file line, text) of the data lines: after the header, not blank or comment.

    ``text`` as :func:`_read_text` returns it (line ends translated to '\n').
    """
    row = 0
    header_seen = False
    for line_no, line in enumerate(text.split('\n'), start=1):
        if _skipped(line):
            continue
        if not header_seen:
            header_seen = True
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
    """The file's text (BOM dropped, line ends translated to '\n'); DatasetError if unreadable."""
    try:
        return path.read_text(encoding='utf-8-sig')
    except UnicodeDecodeError as exc:
        raise DatasetError(f'{_where(path)}: not a UTF-8 text file ({exc.reason} at byte '
                           f'{exc.start})') from None
    except OSError as exc:
        raise DatasetError(f'{_where(path)}: cannot read ({exc.strerror or exc})') from None


#: delimiters people use instead of ',' (spreadsheet exports), for the hint
_OTHER_DELIMITERS = ((';', "';'"), ('\t', 'a tab'), ('|', "'|'"))


def _parse_header(path: Path, text: str, required: Sequence[str],
                  optional: Sequence[str]) -> Tuple[list, int]:
    """Column names and file line of the header (comment and blank lines before it skipped)."""
    line_no, first = _header_line(text)
    if not line_no:
        raise DatasetError(f'{_where(path, line=1)}: no header (expected a header line with '
                           f'the columns {", ".join(required)}; the file is empty or holds only '
                           'blank and comment lines)')
    first = first.rstrip('\r')
    for delim, name in _OTHER_DELIMITERS:
        if first.count(delim) > first.count(','):
            raise DatasetError(f'{_where(path, line=line_no)}: the file seems to use {name} as '
                               f'delimiter (header {first.strip()!r}); the data-set format is '
                               'comma-separated, with a point as decimal separator')
    names = [c.strip() for c in first.split(',')]
    for k, name in enumerate(names, start=1):
        if not name:
            raise DatasetError(f'{_where(path, line=line_no)}: header cell {k} is empty '
                               f'(header {first.strip()!r})')
    seen = set()
    for name in names:
        if name in seen:
            raise DatasetError(f'{_where(path, line=line_no, column=name)}: column appears twice '
                               'in the header')
        seen.add(name)
    known = tuple(required) + tuple(optional)
    for name in names:
        if name in known:
            continue
        near = [k for k in known if k.lower() == name.lower()] or \
            difflib.get_close_matches(name, known, n=1, cutoff=0.9)
        if near and near[0] not in names:
            raise DatasetError(f'{_where(path, line=line_no, column=name)}: unknown column; did you '
                               f'mean {near[0]!r}? (expected {", ".join(known)})')
    missing = [c for c in required if c not in names]
    if missing:
        hint = ''
        if all(_is_number(n) for n in names):
            hint = '; the first line holds numbers: is the header line with the column names missing?'
        raise DatasetError(f'{_where(path, line=line_no, column=missing[0])}: missing column '
                           f'(header {first.strip()!r}, required {", ".join(required)}){hint}')
    return names, line_no


def _is_number(cell: str) -> bool:
    """Whether a cell is a decimal number as numpy.loadtxt reads it."""
    if '_' in cell or not cell.isascii():  # float() accepts '1_000' and Unicode digits, loadtxt not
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
            hint = ''
            if len(cells) == 1 and any(d in line for d, _ in _OTHER_DELIMITERS):
                hint = '; the data-set format is comma-separated'
            elif len(cells) > ncol and '.' not in line and re.fullmatch(r'[-+0-9eE ,]+', line.strip()):
                hint = ('; a decimal comma? the data-set format uses a point as decimal separator '
                        'and commas between cells')
            return DatasetError(f'{_where(path, row, line_no)}: {len(cells)} cells, the header '
                                f'has {ncol} ({", ".join(names)}){hint}')
        for name, cell in zip(names, cells):
            value = cell.strip(_BLANK)
            if not value:
                return DatasetError(f'{_where(path, row, line_no, name)}: empty cell')
            if not _is_number(value):
                shown = repr(value) if len(value) <= 40 else repr(value[:37]) + '...'
                return DatasetError(f'{_where(path, row, line_no, name)}: {shown} is not a '
                                    'number')
    return DatasetError(f'{_where(path)}: cannot parse ({reason})')


def _loadtxt(source, skiprows: int) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # "input contained no data": checked by the caller
        return np.loadtxt(source, delimiter=',', skiprows=skiprows, ndmin=2, comments=None,
                          dtype=np.float64, encoding='utf-8-sig')


def read_table(path: str | os.PathLike, required: Sequence[str],
               optional: Sequence[str] = ()) -> Tuple[Dict[str, np.ndarray], Tuple[str, ...]]:
    """Read a numeric CSV file with a header line.

    Blank lines and comment lines (first non-blank character ``#``) are
    skipped anywhere, also before the header; they count as file lines, not
    as data rows.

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
        column, a near miss of an expected column name, another delimiter
        than ',', ragged row, empty or non-numeric cell, NaN or infinity;
        the message names the file, the row (data row and file line) and
        the column.
    """
    path = Path(path)
    if not path.is_file():
        what = 'is not a file' if path.exists() else 'missing file'
        raise DatasetError(f'{_where(path)}: {what}')
    text = _read_text(path)
    names, header_line = _parse_header(path, text, required, optional)
    # fast path: numpy parses the file itself; comment lines (rare) are blanked first
    # (keeping the line count), as are whitespace-only lines, which loadtxt refuses
    cleaned = '#' in text
    try:
        data = _loadtxt(io.StringIO(_SKIPPED_LINE.sub('', text)) if cleaned else path, header_line)
    except ValueError as exc:
        data, reason = None, str(exc)
        if not cleaned:
            try:
                data = _loadtxt(io.StringIO(_SKIPPED_LINE.sub('', text)), header_line)
            except ValueError as exc2:
                reason = str(exc2)
        if data is None:
            raise _scan_for_bad_cell(path, text, names, reason) from None
    if data.size == 0:
        raise DatasetError(f'{_where(path)}: no data rows after the header')
    if data.shape[1] != len(names):
        raise _scan_for_bad_cell(path, text, names,
                                 f'{data.shape[1]} cells per row, the header has {len(names)}')
    bad = ~np.isfinite(data)
    if bad.any():
        r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
        row = int(r) + 1
        line = _line_of_row(text, row)
        raise DatasetError(f'{_where(path, row, line, names[c])}: {float(data[r, c])!r} is '
                           'not finite')
    wanted = [n for n in names if n in tuple(required) + tuple(optional)]
    columns = {n: np.ascontiguousarray(data[:, names.index(n)]) for n in wanted}
    ignored = tuple(n for n in names if n not in wanted)
    return columns, ignored


@dataclasses.dataclass(frozen=True)
class CellRange:
    """Plausible range of the cells of one column (closed interval).

    Attributes
    ----------
    lo, hi : float
        Bounds, in ``unit``.
    unit : str
        SI unit.
    meaning : str
        What the column holds (for the message).
    """

    lo: float
    hi: float
    unit: str
    meaning: str

    def text(self) -> str:
        """``[lo, hi] unit``."""
        return f'[{_short(self.lo)}, {_short(self.hi)}] {self.unit}'


def _short(x: float) -> str:
    """Short form of a number: 0.5, 5000, 1e10."""
    return f'{x:g}'.replace('e+0', 'e').replace('e+', 'e').replace('e-0', 'e-')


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


def _check_ranges(path: Path, cols: Dict[str, np.ndarray], ranges: Dict[str, CellRange]) -> None:
    """Refuse the first cell (in file order) outside its column's plausible range."""
    first = None  # (row index, column)
    for name, rng in ranges.items():
        x = cols.get(name)
        if x is None:
            continue
        bad = np.flatnonzero((x < rng.lo) | (x > rng.hi))
        if len(bad) and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    if first is None:
        return
    k, name = first
    rng = ranges[name]
    row = k + 1
    line = _line_of_row(_read_text(path), row)
    hint = ''
    if rng.unit == 'rad/s':
        hint = ' (a speed in rpm? the data-set format is rad/s: rpm x 2 pi / 60)'
    elif name == 't' and float(cols[name][k]) > rng.hi:
        hint = ' (stamps in microseconds or nanoseconds? the data-set format is seconds)'
    raise DatasetError(f'{_where(path, row, line, name)}: {float(cols[name][k]):g} {rng.unit} is '
                       f'outside the plausible range {rng.text()} of the {rng.meaning}{hint}')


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
        # a replay needs no torque limits nor wheel radius: filled in from the reference car
        return load_vehicle(path, purpose='offline'), path
    except VehicleError as exc:  # names the file and key
        raise DatasetError(str(exc)) from exc


def _edges(path: Path) -> Tuple[np.ndarray, Tuple[str, ...]]:
    cols, ignored = read_table(path, ('t',))
    _check_ranges(path, cols, CELL_RANGES.get(path.name, {'t': TIME_RANGE}))
    _check_increasing(path, cols['t'])
    return cols['t'], ignored


def _ecs(path: Path) -> Tuple[Dict[str, np.ndarray], bool, Tuple[str, ...]]:
    cols, ignored = read_table(path, ECS_REQUIRED, ECS_OPTIONAL)
    _check_ranges(path, cols, CELL_RANGES[ECS_FILE])
    _check_increasing(path, cols['t'])
    has_speed = 'engine_speed' in cols
    if not has_speed:
        cols['engine_speed'] = np.full(len(cols['t']), np.nan)
    return {c: cols[c] for c in ECS_COLUMNS}, has_speed, ignored


def _truth(path: Path) -> Tuple[Optional[Dict[str, np.ndarray]], Tuple[str, ...]]:
    if not path.exists():
        return None, ()
    cols, ignored = read_table(path, TRUTH_COLUMNS)
    _check_ranges(path, cols, CELL_RANGES[TRUTH_FILE])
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
