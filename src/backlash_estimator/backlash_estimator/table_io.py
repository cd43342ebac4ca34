"""Numeric CSV tables with a header, read block by block: every check, the bad cell named.

The reading rules of the data-set format (SPEC section 3; the conventions are
listed in :mod:`.dataset_io`): comment and blank lines skipped anywhere, a
header line, comma-separated finite decimal numbers, unknown columns ignored
and near misses refused, each known column within its plausible range
(:class:`CellRange`), time columns strictly increasing. An error names the
file, the data row, the file line and the column.

:class:`TableStream` reads a file :data:`BLOCK_LINES` lines at a time and runs
every check on each block (the increase across block borders too), so a file
of any length is checked and read in bounded memory: a one-hour drive's
``engine_pulses.csv`` has 8 million rows, its ``truth.csv`` 330 MB of text.
:func:`read_table` is the whole file at once (the blocks joined). A file with
several problems in different blocks is refused for the first block's.
"""
from __future__ import annotations

import dataclasses
import difflib
import itertools
import os
import re
import warnings
from pathlib import Path
from typing import Dict, Iterator, Optional, Sequence, Tuple

import numpy as np

__all__ = ['DatasetError', 'CellRange', 'TableStream', 'read_table', 'BLOCK_LINES']

#: file lines parsed at a time (about 1 MB of text of an edge file, 6 MB of a truth file)
BLOCK_LINES = 65_536


class DatasetError(ValueError):
    """A data set is missing or invalid.

    The message names the file and, where it applies, the row (data row and
    file line) and the column.
    """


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


def _data_lines(text: str, row0: int = 0, line0: int = 0,
                header_seen: bool = False) -> Iterator[Tuple[int, int, str]]:
    """Yield (data row, file line, text) of the data lines: after the header, not blank or comment.

    ``text`` as :func:`_read_text` returns it (line ends translated to '\n'): the whole file, or a
    block of it after file line ``line0`` and data row ``row0`` (``header_seen``: the header is before).
    """
    row = row0
    for line_no, line in enumerate(text.split('\n'), start=line0 + 1):
        if _skipped(line):
            continue
        if not header_seen:
            header_seen = True
            continue
        row += 1
        yield row, line_no, line


def _line_of_row(text: str, row: int, row0: int = 0, line0: int = 0,
                 header_seen: bool = False) -> Optional[int]:
    """File line (1-based) of a data row (1-based); a block's offsets as :func:`_data_lines`."""
    for r, line_no, _ in _data_lines(text, row0, line0, header_seen):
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


def _scan_for_bad_cell(path: Path, text: str, names: Sequence[str], reason: str, row0: int = 0,
                       line0: int = 0, header_seen: bool = False) -> DatasetError:
    """Row-by-row scan after a failed fast parse: error naming the first bad cell (offsets of a block
    as :func:`_data_lines`)."""
    ncol = len(names)
    for row, line_no, line in _data_lines(text, row0, line0, header_seen):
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




