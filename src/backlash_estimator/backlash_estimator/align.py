"""Pairing two independent angle streams at the instants of an estimator's schedule.

The size and state estimators need the engine and the wheel angle at the
same instant. On a vehicle the two pulse streams come from different ECUs:
their batches are stamped with an offset and jitter, and messages get lost.
:class:`StreamAligner` pairs them by time, not by equal stamps:

- the schedule is a fixed grid, ``t_k = phase + k * period`` (ns on the
  stamps' time base), so the estimator steps by elapsed time whatever the
  stamps of the samples are; the phase is 0 or, with ``phased``, set once
  by :meth:`StreamAligner.set_phase` (the size estimator takes it from the
  first torque request: it then steps at the ECS sample instants, so the
  controller gets the size estimate of its own tick);
- an instant is paired once both streams have a sample at or after it; a
  sample within ``tolerance`` of the instant is taken as it is (the
  prefilters sample on the same grid, so in a clean stream every pair is
  exact), otherwise the angle is interpolated with the cubic Hermite
  polynomial through the two samples around the instant (angle and speed at
  both ends: exact for motion of constant jerk), the speed linearly;
- two samples further apart than ``max_gap`` are not bridged: the instants
  between them are skipped (counted in ``gaps``), as are instants one
  stream never covered (``unpaired``);
- each stream keeps at most ``max_buffer`` samples (the oldest are dropped
  and counted in ``overflow`` when the other stream has stopped), and every
  sample is touched a bounded number of times: the cost per sample does not
  grow with a backlog.
"""
from __future__ import annotations

import collections
import math
from typing import Optional, Sequence

__all__ = ['StreamAligner', 'RequestHorizon', 'hermite']


def hermite(u: float, h: float, th0: float, w0: float, th1: float, w1: float) -> float:
    """Cubic Hermite interpolation of an angle between two samples with speeds (rad).

    ``u`` in [0, 1] is the position between the samples, ``h`` their
    distance (s); ``th0, w0`` and ``th1, w1`` angle (rad) and speed (rad/s)
    at the two ends.
    """
    u2 = u * u
    u3 = u2 * u
    return ((2 * u3 - 3 * u2 + 1) * th0 + (u3 - 2 * u2 + u) * h * w0
            + (-2 * u3 + 3 * u2) * th1 + (u3 - u2) * h * w1)


