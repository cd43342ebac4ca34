"""A drive's inputs for the replay, held in memory or spilled to disk (issue 12, 4b).

The replay reads a drive through :class:`Edges` (one tooth sensor's edge
stamps: span, count, time-ordered blocks, the head for the ECS clock
alignment), the ECS log (100 Hz: in memory, 11 MB for an hour) and the truth
(a mapping of columns). :func:`spill_dataset` reads and checks a data-set
folder block by block (:class:`~.table_io.TableStream`, every check of
:func:`~.dataset_io.load_dataset`) and keeps the edge and truth columns in
:class:`~.column_store.ColumnStore` files, so the replay of a one-hour drive
holds blocks, not the drive; :func:`in_memory` gives the same interface over
a loaded :class:`~.dataset_io.Dataset` (bags, tests).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Dict, Iterator, Mapping, Optional, Tuple

import numpy as np

from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
from backlash_common.vehicle import Vehicle

from .column_store import ColumnStore, MemoryColumns
from .dataset_io import ECS_FILE, ENGINE_FILE, TRUTH_FILE, WHEEL_FILE, Dataset, _folder, _vehicle, table_stream

__all__ = ['Edges', 'DriveInput', 'spill_dataset', 'in_memory', 'SYNC_HEAD_S']

#: the ECS clock alignment uses the first this many seconds of the engine edges (the offset is a
#: constant; a drive up to this long is aligned on all of it, as before the replay streamed; its
#: arrays took 150 MB for 600 s)
SYNC_HEAD_S = 300.0
#: edge stamps per block given to the chain (2 MB; about 110 s of the reference car's engine edges)
EDGE_BLOCK = 262_144


class Edges:
    """One sensor's edge stamps (s, strictly increasing): an array, or a one-column store."""

    def __init__(self, t=None, store: Optional[ColumnStore] = None):
        self._t = None if t is None else np.asarray(t, dtype=float)
        self._store = store
        n = len(self._t) if self._t is not None else store.rows
        self.count = int(n)
        if self._t is not None:
            self.first, self.last = (float(self._t[0]), float(self._t[-1])) if n else (np.nan, np.nan)
        else:
            self.first = float(store._rows(0, 1)[0, 0]) if n else np.nan
            self.last = float(store._rows(n - 1, n)[0, 0]) if n else np.nan

    def blocks(self) -> Iterator[np.ndarray]:
        """The stamps in time order: the whole array at once, or the store's blocks."""
        if self._t is not None:
            yield self._t
            return
        for c in self._store.chunks(rows=EDGE_BLOCK):
            yield c['t']

    def head(self, seconds: float) -> np.ndarray:
        """The stamps up to ``first + seconds`` (all of them when the span is shorter)."""
        if self._t is not None and self.last - self.first <= seconds:
            return self._t
        if self._t is not None:
            return self._t[:int(np.searchsorted(self._t, self.first + seconds, side='right'))]
        out = []
        for b in self.blocks():
            out.append(b[b <= self.first + seconds])
            if b[-1] > self.first + seconds:
                break
        return np.concatenate(out) if out else np.zeros(0)

    def spec(self) -> tuple:
        """What another process needs to read these stamps (picklable): the array, or the store's file."""
        if self._t is not None:
            return ('array', self._t)
        return ('store', str(self._store.path), self._store.names, self._store.rows)

    @classmethod
    def from_spec(cls, spec: tuple) -> 'Edges':
        """The :class:`Edges` of a :meth:`spec` (a store's file read-only: its owner deletes it)."""
        if spec[0] == 'array':
            return cls(spec[1])
        return cls(store=ColumnStore.reader(*spec[1:]))

    def whole(self) -> np.ndarray:
        """Every stamp as one array (for inputs held in memory anyway)."""
        return self._t if self._t is not None else self._store['t']


