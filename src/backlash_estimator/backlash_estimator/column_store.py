"""The estimator chain's 1 kHz output columns on disk, read back in bounded pieces.

A one-hour drive gives 3.6 million rows of the eleven
:data:`~.chain.OUTPUT_COLUMNS` (317 MB as float64): more than a batch
worker should hold. :class:`ColumnStore` appends them, chunk by chunk, to a
raw float64 file (row-major, eleven values a row) in a temporary folder,
and gives them back as

- a mapping: ``store['theta_b_hat']`` is the whole column (8 bytes a row:
  29 MB for an hour), for the consumers that need one column whole;
- :meth:`ColumnStore.chunks`: dicts of consecutive rows, for a pass over
  everything (the CSV writer);
- :meth:`ColumnStore.window`: the rows of a time window (the plots of a traverse);
- :meth:`ColumnStore.view`: every column for a plot of the whole drive,
  min/max-decimated when longer than ``max_points`` rows.

Reads use ``numpy.fromfile`` on offsets (no memory map: mapped pages that
were touched would count in the resident memory, the figure this exists to
bound). :class:`MemoryColumns` is the same interface over arrays in memory.
"""
from __future__ import annotations

import math
import shutil
import tempfile
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Iterator, Optional, Sequence

import numpy as np

__all__ = ['ColumnStore', 'MemoryColumns', 'PLOT_POINTS', 'envelope']

#: rows of a whole-drive plot before it is decimated (100 s at 1 kHz: the 60 s drives are drawn whole;
#: 400 000 took 200 MB in matplotlib for the three plots)
PLOT_POINTS = 100_000


