"""Pulse batch messages as sensor ECUs send them: batch stamps with offset and jitter, lost messages.

The plant simulates edges with exact stamps on one time base. On a vehicle
each tooth-wheel sensor's ECU collects the edges and sends a batch now and
then, stamped with its own timer; the bus loses a message now and then. A
:class:`PulseBatcher` per sensor cuts the simulated edges into such
batches:

- batch boundaries on the grid of ``batch_period``, shifted by the sensor's
  ``offset`` and a uniform ``jitter`` per batch; every boundary lies at or
  before the simulated time (a batch cannot hold edges not simulated yet),
  so all boundaries are delayed by ``lead = max(offsets) + jitter``
  (zero for aligned, jitter-free streams: then a batch ends exactly on the
  grid, as before);
- a message is lost with probability ``drop_rate``: its edges never
  arrive, but its ``edge_count`` and ``seq`` were counted by the sender,
  so a receiver sees both the lost message and the lost edges.

ROS-free: the ``plant`` node publishes what :meth:`PulseBatcher.cut` returns.
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple, Sequence

import numpy as np

__all__ = ['StreamConfig', 'PulseBatcher', 'Batch', 'stream_lead_ns']


@dataclasses.dataclass(frozen=True)
class StreamConfig:
    """How one sensor's batches are stamped and lost.

    Attributes
    ----------
    batch_period : float
        Nominal time between batches (s).
    offset : float
        This sensor's batch stamps relative to the nominal grid (s).
    jitter : float
        Half-width of the uniform per-batch stamp jitter (s).
    drop_rate : float
        Probability that a batch message is lost (-).
    seed : int
        Seed of the jitter and the losses.
    """

    batch_period: float = 0.01
    offset: float = 0.0
    jitter: float = 0.0
    drop_rate: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.batch_period) and self.batch_period > 0):
            raise ValueError(f'batch period must be > 0 s, got {self.batch_period!r}')
        if not (math.isfinite(self.offset) and abs(self.offset) < self.batch_period):
            raise ValueError(f'stamp offset {self.offset!r} s must be finite and smaller than the batch '
                             f'period ({self.batch_period} s)')
        if not (math.isfinite(self.jitter) and 0 <= self.jitter < 0.5 * self.batch_period):
            raise ValueError(f'stamp jitter {self.jitter!r} s must be >= 0 and below half the batch '
                             f'period ({self.batch_period} s)')
        if not (math.isfinite(self.drop_rate) and 0 <= self.drop_rate < 1):
            raise ValueError(f'drop rate {self.drop_rate!r} must be in [0, 1)')


def stream_lead_ns(configs: Sequence[StreamConfig]) -> int:
    """Delay of the boundaries that keeps every sensor's at or before the simulated time (ns)."""
    lead = max(max(c.offset for c in configs), 0.0) + max(c.jitter for c in configs)
    return int(math.ceil(lead * 1e9))


class Batch(NamedTuple):
    """One batch message: stamp (ns), its edges (ns), cumulative edge count, seq, lost."""

    stamp_ns: int
    edges: list
    edge_count: int
    seq: int
    dropped: bool


class PulseBatcher:
    """Cuts one sensor's edge stream into batch messages.

    Parameters
    ----------
    config : StreamConfig
        Stamping and losses.
    lead_ns : int
        Common delay of the boundaries (:func:`stream_lead_ns` of all sensors).

    Attributes
    ----------
    sent, dropped : int
        Messages sent and lost (-).
    """

    def __init__(self, config: StreamConfig, lead_ns: int = 0):
        self.config = config
        self.period_ns = int(round(config.batch_period * 1e9))
        self.offset_ns = int(round(config.offset * 1e9)) - int(lead_ns)
        self.jitter_ns = int(round(config.jitter * 1e9))
        self.rng = np.random.default_rng(config.seed + 7919)
        self.next_grid = self.period_ns   # grid instant of the next boundary
        self.pending: list = []           # edges simulated but not sent yet
        self.count = 0                    # edges sent (lost messages included)
        self.seq = 0
        self.last_stamp = -1
        self.sent = 0
        self.dropped = 0
        self._stamp = self._draw()        # stamp of the boundary at next_grid

    def _draw(self) -> int:
        stamp = self.next_grid + self.offset_ns
        if self.jitter_ns:
            stamp += int(self.rng.integers(-self.jitter_ns, self.jitter_ns + 1))
        return stamp

    def cut(self, t_ns: int, edges: Sequence[int]) -> list:
        """The batches whose boundaries are reached once the plant is at ``t_ns`` (ns).

        ``edges`` are the stamps (ns) simulated since the previous call.
        """
        self.pending.extend(edges)
        out = []
        c = self.config
        while self._stamp <= t_ns:
            stamp = max(self._stamp, self.last_stamp + 1)
            k = 0
            pend = self.pending
            while k < len(pend) and pend[k] <= stamp:
                k += 1
            batch, self.pending = pend[:k], pend[k:]
            self.count += len(batch)
            lost = c.drop_rate > 0 and float(self.rng.random()) < c.drop_rate
            out.append(Batch(stamp, batch, self.count & 0xFFFFFFFF, self.seq, lost))
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            self.last_stamp = stamp
            self.next_grid += self.period_ns
            self._stamp = self._draw()
            if lost:
                self.dropped += 1
            else:
                self.sent += 1
        return out