@dataclasses.dataclass
class DriveInput:
    """What the replay reads of a data set.

    Attributes
    ----------
    folder, name : Path, str
        The data-set folder and its name.
    vehicle, vehicle_path : Vehicle, Path
        The vehicle file read.
    engine, wheel : Edges
        The tooth edges.
    ecs : dict of ndarray
        ``t``, ``torque_request``, ``engine_torque``, ``engine_speed`` (NaN without it).
    has_engine_speed : bool
        ``ecs.csv`` has ``engine_speed``.
    truth : mapping of ndarray or None
        The truth columns (arrays or a :class:`~.column_store.ColumnStore`).
    ignored_columns : dict
        Unknown columns ignored, by file name.
    """

    folder: Path
    name: str
    vehicle: Vehicle
    vehicle_path: Optional[Path]
    engine: Edges
    wheel: Edges
    ecs: Dict[str, np.ndarray]
    has_engine_speed: bool
    truth: Optional[Mapping]
    ignored_columns: Dict[str, Tuple[str, ...]] = dataclasses.field(default_factory=dict)
    stores: list = dataclasses.field(default_factory=list)
    truth_pending: Optional[Tuple[Path, Optional[Path]]] = None   # (truth.csv, tmp) not read yet

    def load_truth(self) -> None:
        """Read and check ``truth.csv`` into a store now, if :func:`spill_dataset` left it for later
        (``defer_truth``); a bad file raises :class:`~.dataset_io.DatasetError` naming it."""
        if self.truth_pending is None:
            return
        path, tmp = self.truth_pending
        self.truth_pending = None
        store, ignored = _spill(path, 'truth', TRUTH_COLUMNS, tmp)
        self.stores.append(store)
        self.truth = store
        if ignored:
            self.ignored_columns[TRUTH_FILE] = ignored

    @property
    def engine_t(self) -> np.ndarray:
        """Every engine edge stamp (s) as one array."""
        return self.engine.whole()

    @property
    def wheel_t(self) -> np.ndarray:
        """Every wheel edge stamp (s) as one array."""
        return self.wheel.whole()

    def close(self) -> None:
        """Delete the spilled files (idempotent)."""
        for s in self.stores:
            s.close()


def in_memory(ds: Dataset) -> DriveInput:
    """The :class:`DriveInput` of a loaded data set (the arrays as they are)."""
    return DriveInput(ds.folder, ds.name, ds.vehicle, ds.vehicle_path, Edges(ds.engine_t), Edges(ds.wheel_t),
                      ds.ecs, ds.has_engine_speed, ds.truth, dict(ds.ignored_columns))


def _spill(path: Path, kind: str, columns, folder: Optional[Path]) -> Tuple[ColumnStore, tuple]:
    stream = table_stream(path, kind)
    store = ColumnStore(columns, folder=folder)
    try:
        for block in stream.blocks():
            store.append(np.column_stack([block[c] for c in columns]))
    except BaseException:
        store.close()
        raise
    return store, stream.ignored


def spill_dataset(folder: str | os.PathLike, vehicle_file: Optional[str | os.PathLike] = None,
                  tmp: Optional[Path] = None, defer_truth: bool = False) -> DriveInput:
    """Read and check a data-set folder block by block; edges and truth into stores on disk.

    Every check of :func:`~.dataset_io.load_dataset` (a bad file raises
    :class:`~.dataset_io.DatasetError` naming the file, row and column, and
    nothing is kept). ``tmp``: where the stores go (default the system's
    temporary folder). :meth:`DriveInput.close` deletes them. ``defer_truth``:
    ``truth.csv`` (the largest file: 260 MB an hour) is read later, by
    :meth:`DriveInput.load_truth` (the replay's prefilter worker starts on the
    edges meanwhile).
    """
    path = _folder(folder)
    vehicle, vehicle_path = _vehicle(path, vehicle_file)
    stores, ignored = [], {}
    try:
        eng, ignored[ENGINE_FILE] = _spill(path / ENGINE_FILE, 'edges', ('t',), tmp)
        stores.append(eng)
        whl, ignored[WHEEL_FILE] = _spill(path / WHEEL_FILE, 'edges', ('t',), tmp)
        stores.append(whl)
        ecs_stream = table_stream(path / ECS_FILE, 'ecs')
        parts = list(ecs_stream.blocks())
        ecs = {c: np.concatenate([p[c] for p in parts]) for c in ecs_stream.wanted}
        ignored[ECS_FILE] = ecs_stream.ignored
        has_speed = 'engine_speed' in ecs
        if not has_speed:
            ecs['engine_speed'] = np.full(len(ecs['t']), np.nan)
    except BaseException:
        for s in stores:
            s.close()
        raise
    drive = DriveInput(path, path.resolve().name, vehicle, vehicle_path, Edges(store=eng), Edges(store=whl),
                       {c: ecs[c] for c in ECS_COLUMNS}, has_speed, None,
                       {k: v for k, v in ignored.items() if v}, stores,
                       (path / TRUTH_FILE, tmp) if (path / TRUTH_FILE).exists() else None)
    if not defer_truth:
        try:
            drive.load_truth()
        except BaseException:
            drive.close()
            raise
    return drive


def memory_truth(truth: Optional[Mapping]) -> Optional[MemoryColumns]:
    """A truth mapping with the store interface (windows, chunks), or None."""
    if truth is None or isinstance(truth, (ColumnStore, MemoryColumns)):
        return truth
    return MemoryColumns({k: np.asarray(v) for k, v in truth.items()})
