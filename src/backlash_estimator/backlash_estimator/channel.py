"""One tooth wheel's path: edges -> decoder -> tooth pattern -> event prefilter -> samples.

The ``pulse_prefilter`` node runs one :class:`SensorChannel` per sensor. A
pulse batch (edge stamps up to the batch stamp, SPEC section 4) goes in;
the prefilter's estimate at every instant of a fixed output grid up to the
batch stamp comes out::

    ch = SensorChannel(60, 2, 2e-6, 'engine', {'q_jerk': 3e5}, {})
    out = ch.push(edge_stamps_ns, batch_stamp_ns)   # AngleSamples or None

The grid is absolute (multiples of ``output_period`` on the stamps' time
base), so two sensors whose batches are stamped by different ECUs, with an
offset and jitter, still give samples at the same instants. The prefilter
is updated at every edge (Paper IV section 3.2) and sampled in time order:
the edges up to a grid instant are used before the estimate at it, the
later ones after (exactly as the offline chain does). A grid instant is
only sampled once the batch stamp has passed it, i.e. when every edge up
to it is known; that is why the estimate at a batch stamp is ready as soon
as its batch has arrived.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np

from .prefilter import make_prefilter
from .pulses import PulseDecoder
from .tooth_pattern import make_pattern_learner

__all__ = ['SensorChannel', 'AngleSamples']


@dataclasses.dataclass
class AngleSamples:
    """Prefilter estimates at grid instants (one message's content).

    Attributes
    ----------
    stamps_ns : ndarray of int64
        Sample instants (ns).
    theta, omega, accel : ndarray
        Angle (rad), speed (rad/s), acceleration (rad/s^2).
    stale : list of bool
        True where no edge came for longer than the stale time.
    covariance : ndarray, shape (3, 3)
        Covariance of the last sample.
    time_since_edge : float
        At the last sample (s).
    """

    stamps_ns: np.ndarray
    theta: np.ndarray
    omega: np.ndarray
    accel: np.ndarray
    stale: list
    covariance: np.ndarray
    time_since_edge: float

    def __len__(self) -> int:
        return len(self.stamps_ns)


class SensorChannel:
    """Decoder, tooth-pattern learner and event prefilter of one sensor, sampled on a grid.

    Parameters
    ----------
    teeth, missing : int
        Tooth geometry (-), e.g. 60 and 2 (engine), 48 and 0 (ABS wheel).
    timer_resolution : float
        Edge stamp resolution (s).
    sensor : str
        'engine' or 'wheel' (prefilter tuning defaults).
    prefilter : dict
        Keyword arguments of :func:`~.prefilter.make_prefilter`
        (``tooth_error_std``, ``q_jerk``, ...).
    pattern : dict
        Tooth-pattern learner settings (``learn_pattern``, ``pattern_memory``).
    output_period : float
        Grid spacing (s), default 1 ms (the state estimator's rate).
    min_edges : int
        Edges the prefilter must have used before samples are produced.
    max_lost : int
        Consecutive lost edges the decoder bridges from the timing alone
        (-); edges lost with a whole message are bridged by the sender's
        count instead (``lost`` of :meth:`push`), however many.
    max_samples : int
        Largest number of samples one :meth:`push` returns; when a batch
        stamp jumps further (a long pause), the older grid instants are
        skipped and counted (``samples_skipped``): the cost of a call stays
        bounded.
    """

    def __init__(self, teeth: int, missing: int, timer_resolution: float, sensor: str,
                 prefilter: Optional[dict] = None, pattern: Optional[dict] = None,
                 output_period: float = 0.001, min_edges: int = 5, max_lost: int = 3,
                 max_samples: int = 1000):
        if not (math.isfinite(output_period) and output_period > 0):
            raise ValueError(f'output_period must be > 0 s, got {output_period!r}')
        self.sensor = sensor
        self.decoder = PulseDecoder(teeth, missing, sensor, timer_resolution, max_lost=max_lost)
        self.pf = make_prefilter(teeth, missing, timer_resolution, sensor=sensor, **(prefilter or {}))
        self.pattern = make_pattern_learner(teeth, missing, pattern or {})
        self.period_ns = int(round(output_period * 1e9))
        self.min_edges = int(min_edges)
        self.max_samples = int(max_samples)
        self.next_ns: Optional[int] = None   # next grid instant to sample
        self.origin_ns: Optional[int] = None  # the filters' time origin (ns)
        self.last_ns = -1                      # stamp of the last sample given out
        self.n_teeth, self.missing = int(teeth), int(missing)
        self._last_tooth: Optional[int] = None    # counted mode (the CAN bridge's tooth indexes)
        self._counted_next: Optional[float] = None
        self.counters = {'samples': 0, 'samples_skipped': 0, 'teeth_rejected': 0, 'teeth_restarts': 0}

    @property
    def ready(self) -> bool:
        """The prefilter has used ``min_edges`` edges (its samples are meaningful)."""
        return self.pf.initialised and self.pf.counters['edges'] >= self.min_edges

    def seconds(self, t_ns: int) -> float:
        """A stamp (ns) on the filters' time axis (s from a local origin: the first stamp, to the second).

        Stamps on the system clock are 1.7e9 s: as a float64 they would keep
        only 0.2 us, a tenth of the 2 us timer; from the origin they stay exact.
        """
        if self.origin_ns is None:
            self.origin_ns = int(t_ns) // 1_000_000_000 * 1_000_000_000
        return (t_ns - self.origin_ns) * 1e-9

    def _grid_after(self, t_ns: int) -> int:
        """First grid instant strictly after t_ns."""
        p = self.period_ns
        return (t_ns // p + 1) * p

    def push(self, stamps_ns: Sequence[int], now_ns: int, lost: int = 0,
             teeth: Optional[Sequence[int]] = None) -> Optional[AngleSamples]:
        """Process one batch: edges up to ``now_ns`` (its stamp, ns); the samples it completes.

        ``lost``: real edges lost in transport before this batch (from the
        sender's cumulative count). The decoder then places the first edge
        by that count, and the grid instants inside the hole are estimated
        from the edge after it (backward prediction) instead of forward from
        the last edge before it (which, bounded below the next tooth, would
        stall the angle over the hole). ``teeth``: the senders' tooth index
        of every edge (``PulseEvents.edge_teeth``, the CAN bridge); the
        angles then come from the count (:meth:`_counted`), not from the
        timing. Returns None when no grid instant was completed or the
        prefilter is not ready yet.
        """
        dec, pat, pf = self.decoder, self.pattern, self.pf
        if teeth is not None and len(teeth):
            decoded = self._counted(stamps_ns, teeth)
            lost = 0
        else:
            restarts = dec.counters.get('restarts', 0)
            decoded = dec.push(stamps_ns, now_ns=now_ns, lost_before=lost)
            # edges lost on the way are re-inserted by the decoder (the tooth count
            # stays right); a restart of the decoder loses it: relearn the pattern
            if pat is not None and dec.counters.get('restarts', 0) != restarts:
                pat.forget()
        if self.next_ns is None:
            first = decoded[0][0] if decoded else now_ns
            self.next_ns = self._grid_after(min(first, now_ns) - 1)
            self.seconds(min(first, now_ns))         # fixes the origin
        n_grid = 0 if now_ns < self.next_ns else (now_ns - self.next_ns) // self.period_ns + 1
        if n_grid > self.max_samples:
            skip = n_grid - self.max_samples
            self.counters['samples_skipped'] += skip
            self.next_ns += skip * self.period_ns
            n_grid = self.max_samples
        times = []
        theta = []
        omega = []
        accel = []
        stale = []
        j = 0
        n = len(decoded)
        if lost > 0 and n:
            self._edge(decoded, 0, pat, pf)    # the hole is bridged from the edge after it
            j = 1
        g = self.next_ns
        for _ in range(n_grid):
            while j < n and decoded[j][0] <= g:
                self._edge(decoded, j, pat, pf)
                j += 1
            if self.ready:
                ts = self.seconds(g)
                x, _ = pf.estimate_at(ts)
                times.append(g)
                theta.append(x[0])
                omega.append(x[1])
                accel.append(x[2])
                stale.append(pf.stale(ts))
            g += self.period_ns
        self.next_ns = g
        while j < n:
            self._edge(decoded, j, pat, pf)
            j += 1
        if not decoded and self._counted_next is None and dec.next_angle is not None:
            pf.set_next_angle(dec.next_angle)
        if not times:
            return None
        self.counters['samples'] += len(times)
        self.last_ns = times[-1]
        t_last = self.seconds(times[-1])
        _, cov = pf.estimate_at(t_last)
        return AngleSamples(np.asarray(times, dtype=np.int64), np.asarray(theta), np.asarray(omega),
                            np.asarray(accel), stale, cov, float(pf.time_since_edge(t_last)))

    def _edge(self, decoded: list, j: int, pat, pf) -> None:
        t_ns, angle = decoded[j][0], decoded[j][1]
        if j + 1 < len(decoded):
            nxt = decoded[j + 1][1]
        else:
            nxt = self._counted_next if self._counted_next is not None else self.decoder.next_angle
        t = self.seconds(t_ns)
        if len(decoded[j]) > 2:                   # counted: the sender's decoder restarted here
            self.counters['teeth_restarts'] += 1
            if pat is not None:
                pat.forget()
            pf.initialise(t, angle)
            pf.set_next_angle(nxt)
            return
        if pat is not None:
            angle = pat.correct(t, angle)
        pf.edge(t, angle, nxt)

    def _counted(self, stamps_ns: Sequence[int], teeth: Sequence[int]) -> list:
        """Edges with the sender's tooth indexes: ``[(t_ns, angle)]`` by eq. 8, theta = 2 pi n / N.

        A tooth index not after the previous one, or a length mismatch, drops
        the edge (``teeth_rejected``); a jump of more than a revolution (the
        sender's decoder restarted: the angle turned meanwhile is unknown)
        restarts the prefilter on that edge (``teeth_restarts``): the item
        then carries a third element. The next real tooth after the last edge
        (the prefilter's bound) skips the missing teeth, which follow tooth
        ``N - missing - 1`` (tooth 0 is the one after the gap).
        """
        n_teeth, real = self.n_teeth, self.n_teeth - self.missing
        pitch = 2.0 * math.pi / n_teeth
        out = []
        if len(teeth) != len(stamps_ns):
            self.counters['teeth_rejected'] += len(stamps_ns)
            return out
        last = self._last_tooth
        for t, n in zip(stamps_ns, teeth):
            n = int(n)
            if last is not None and n <= last:
                self.counters['teeth_rejected'] += 1
                continue
            if last is not None and n - last > n_teeth:
                out.append((int(t), n * pitch, True))
            else:
                out.append((int(t), n * pitch))
            last = n
        if last is not None:
            nxt = last + 1
            if nxt % n_teeth >= real:
                nxt = (nxt // n_teeth + 1) * n_teeth
            self._counted_next = nxt * pitch
        self._last_tooth = last
        return out

    def predict_stale(self, t_ns: int) -> Optional[AngleSamples]:
        """One prediction at ``t_ns`` for a sensor that has stopped sending (flagged stale).

        The grid resumes after ``t_ns``, so later samples never go back in time.
        """
        if not self.ready:
            return None
        t_ns = max(int(t_ns), self.last_ns + 1)         # after the last sample given out
        if self.next_ns is not None and t_ns <= self.next_ns - self.period_ns:
            t_ns = self.next_ns - self.period_ns + 1   # after the last grid instant sampled
        self.last_ns = t_ns
        ts = self.seconds(t_ns)
        x, cov = self.pf.estimate_at(ts)
        self.next_ns = self._grid_after(t_ns)
        return AngleSamples(np.array([t_ns], dtype=np.int64), x[:1].copy(), x[1:2].copy(),
                            x[2:3].copy(), [True], cov, float(self.pf.time_since_edge(ts)))
