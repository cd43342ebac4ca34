"""Persisted estimator state: a small, versioned JSON file per estimator node.

An estimator that is killed and restarted starts again from the last
backlash size it persisted instead of from its initial guess. The file
(one per node, written periodically and on shutdown) holds::

    {"format": "backlash-estimator-state", "version": 1,
     "node": "size_estimator",
     "vehicle": "reference_car:5c1e0d2a9b7f4e13",  # name + hash of the model's values
     "alpha_hat": 0.0291, "alpha_hat_filtered": 0.0290,   # rad, load side
     "traverses": 4, "last_est_side": -1,
     "P": [[...8 x 8...]],                                # the filter's covariance (or null)
     "stamp_ns": 1717000000000000000,                     # stamp of the last sample used (ns)
     "wall_time_utc": "2024-05-29T16:26:40.123456+00:00"}

It is written atomically (a temporary file in the same folder, ``fsync``,
``os.replace``): a crash mid-write leaves the previous file. It is read
back as untrusted input (:func:`read_state`): a wrong format or version,
a missing key, a non-finite number, an alpha outside [0, 0.5] rad, a
negative traverse count or a file written for another node or another
vehicle model makes the reader ignore the whole file, with a message that
names the file and the key; the estimator then starts from its initial
guess. Nothing in a state file can stop a node or feed it an absurd alpha.

A write costs milliseconds, nearly all of it the ``fsync`` (measured on
the project machine: median 5.9 ms, 90th percentile 10.9 ms, worst of 50
24 ms), longer than a node's control period allows:
:class:`StateWriter` does it on a thread of its own, and the node's
callback only hands over the values (about 0.1 ms).
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib
import json
import math
import os
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Mapping, Optional

__all__ = ['FORMAT', 'VERSION', 'ALPHA_RANGE', 'EstimatorState', 'StateFileError', 'StateWriter', 'vehicle_id',
           'write_state', 'read_state', 'load_state']

FORMAT = 'backlash-estimator-state'
VERSION = 1
#: allowed range of a persisted alpha (rad), as a vehicle file's
ALPHA_RANGE = (0.0, 0.5)
#: a state file is a few hundred bytes (8 x 8 P: about 2 KiB); larger ones are not read
MAX_BYTES = 65536
_KEYS = ('format', 'version', 'node', 'vehicle', 'alpha_hat', 'alpha_hat_filtered', 'traverses', 'P',
         'stamp_ns', 'wall_time_utc')


class StateFileError(ValueError):
    """A state file is unusable; the message names the file and the key."""


@dataclasses.dataclass(frozen=True)
class EstimatorState:
    """What an estimator persists (see the module docstring for the file).

    Attributes
    ----------
    node : str
        Name of the node that wrote it.
    vehicle : str
        :func:`vehicle_id` of the estimator's vehicle model.
    alpha_hat, alpha_hat_filtered : float
        Raw and low-passed size estimate (rad, load side).
    traverses : int
        Traverses of the gap seen so far (-).
    last_est_side : int
        Side (+1/-1) of the last contact whose offset was estimated; 0: none.
        The writer's record: a restored size estimator counts from its own
        first traverse (``backlash_estimator.size_estimator.SizeEstimator.restore``), not from this side.
    P : list of list of float, optional
        The filter's covariance (rad, rad/s, Nm squared); None: not written.
    stamp_ns : int
        Stamp of the last sample the estimate includes (ns).
    wall_time_utc : str
        When it was written (ISO 8601, UTC).
    """

    node: str
    vehicle: str
    alpha_hat: float
    alpha_hat_filtered: float
    traverses: int
    stamp_ns: int
    last_est_side: int = 0
    P: Optional[list] = None
    wall_time_utc: str = ''

    def to_json(self) -> dict:
        """The file's mapping (``format`` and ``version`` first; ``wall_time_utc`` now if unset)."""
        wall = self.wall_time_utc or datetime.datetime.now(datetime.timezone.utc).isoformat()
        return {'format': FORMAT, 'version': VERSION, 'node': self.node, 'vehicle': self.vehicle,
                'alpha_hat': float(self.alpha_hat), 'alpha_hat_filtered': float(self.alpha_hat_filtered),
                'traverses': int(self.traverses), 'last_est_side': int(self.last_est_side),
                'P': self.P, 'stamp_ns': int(self.stamp_ns), 'wall_time_utc': wall}