class StreamAligner:
    """Engine and wheel samples paired on a time grid.

    Parameters
    ----------
    period : float
        Grid spacing (s): the estimator's step (1 ms state, 10 ms size).
    max_gap : float
        Longest interval between two samples of a stream that is bridged by
        interpolation (s).
    tolerance : float
        A sample this close to a grid instant is taken as being at it (s).
    max_buffer : int
        Samples kept per stream (-).
    phased : bool
        Pair nothing until :meth:`set_phase` has been called.

    Attributes
    ----------
    counters : dict
        ``pairs`` produced, ``interpolated`` (of them), ``gaps`` (instants
        skipped across a gap), ``unpaired`` (instants a stream did not
        cover), ``backwards`` (samples not after the previous one, dropped),
        ``overflow`` (samples dropped from a full buffer).
    """

    ENGINE, WHEEL = 0, 1

    def __init__(self, period: float, max_gap: float = 0.05, tolerance: float = 1e-6,
                 max_buffer: int = 4096, phased: bool = False):
        if not (math.isfinite(period) and period > 0):
            raise ValueError(f'aligner: period must be > 0 s, got {period!r}')
        self.period_ns = int(round(period * 1e9))
        self.max_gap_ns = int(round(max_gap * 1e9))
        self.tol_ns = int(round(tolerance * 1e9))
        self.max_buffer = int(max_buffer)
        self.streams = (collections.deque(), collections.deque())
        self.last_in = [-1, -1]
        self.next_ns = None
        self.phase_ns = None if phased else 0
        self.counters = {'pairs': 0, 'interpolated': 0, 'gaps': 0, 'unpaired': 0, 'backwards': 0,
                         'overflow': 0}

    def set_phase(self, t_ns: int) -> None:
        """Put the grid through ``t_ns`` (once; later calls are ignored)."""
        if self.phase_ns is None:
            self.phase_ns = int(t_ns) % self.period_ns

    def _grid_at_or_after(self, t_ns: int) -> int:
        p, ph = self.period_ns, self.phase_ns
        return -((ph - t_ns) // p) * p + ph

    def add(self, which: int, stamps_ns: Sequence[int], theta: Sequence[float],
            omega: Sequence[float]) -> None:
        """Samples of one stream (``ENGINE`` or ``WHEEL``), oldest first."""
        buf = self.streams[which]
        last = self.last_in[which]
        for t, th, w in zip(stamps_ns, theta, omega):
            t = int(t)
            if t <= last:
                self.counters['backwards'] += 1
                continue
            last = t
            buf.append((t, float(th), float(w)))
        self.last_in[which] = last
        over = len(buf) - self.max_buffer
        if over > 0:
            self.counters['overflow'] += over
            for _ in range(over):
                buf.popleft()

    def pairs(self) -> list:
        """The instants both streams now cover: ``[(t_ns, th_m, om_m, th_l, om_l), ...]``."""
        out = []
        if self.phase_ns is None:
            return out
        em, wl = self.streams
        tol, p = self.tol_ns, self.period_ns
        while em and wl:
            if self.next_ns is None:
                self.next_ns = self._grid_at_or_after(max(em[0][0], wl[0][0]) - tol)
            t = self.next_ns
            if em[-1][0] < t - tol or wl[-1][0] < t - tol:
                break                       # wait for both streams to reach t
            a, skip_a = self._value(em, t)
            b, skip_b = self._value(wl, t) if a is not None else (None, 0)
            if a is None or b is None:
                # t cannot be paired: on to the first instant both streams may serve
                # (one step, however long the hole: the cost does not grow with it)
                nxt = max(t + p, self._grid_at_or_after(max(skip_a, skip_b, em[0][0], wl[0][0]) - tol))
                self.counters['gaps' if self._gap else 'unpaired'] += (nxt - t) // p
                self.next_ns = nxt
                continue
            if a[2] or b[2]:
                self.counters['interpolated'] += 1
            out.append((t, a[0], a[1], b[0], b[1]))
            self.next_ns = t + p
        self.counters['pairs'] += len(out)
        return out

    def _value(self, buf: collections.deque, t: int):
        """((theta, omega, interpolated) or None, first instant this stream can serve).

        Sets ``_gap`` when a gap longer than ``max_gap`` is the reason for None.
        """
        tol = self.tol_ns
        self._gap = False
        while len(buf) >= 2 and buf[1][0] <= t + tol:
            buf.popleft()
        t0, th0, w0 = buf[0]
        if abs(t0 - t) <= tol:
            return (th0, w0, False), t
        if t0 > t:
            return None, t0                  # the stream begins after t
        t1, th1, w1 = buf[1]                 # exists: the stream reaches t (checked by the caller)
        if t1 - t0 > self.max_gap_ns:
            self._gap = True
            return None, t1                  # nothing between t0 and t1 can be bridged
        u = (t - t0) / (t1 - t0)               # exact in integer ns, whatever the epoch
        return (hermite(u, (t1 - t0) * 1e-9, th0, w0, th1, w1), w0 + u * (w1 - w0), True), t


class RequestHorizon:
    """Hold angle pairs until the torque request they depend on can have arrived.

    An estimator step at time t uses the request in force at t - L_e
    (:class:`~.delay.DelayLine`). With requests every ``interval`` and the
    newest one stamped s, a request not yet received is stamped s + interval
    or later, so the pairs with t < s + interval + L_e are final (the one at
    s + interval + L_e takes the request stamped s + interval); later pairs
    wait. Requests and angles come from different publishers: in a
    lockstep run an angle batch can be delivered before the request that
    the plant waited for (an estimator would then step on the previous
    request and can learn a wrong gap). In real time the request of a period
    comes ~2 ms after its ECS sample, before the angles that need it, so
    nothing waits. When requests stop (a controller gone) held pairs are
    released ``timeout`` seconds (wall) after they arrived: the estimator
    goes on with the last request instead of stalling. In lockstep (sim
    time) the request always comes, however late (measured: a state
    estimator had 2.9 s of simulated pairs ahead of its requests at 10x real
    time), so there ``timeout`` is infinite and only ``max_held`` bounds the
    buffer (the oldest pairs are released beyond it).

    Parameters
    ----------
    delay : float
        The engine delay L_e (s).
    timeout : float
        Longest wall-clock hold (s).
    interval : float
        Request interval until two requests have been seen (s).
    max_held : int
        Most pairs held at once.
    """

    def __init__(self, delay: float, timeout: float = 0.05, interval: float = 0.01,
                 max_held: int = 60_000):
        self.delay_ns = int(round(delay * 1e9))
        self.timeout = timeout
        self.interval_ns = int(round(interval * 1e9))
        self.last_ns: Optional[int] = None
        self.max_held = max_held
        self._held: collections.deque = collections.deque()   # (wall s, pair)
        #: pairs that waited for a request; of them released by the timeout or the
        #: buffer bound; most held at once
        self.counters = {'waited': 0, 'released_on_timeout': 0, 'released_on_overflow': 0,
                         'held_max': 0}

    def horizon_ns(self) -> Optional[int]:
        """Last pair stamp (ns) that no missing request can change; None before any request."""
        if self.last_ns is None:
            return None
        # before, not at: the pair at s + interval + L_e takes the request stamped s + interval
        # (DelayLine: the last sample at or before t - L_e), which may not have come yet
        return self.last_ns + self.interval_ns + self.delay_ns - 1

    def request(self, t_ns: int) -> None:
        """A request stamped t_ns (ns) was accepted."""
        if self.last_ns is not None and t_ns > self.last_ns:
            self.interval_ns = min(t_ns - self.last_ns, 100_000_000)
        if self.last_ns is None or t_ns > self.last_ns:
            self.last_ns = t_ns

    def offer(self, pairs: list, now: float) -> list:
        """Pairs (first item the stamp in ns) now final, in order; the rest are held."""
        if pairs and (self._held or self.last_ns is None or pairs[-1][0] > self.horizon_ns()):
            self._held.extend((now, p) for p in pairs)
            out = self.release(now)
            self.counters['waited'] += min(len(pairs), len(self._held))
            self.counters['held_max'] = max(self.counters['held_max'], len(self._held))
            return out
        if self._held:
            return self.release(now)
        return pairs

    def release(self, now: float) -> list:
        """Held pairs that became final (or waited ``timeout``), in order."""
        out = []
        horizon = self.horizon_ns()
        held = self._held
        while held:
            wall, pair = held[0]
            if horizon is not None and pair[0] <= horizon:
                out.append(held.popleft()[1])
            elif now - wall >= self.timeout:
                out.append(held.popleft()[1])
                self.counters['released_on_timeout'] += 1
            elif len(held) > self.max_held:
                out.append(held.popleft()[1])
                self.counters['released_on_overflow'] += 1
            else:
                break
        return out