class _Columns(Mapping):
    """What both stores share: a read-only mapping of column name -> ndarray, plus pieces of it."""

    names: tuple

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)

    @property
    def rows(self) -> int:
        raise NotImplementedError

    def _rows(self, a: int, b: int) -> np.ndarray:
        raise NotImplementedError

    def chunks(self, rows: int = 65536, start: int = 0, stop: Optional[int] = None) -> Iterator[dict]:
        """Consecutive rows ``start..stop`` as dicts of column arrays, ``rows`` at a time."""
        stop = self.rows if stop is None else min(stop, self.rows)
        for a in range(start, stop, rows):
            block = self._rows(a, min(a + rows, stop))
            yield {n: block[:, k] for k, n in enumerate(self.names)}

    def rows_between(self, a: int, b: int, columns: Optional[Sequence[str]] = None) -> dict:
        """Rows ``a..b-1`` as a dict of column arrays (of ``columns``, default all; read 65 536 rows
        at a time, so only the columns asked for are held whole)."""
        names = list(columns) if columns is not None else list(self.names)
        for name in names:
            if name not in self.names:
                raise KeyError(name)
        b = max(a, min(b, self.rows))
        out = {n: np.empty(b - a) for n in names}
        ks = [self.names.index(n) for n in names]
        for c in range(a, b, 65536):
            block = self._rows(c, min(c + 65536, b))
            for n, k in zip(names, ks):
                out[n][c - a:c - a + len(block)] = block[:, k]
        return out

    def first(self) -> dict:
        """The first row ({column: float})."""
        return {n: float(v[0]) for n, v in self.rows_between(0, 1).items()}

    def last(self) -> dict:
        """The last row ({column: float})."""
        return {n: float(v[0]) for n, v in self.rows_between(self.rows - 1, self.rows).items()}

    def index(self, t: float, side: str = 'left') -> int:
        """Row index of time ``t`` in the increasing t column, as ``numpy.searchsorted(t_column, t, side)``."""
        return self._index(t, side)

    def window(self, t0: float, t1: float) -> dict:
        """The rows with ``t0 <= t <= t1`` (s) as dicts of column arrays (the t column is increasing)."""
        return self.rows_between(self._index(t0, 'left'), self._index(t1, 'right'))

    def view(self, max_points: Optional[int] = None) -> dict:
        """Every column for a whole-drive plot: all rows up to ``max_points``; beyond, per bucket of
        consecutive rows the two rows of theta_b_hat's minimum and maximum (in time order: the plot keeps
        the envelope of the oscillation), and the drive's first and last rows."""
        n = self.rows
        max_points = max_points or PLOT_POINTS
        if n <= max_points:
            return {name: self[name] for name in self.names}
        bucket = int(math.ceil(n / (max_points // 2)))
        out = {name: [] for name in self.names}
        for a in range(0, n, 64 * bucket):
            block = self._rows(a, min(a + 64 * bucket, n))
            m = len(block) // bucket * bucket
            for part in ((block[:m].reshape(-1, bucket, block.shape[1]),) +
                         ((block[m:][None],) if m < len(block) else ())):
                # per bucket the rows of theta_b_hat's extremes (the oscillation the plots show;
                # alpha and the offsets move slowly), in time order
                key = part[:, :, self.names.index('theta_b_hat') if 'theta_b_hat' in self.names else -1]
                lo, hi = np.argmin(key, axis=1), np.argmax(key, axis=1)
                first, second = np.minimum(lo, hi), np.maximum(lo, hi)
                idx = np.arange(len(part))
                for k, name in enumerate(self.names):
                    pair = np.stack([part[idx, first, k], part[idx, second, k]], axis=1).ravel()
                    out[name].append(pair)
        cols = {name: np.concatenate(v) for name, v in out.items()}
        # the drive's first and last rows too (a plot's span and its title)
        ends = self._rows(0, 1), self._rows(n - 1, n)
        return {name: np.concatenate([ends[0][:, k], cols[name], ends[1][:, k]]) for k, name in enumerate(self.names)}

    def _index(self, t: float, side: str) -> int:
        """Row index of time ``t`` in the increasing t column (binary search over single reads)."""
        lo, hi = 0, self.rows
        while lo < hi:
            mid = (lo + hi) // 2
            v = float(self._rows(mid, mid + 1)[0, self.names.index('t')])
            if v < t or (side == 'right' and v == t):
                lo = mid + 1
            else:
                hi = mid
        return lo


class MemoryColumns(_Columns):
    """:class:`ColumnStore`'s interface over a dict of equal-length arrays held in memory."""

    def __init__(self, columns: dict):
        self.names = tuple(columns)
        self._cols = {k: np.asarray(v) for k, v in columns.items()}

    def __getitem__(self, name: str) -> np.ndarray:
        return self._cols[name]

    @property
    def rows(self) -> int:
        return len(self._cols[self.names[0]]) if self.names else 0

    def _rows(self, a: int, b: int) -> np.ndarray:
        return np.column_stack([np.asarray(self._cols[n][a:b], dtype=float) for n in self.names]) \
            if b > a else np.zeros((0, len(self.names)))

    def _index(self, t: float, side: str) -> int:
        return int(np.searchsorted(self._cols['t'], t, side=side))

    def close(self) -> None:
        """Nothing to release (the interface of :meth:`ColumnStore.close`)."""


class ColumnStore(_Columns):
    """Columns appended chunk by chunk to a float64 file; read back in pieces.

    Parameters
    ----------
    names : sequence of str
        Column names, in the order of the rows' values.
    folder : path, optional
        Where the file goes (a new temporary folder by default, removed by :meth:`close`, at
        garbage collection or at exit).
    """

    def __init__(self, names: Sequence[str], folder: Optional[Path] = None):
        self.names = tuple(names)
        self._width = len(self.names)
        self._dir = Path(tempfile.mkdtemp(prefix='backlash_columns_', dir=folder))
        self.path = self._dir / 'columns.f64'
        self._f = open(self.path, 'w+b')
        self._rows_n = 0
        self._finalizer = weakref.finalize(self, _remove, self._f, self._dir)

    @classmethod
    def reader(cls, path: str | Path, names: Sequence[str], rows: int) -> 'ColumnStore':
        """Read-only access to the first ``rows`` rows of another store's file (another process's:
        that store stays the owner; closing this one deletes nothing)."""
        self = cls.__new__(cls)
        self.names = tuple(names)
        self._width = len(self.names)
        self._dir = None
        self.path = Path(path)
        self._f = open(self.path, 'rb')
        self._rows_n = int(rows)
        self._finalizer = weakref.finalize(self, self._f.close)
        return self

    def append(self, block: np.ndarray) -> None:
        """Append rows (shape ``(n, len(names))``, float64)."""
        block = np.ascontiguousarray(block, dtype=np.float64)
        if block.ndim != 2 or block.shape[1] != self._width:
            raise ValueError(f'ColumnStore.append: rows of {self._width} values expected, got shape {block.shape}')
        self._f.seek(0, 2)
        block.tofile(self._f)
        self._f.flush()         # readable at once by offset (no flush per read)
        self._rows_n += len(block)

    @property
    def rows(self) -> int:
        return self._rows_n

    def _rows(self, a: int, b: int) -> np.ndarray:
        if b <= a:
            return np.zeros((0, self._width))
        self._f.seek(a * self._width * 8)
        data = np.fromfile(self._f, dtype=np.float64, count=(b - a) * self._width)
        return data.reshape(-1, self._width)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows_between(0, self._rows_n, (name,))[name]

    def __contains__(self, name) -> bool:
        return name in self.names

    def close(self) -> None:
        """Delete the file and its folder (idempotent)."""
        self._finalizer()


def _remove(f, folder: Path) -> None:
    try:
        f.close()
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def envelope(t: np.ndarray, y: np.ndarray, max_points: Optional[int] = None) -> tuple:
    """A signal for a plot: as it is up to ``max_points`` samples (default :data:`PLOT_POINTS`), else per
    bucket its minimum's and maximum's samples in time order, plus the first and the last sample."""
    t, y = np.asarray(t), np.asarray(y)
    max_points = max_points or PLOT_POINTS
    n = len(t)
    if n <= max_points:
        return t, y
    bucket = int(math.ceil(n / (max_points // 2)))
    m = n // bucket * bucket
    yb = y[:m].reshape(-1, bucket)
    lo, hi = np.argmin(yb, axis=1), np.argmax(yb, axis=1)
    base = np.arange(len(yb)) * bucket
    idx = np.stack([base + np.minimum(lo, hi), base + np.maximum(lo, hi)], axis=1).ravel()
    idx = np.concatenate([[0], idx, [n - 1]]).astype(np.int64)
    return t[idx], y[idx]