def vehicle_id(vehicle: Any) -> str:
    """``NAME:HASH`` of a vehicle model: its name and a hash of every value but ``alpha``.

    ``alpha`` is what the estimator estimates (the file's value is only its
    initial guess), so changing it keeps a state file valid; any other
    change of the model (stiffness, gear ratio, ...) makes the file another
    vehicle's. ``vehicle``: a :class:`~backlash_common.vehicle.Vehicle` or
    a mapping of its values.
    """
    values = dict(vehicle.as_dict() if hasattr(vehicle, 'as_dict') else vehicle)
    name = str(values.pop('name', '') or 'vehicle')
    for key in ('alpha', 'notes', 'defaulted'):
        values.pop(key, None)
    text = json.dumps({k: (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else v)
                       for k, v in sorted(values.items())}, sort_keys=True)
    return f'{name}:{hashlib.sha256(text.encode()).hexdigest()[:16]}'


def write_state(path: str | os.PathLike, state: EstimatorState) -> None:
    """Write ``state`` to ``path`` atomically (temporary file, fsync, ``os.replace``).

    The folder is created if needed. An OSError (disk full, read-only) is
    the caller's to report; the previous file is then left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(state.to_json(), allow_nan=False, separators=(',', ':'))
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    try:
        with os.fdopen(fd, 'w') as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


class StateWriter:
    """Writes state files on a background thread, the newest state only.

    :meth:`submit` returns at once (a state not yet written is replaced by
    the newer one); :meth:`close` writes what is pending and stops the
    thread. ``writes``, ``errors``, ``last_error`` and ``last_ms`` /
    ``max_ms`` (the cost of one :func:`write_state`, ms) are for the
    node's diagnostics.

    Parameters
    ----------
    path : path-like
        The state file.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.writes = 0
        self.errors = 0
        self.last_error = ''
        self.last_ms = 0.0
        self.max_ms = 0.0
        self._pending: Optional[EstimatorState] = None
        self._busy = False
        self._closed = False
        self._cv = threading.Condition()
        self._thread = threading.Thread(target=self._run, name='state-writer', daemon=True)
        self._thread.start()

    def submit(self, state: EstimatorState) -> None:
        """Queue ``state`` for writing (replaces one still waiting)."""
        with self._cv:
            self._pending = state
            self._cv.notify()

    def flush(self, timeout: float = 5.0) -> bool:
        """Wait until nothing is pending nor being written (at most ``timeout`` s); True if so."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._pending is not None or self._busy:
                left = end - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return False
                self._cv.wait(left)
        return True

    def close(self, timeout: float = 5.0) -> bool:
        """Write what is pending and stop the thread; True if it finished within ``timeout`` s."""
        done = self.flush(timeout)
        with self._cv:
            self._closed = True
            self._cv.notify_all()
        self._thread.join(timeout=1.0)
        return done

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._closed:
                    self._cv.wait()
                if self._pending is None:
                    return
                state, self._pending, self._busy = self._pending, None, True
            t0 = time.perf_counter()
            try:
                write_state(self.path, state)
                ms = (time.perf_counter() - t0) * 1e3
                self.last_ms, self.max_ms = ms, max(ms, self.max_ms)
                self.writes += 1
            except (OSError, ValueError) as exc:
                self.errors += 1
                self.last_error = f'state file {self.path}: write failed: {exc}'
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()


def _number(src: str, data: Mapping, key: str, lo: float, hi: float, unit: str) -> float:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise StateFileError(f'{src}: key {key!r}: expected a finite number, got {v!r}')
    if not lo <= v <= hi:
        raise StateFileError(f'{src}: key {key!r}: {v!r} outside the allowed [{lo:g}, {hi:g}] {unit}')
    return float(v)


def _integer(src: str, data: Mapping, key: str, lo: int, hi: int) -> int:
    v = data[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise StateFileError(f'{src}: key {key!r}: expected a whole number, got {v!r}')
    if not lo <= v <= hi:
        raise StateFileError(f'{src}: key {key!r}: {v!r} outside the allowed [{lo}, {hi}]')
    return v


def _matrix(src: str, value: Any) -> Optional[list]:
    if value is None:
        return None
    n = len(value) if isinstance(value, list) else 0
    if not (1 <= n <= 32) or not all(isinstance(r, list) and len(r) == n for r in value):
        raise StateFileError(f"{src}: key 'P': expected null or a square matrix (list of rows)")
    for r, row in enumerate(value):
        for c, v in enumerate(row):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise StateFileError(f"{src}: key 'P': element [{r}][{c}] is not a finite number: {v!r}")
    for r in range(n):
        if value[r][r] < 0:
            raise StateFileError(f"{src}: key 'P': negative variance on the diagonal at [{r}][{r}]")
        for c in range(r):
            a, b = value[r][c], value[c][r]
            if abs(a - b) > 1e-9 * max(abs(a), abs(b), 1e-300):
                raise StateFileError(f"{src}: key 'P': not symmetric at [{r}][{c}]")
    return [[float(v) for v in row] for row in value]


def load_state(path: str | os.PathLike, node: str, vehicle: str) -> EstimatorState:
    """Read and check a state file written by node ``node`` for vehicle model ``vehicle``.

    Raises
    ------
    FileNotFoundError
        There is no file (yet).
    StateFileError
        Anything else wrong with it; the message names the file and the key.
    """
    path = Path(path)
    src = f'state file {path}'
    try:
        with open(path, 'rb') as f:
            raw = f.read(MAX_BYTES + 1)
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise StateFileError(f'{src}: cannot be read ({exc.strerror or exc})') from None
    if len(raw) > MAX_BYTES:
        raise StateFileError(f'{src}: larger than {MAX_BYTES} bytes, not a state file')
    try:
        data = json.loads(raw.decode('utf-8'), parse_constant=lambda c: math.nan)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise StateFileError(f'{src}: not valid JSON ({exc})') from None
    if not isinstance(data, dict):
        raise StateFileError(f'{src}: expected a JSON object')
    missing = [k for k in _KEYS if k not in data]
    if missing:
        raise StateFileError(f'{src}: key {missing[0]!r} is missing')
    if data['format'] != FORMAT:
        raise StateFileError(f"{src}: key 'format': expected {FORMAT!r}, got {data['format']!r}")
    if data['version'] != VERSION or isinstance(data['version'], bool):
        raise StateFileError(f"{src}: key 'version': expected {VERSION}, got {data['version']!r}")
    if data['node'] != node:
        raise StateFileError(f"{src}: key 'node': written by {data['node']!r}, not by {node!r}")
    if data['vehicle'] != vehicle:
        raise StateFileError(f"{src}: key 'vehicle': written for vehicle model {data['vehicle']!r}, "
                             f'this node runs {vehicle!r}')
    lo, hi = ALPHA_RANGE
    alpha = _number(src, data, 'alpha_hat', lo, hi, 'rad')
    alpha_f = _number(src, data, 'alpha_hat_filtered', lo, hi, 'rad')
    traverses = _integer(src, data, 'traverses', 0, 10**9)
    stamp = _integer(src, data, 'stamp_ns', 0, 2**63 - 1)
    side = _integer(src, {'last_est_side': data.get('last_est_side', 0)}, 'last_est_side', -1, 1)
    if not isinstance(data['wall_time_utc'], str):
        raise StateFileError(f"{src}: key 'wall_time_utc': expected a text, got {data['wall_time_utc']!r}")
    return EstimatorState(node=node, vehicle=vehicle, alpha_hat=alpha, alpha_hat_filtered=alpha_f,
                          traverses=traverses, stamp_ns=stamp, last_est_side=side,
                          P=_matrix(src, data['P']), wall_time_utc=data['wall_time_utc'])


def read_state(path: str | os.PathLike, node: str, vehicle: str) -> tuple[Optional[EstimatorState], str]:
    """:func:`load_state` that never raises: ``(state, '')``, or ``(None, why)``.

    ``why`` names the file and the key and ends with what happens next
    (the initial guess is used); for a missing file it says so (not a
    problem: the first run).
    """
    try:
        return load_state(path, node, vehicle), ''
    except FileNotFoundError:
        return None, f'state file {path}: not there (yet): starting from the initial guess'
    except StateFileError as exc:
        return None, f'{exc}: file ignored, starting from the initial guess'
