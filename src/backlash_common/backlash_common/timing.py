"""Timing records of a node: latency statistics and a log for the benchmarks (ROS-free).

- :class:`Stats` -- a bounded sample of one quantity (a latency, a lag) with
  percentiles, for ``/diagnostics``;
- :class:`Budget` -- how long a node's hot callback takes (per message, per
  control step) against its budget: max, p99 and overruns for
  ``/diagnostics``;
- :class:`TimingLog` -- rows of integer nanoseconds per named stream (for
  example ``('ecs', counter, wall_ns)``), kept in memory up to a bound and
  written to ``FOLDER/<node>_timing.npz`` when the node stops. The graph
  benchmark joins the logs of several nodes to measure a chain's latency
  on one clock (every process of the machine reads the same
  ``CLOCK_REALTIME``).
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Optional

import numpy as np

__all__ = ['Stats', 'TimingLog', 'load_timing', 'Budget']


class Stats:
    """Samples of one quantity (any unit), at most ``cap`` kept (the newest).

    ``summary()`` gives count, p50, p99 and max.
    """

    def __init__(self, cap: int = 100_000):
        self.cap = int(cap)
        self.values: list = []
        self.count = 0
        self.max = -math.inf

    def add(self, value: float) -> None:
        """One sample."""
        self.count += 1
        if value > self.max:
            self.max = value
        self.values.append(value)
        if len(self.values) > self.cap:
            del self.values[:len(self.values) - self.cap // 2]

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100) of the kept samples; NaN if none."""
        if not self.values:
            return math.nan
        return float(np.percentile(np.asarray(self.values), q))

    def summary(self, prefix: str, scale: float = 1.0) -> dict:
        """``{prefix_p50, prefix_p99, prefix_max, prefix_count}``, values times ``scale``."""
        return {f'{prefix}_p50': self.percentile(50) * scale, f'{prefix}_p99': self.percentile(99) * scale,
                f'{prefix}_max': (self.max * scale if self.count else math.nan), f'{prefix}_count': self.count}


class TimingLog:
    """Rows of int64 per stream, written as one ``.npz`` file (a key per stream).

    Parameters
    ----------
    folder : str
        Where to write; empty: nothing is kept (every call is a no-op).
    name : str
        File stem (the node name): ``FOLDER/<name>_timing.npz``.
    cap : int
        Rows kept per stream (-); later rows are counted, not kept.
    """

    def __init__(self, folder: str, name: str, cap: int = 1_000_000):
        self.enabled = bool(folder)
        self.path = Path(folder) / f'{name}_timing.npz' if folder else None
        self.cap = int(cap)
        self.rows: dict = {}
        self.overflow = 0

    def record(self, stream: str, *values: int) -> None:
        """One row of integers (ns, counters) on ``stream``."""
        if not self.enabled:
            return
        rows = self.rows.setdefault(stream, [])
        if len(rows) < self.cap:
            rows.append(values)
        else:
            self.overflow += 1

    def save(self) -> Optional[Path]:
        """Write the file (atomically: a temporary name, then renamed); its path."""
        if not self.enabled:
            return None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {k: np.asarray(v, dtype=np.int64).reshape(len(v), -1) for k, v in self.rows.items()}
        arrays['overflow'] = np.asarray([self.overflow], dtype=np.int64)
        tmp = self.path.with_name(self.path.name + '.part.npz')
        np.savez(tmp, **arrays)
        os.replace(tmp, self.path)
        return self.path


def load_timing(path) -> dict:
    """The streams of a timing file: ``{stream: int64 array (rows, columns)}``."""
    with np.load(path) as data:
        return {k: data[k] for k in data.files}


class Budget:
    """Duration of a node's hot path per call (ms), against a budget.

    ``with budget:`` around the callback body; :meth:`values` gives
    ``<name>_max_ms``, ``<name>_p99_ms``, ``<name>_over_budget`` (calls
    longer than ``budget_ms``) and ``<name>_calls``. ``last_over`` keeps
    the wall time (ns) of the last overrun, for a log line.
    """

    def __init__(self, name: str, budget_ms: float):
        import time
        self._clock = time.perf_counter
        self.name = name
        self.budget_ms = float(budget_ms)
        self.stats = Stats(cap=20_000)
        self.over = 0
        self.last_ms = 0.0
        self._t0 = 0.0

    def __enter__(self) -> 'Budget':
        self._t0 = self._clock()
        return self

    def __exit__(self, *exc) -> None:
        ms = (self._clock() - self._t0) * 1e3
        self.last_ms = ms
        self.stats.add(ms)
        if ms > self.budget_ms:
            self.over += 1

    def values(self) -> dict:
        """The figures for /diagnostics."""
        n = self.name
        return {f'{n}_max_ms': self.stats.max if self.stats.count else 0.0,
                f'{n}_p99_ms': self.stats.percentile(99) if self.stats.count else 0.0,
                f'{n}_over_budget': self.over, f'{n}_budget_ms': self.budget_ms,
                f'{n}_calls': self.stats.count}