class TableStream:
    """A CSV table read and checked :data:`BLOCK_LINES` lines at a time.

    Opening reads the header (:attr:`names`, :attr:`ignored`); :meth:`blocks` yields the wanted
    columns of each block as float64 arrays after the block passed every check.

    Parameters
    ----------
    path : path-like
        The CSV file.
    required, optional : sequence of str
        Columns that must / may be present.
    ranges : dict of str to CellRange, optional
        Plausible range per column: the first cell outside (in file order) is refused.
    increasing : str, optional
        A column whose values must strictly increase (across blocks too).
    block_lines : int, optional
        File lines per block (default :data:`BLOCK_LINES`).

    Raises
    ------
    DatasetError
        As :func:`read_table`, and for the ranges and the increase.
    """

    def __init__(self, path: str | os.PathLike, required: Sequence[str], optional: Sequence[str] = (), *,
                 ranges: Optional[Dict[str, 'CellRange']] = None, increasing: Optional[str] = None,
                 block_lines: Optional[int] = None):
        self.path = Path(path)
        self.required, self.optional = tuple(required), tuple(optional)
        self.ranges = dict(ranges or {})
        self.increasing = increasing
        self.block_lines = int(block_lines or BLOCK_LINES)
        if not self.path.is_file():
            what = 'is not a file' if self.path.exists() else 'missing file'
            raise DatasetError(f'{_where(self.path)}: {what}')
        pre = []
        with self._open() as f:
            for line in self._lines(f):
                pre.append(line)
                if not _skipped(line.rstrip('\n')):
                    break
        self.names, self.header_line = _parse_header(self.path, ''.join(pre), self.required, self.optional)
        self.wanted = [n for n in self.names if n in self.required + self.optional]
        self.ignored = tuple(n for n in self.names if n not in self.wanted)
        self.rows = 0           # data rows read so far

    def _open(self):
        try:
            return open(self.path, encoding='utf-8-sig', newline=None)    # line ends as read_text
        except OSError as exc:
            raise DatasetError(f'{_where(self.path)}: cannot read ({exc.strerror or exc})') from None

    def _lines(self, f) -> Iterator[str]:
        line_no = 0
        try:
            for line_no, line in enumerate(f, start=1):
                yield line
        except UnicodeDecodeError as exc:
            raise DatasetError(f'{_where(self.path, line=line_no + 1)}: not a UTF-8 text file ({exc.reason})') \
                from None

    def blocks(self) -> Iterator[Dict[str, np.ndarray]]:
        """The wanted columns of each block (float64, contiguous), in file order, each block checked."""
        path, names = self.path, self.names
        row0, line0, prev = 0, self.header_line, None
        with self._open() as f:
            lines_iter = self._lines(f)
            for _ in range(self.header_line):
                next(lines_iter)
            while True:
                lines = list(itertools.islice(lines_iter, self.block_lines))
                if not lines:
                    break
                data = self._parse(lines, row0, line0)
                if data is not None and len(data):
                    cols = {n: np.ascontiguousarray(data[:, names.index(n)]) for n in self.wanted}
                    self._check(lines, data, cols, row0, line0, prev)
                    if self.increasing:
                        prev = float(cols[self.increasing][-1])
                    row0 += len(data)
                    self.rows = row0
                    yield cols
                line0 += len(lines)
        if row0 == 0:
            raise DatasetError(f'{_where(path)}: no data rows after the header')

    def _parse(self, lines: list, row0: int, line0: int) -> Optional[np.ndarray]:
        path, names = self.path, self.names
        # fast path: numpy parses the block's lines (no joined copy of them); comment lines (rare)
        # are blanked first (keeping the line count), as are whitespace-only lines, which loadtxt refuses
        cleaned = any('#' in line for line in lines)
        try:
            data = _loadtxt(_blanked(lines) if cleaned else lines, 0)
        except ValueError as exc:
            data, reason = None, str(exc)
            if not cleaned:
                try:
                    data = _loadtxt(_blanked(lines), 0)
                except ValueError as exc2:
                    reason = str(exc2)
            if data is None:
                raise _scan_for_bad_cell(path, ''.join(lines), names, reason, row0, line0, True) from None
        if data.size == 0:
            return None
        if data.shape[1] != len(names):
            raise _scan_for_bad_cell(path, ''.join(lines), names, f'{data.shape[1]} cells per row, the header '
                                     f'has {len(names)}', row0, line0, True)
        bad = ~np.isfinite(data)
        if bad.any():
            r, c = np.unravel_index(int(np.argmax(bad)), bad.shape)
            row = row0 + int(r) + 1
            line = _line_of_row(''.join(lines), row, row0, line0, True)
            raise DatasetError(f'{_where(path, row, line, names[c])}: {float(data[r, c])!r} is '
                               'not finite')
        return data

    def _check(self, lines: list, data: np.ndarray, cols: dict, row0: int, line0: int,
               prev: Optional[float]) -> None:
        """Ranges, then the increase (from the previous block's last value on)."""
        def line_of(row: int) -> Optional[int]:
            return _line_of_row(''.join(lines), row, row0, line0, True)
        if self.ranges:
            check_ranges(self.path, cols, self.ranges, line_of, row0)
        if self.increasing:
            check_increasing(self.path, cols[self.increasing], self.increasing, line_of, row0, prev)


def _blanked(lines: list) -> list:
    """The lines with the blank and comment ones emptied (the line count kept)."""
    return ['\n' if _skipped(line.rstrip('\n')) else line for line in lines]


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
    stream = TableStream(path, required, optional)
    parts = list(stream.blocks())
    cols = {n: np.concatenate([p[n] for p in parts]) if len(parts) > 1 else parts[0][n] for n in stream.wanted}
    return cols, stream.ignored


def check_ranges(path: Path, cols: Dict[str, np.ndarray], ranges: Dict[str, CellRange], line_of=None,
                 row0: int = 0) -> None:
    """Refuse the first cell (in file order) outside its column's plausible range.

    ``line_of(row)`` gives a data row's file line (default: counted in the file); ``row0`` the data
    rows before ``cols`` (a block of the file).
    """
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
    row = row0 + k + 1
    line = line_of(row) if line_of is not None else _line_of_row(_read_text(path), row)
    hint = ''
    if rng.unit == 'rad/s':
        hint = ' (a speed in rpm? the data-set format is rad/s: rpm x 2 pi / 60)'
    elif name == 't' and float(cols[name][k]) > rng.hi:
        hint = ' (stamps in microseconds or nanoseconds? the data-set format is seconds)'
    raise DatasetError(f'{_where(path, row, line, name)}: {float(cols[name][k]):g} {rng.unit} is '
                       f'outside the plausible range {rng.text()} of the {rng.meaning}{hint}')


def check_increasing(path: Path, t: np.ndarray, column: str = 't', line_of=None, row0: int = 0,
                     prev: Optional[float] = None) -> None:
    """Refuse times that are not strictly increasing (first offending row); ``prev``: the value of the
    row before ``t`` (the previous block's last), ``line_of`` and ``row0`` as :func:`check_ranges`."""
    tt = np.asarray(t, dtype=float) if prev is None else np.concatenate([[prev], t])
    shift = 0 if prev is None else 1
    d = np.diff(tt)
    bad = np.flatnonzero(~(d > 0))
    if not len(bad):
        return
    k = int(bad[0]) + 1          # 0-based index (in tt) of the offending (later) row
    row = row0 + k - shift + 1
    line = line_of(row) if line_of is not None else _line_of_row(_read_text(path), row)
    prev_v, cur = float(tt[k - 1]), float(tt[k])
    if cur == prev_v:
        what = f'duplicate time {cur!r} s (same as data row {row - 1})'
    else:
        what = f'time {cur!r} s is before the previous row\'s {prev_v!r} s'
    raise DatasetError(f'{_where(path, row, line, column)}: {what}; times must strictly '
                       'increase')
