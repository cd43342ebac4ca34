"""The sensor ECU's free-running microsecond timer mapped onto the receiver's clock (ROS-free).

:class:`SensorTimer` (offset and drift from a lower envelope of the receive delays, the frames'
send-tick model, wrap handling, restarts), for the pulse frames of ``config/can/backlash.dbc``
(:class:`~backlash_common.can_codec.PulseFrameStream` uses one per stream); its lower envelope is
:class:`_Envelope`, kept up to date with Andrew's monotone chain. Split from
:mod:`backlash_common.can_codec` (past 1000 lines); that module re-exports :class:`SensorTimer`.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence

__all__ = ['MAX_DRIFT', 'SensorTimer']

#: largest rate difference of an ECU timer against the receiver's clock the mapping believes (-): 500
#: ppm, past two crystals' tolerances (about 100 ppm each, temperature and ageing included); a steeper
#: fitted slope is a sender falling behind, not a clock
MAX_DRIFT = 5e-4


def _turn(p: tuple, q: tuple, r: tuple) -> float:
    """Cross product of (q - p) and (r - p): > 0 if p, q, r turn left (convex from below)."""
    return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])


def _lower_hull(points: Sequence[tuple]) -> list:
    """Indexes into ``points`` (in increasing x) of their lower convex hull (Andrew's monotone chain)."""
    hull: list = []
    for i, p in enumerate(points):
        while len(hull) >= 2 and _turn(points[hull[-2]], points[hull[-1]], p) <= 0:
            hull.pop()
        hull.append(i)
    return hull


class _Envelope:
    """Lower envelope of (x, y) samples: a line under them, from the minima of windows of ``window`` in x.

    The minimum of each window (relative to the current slope) is kept (the last ``windows`` of them);
    the line is the edge of their lower convex hull over their mean x (of all lines under every minimum,
    the one closest to them on average: the LP solution of lower-envelope clock fitting), refitted at the
    end of each window. A sample below the line lowers it at once. x increases (nearly) monotonically.

    The hull is kept up to date as minima come and go (a new one pops the vertices it hides; the
    oldest leaving, always a vertex, exposes at most the points up to the next vertex, and only those
    are gone through again), so a refit costs the hull's few vertices, not the ``windows`` minima: the
    full rebuild cost 0.26 ms per refit at 400 minima, three envelopes per pulse stream every 50 ms.
    A minimum to the left of the one before (x went back) makes the kept points unordered: until it
    has left, each refit rebuilds the hull from all of them, as the chain would.
    """

    __slots__ = ('_window', '_windows', '_pts', '_hull', '_sum_x', '_unordered', 'a', 'b', '_start', '_min',
                 '_max_b')

    def __init__(self, window: float, windows: int, max_slope: float = math.inf):
        self._window = float(window)
        self._windows = max(1, int(windows))
        self._max_b = float(max_slope)  # |b| at most this: the physical drift bound (the LP optimum under it)
        self._pts: list = []            # the kept minima, oldest first
        self._hull: list = []           # indexes into _pts of their lower hull
        self._sum_x = 0.0
        self._unordered = 0             # kept minima whose x is below their predecessor's
        self.a = 0.0
        self.b = 0.0
        self._start = 0.0
        self._min = (0.0, 0.0)

    def __call__(self, x: float) -> float:
        return self.a + self.b * x

    def add(self, x: float, y: float) -> None:
        residual = y - (self.a + self.b * x)
        if residual < 0:
            self.a += residual
        if x - self._start >= self._window:
            self._push(self._min)
            self._start = x
            self._min = (x, y)
            self._fit()
        elif y - self.b * x < self._min[1] - self.b * self._min[0]:
            self._min = (x, y)

    def _push(self, p: tuple) -> None:
        pts = self._pts
        if len(pts) == self._windows:
            self._drop_oldest()
        hull = self._hull
        if pts and p[0] < pts[-1][0]:
            self._unordered += 1
        pts.append(p)
        self._sum_x += p[0]
        while len(hull) >= 2 and _turn(pts[hull[-2]], pts[hull[-1]], p) <= 0:
            hull.pop()
        hull.append(len(pts) - 1)

    def _drop_oldest(self) -> None:
        pts, hull = self._pts, self._hull
        unordered = self._unordered     # the hull is the chain of unordered points: rebuilt
        old = pts.pop(0)
        self._sum_x -= old[0]
        if pts and pts[0][0] < old[0]:
            self._unordered -= 1
        if unordered or len(hull) < 2 or hull[0] != 0:
            self._hull = _lower_hull(pts)
            self._sum_x = math.fsum(p[0] for p in pts)
            return
        # the points up to the next vertex, then the rest of the hull as it was
        upto = hull[1] - 1
        self._hull = _lower_hull(pts[:upto + 1]) + [i - 1 for i in hull[2:]]

    def _fit(self) -> None:
        pts, m = self._pts, self._min
        if self._unordered:
            points = pts + [m]
            hull = [points[i] for i in _lower_hull(points)]
        else:
            points = None
            idx = self._hull
            k = len(idx)
            while k >= 2 and _turn(pts[idx[k - 2]], pts[idx[k - 1]], m) <= 0:
                k -= 1
            hull = [pts[i] for i in idx[:k]] + [m]
        if len(hull) >= 2:
            mean_x = (self._sum_x + m[0]) / (len(pts) + 1)
            for p, q in zip(hull, hull[1:]):
                if q[0] >= mean_x:
                    break
            if q[0] > p[0]:
                self.b = max(-self._max_b, min(self._max_b, (q[1] - p[1]) / (q[0] - p[0])))
        b = self.b
        # the lowest point under slope b is a vertex of the lower hull (of all of them if unordered)
        self.a = min(p[1] - b * p[0] for p in (hull if points is None else points))


class SensorTimer:
    """Map the sensor ECU's free-running microsecond timer onto the receiver's clock.

    Model: ``receive_ns = 1000 * ecu_us + d(ecu_us) + delay``, with the clock
    difference ``d`` linear in the ECU time (offset and drift) and ``delay``
    the time from the edge to its frame's receive stamp: the wait for the
    ECU's next send tick (uniform in [0, 1 ms) when edges are sparse, in
    [0, edge spacing) when dense) plus the bus delay (>= ``min_delay_ns``).

    Lower envelope: a frame is never received before its edge happened, so
    the smallest delays bound the offset from above. The samples are cut into
    windows of ``window_s`` of ECU time; the minimum of each window is kept
    (the last ``windows`` of them); the line is the edge of their lower convex
    hull over their mean ECU time, refitted at the end of each window; a new
    sample below the line lowers it at once. Without counters this line is
    the mapping (the policy so far).

    Tick model (``update(..., counter)``, as :class:`PulseFrameStream` does
    with the AliveCounter): the frames go out every ``tick_ns``, so the
    receive times split into the send tick grid (tick index from the counter
    step and the receive-time step; a lower envelope of receive time minus
    index times period: the grid plus the shortest bus delay, with its own
    drift) and the bus delay. The delay from an edge to the grid tick of its
    frame has no bus jitter: its lower edge bounds the offset from above, and
    (an edge is never older than the previous tick) its upper edge minus one
    period from below. The mapping is the middle of the delays' range widened
    to ``w``, the unbiased width estimate of a uniform range (``tick_ns`` when
    edges are sparse, the edge spacing when dense), never below the lower
    bound. A sample whose grid delay is past the lower edge by a period or
    more (lost previous frame, grid error) is kept off the upper edge
    (``late`` counts them).

    ``ready``: at least ``ready_samples`` samples and ``ready_s`` of ECU time
    since the (re)start (the drift needs time) and, in the tick model,
    ``uncertainty_ns <= ready_ns`` (which does not include the drift's error). Consumers may hold until
    then; :meth:`to_receiver_ns` answers from the first sample on. Measured
    (tests/test_can_codec.py, 50 ppm drift, bus jitter, 1 % spikes of 1-5 ms,
    a wrap): 500 edges/s within 3 us after 2 s; 40 edges/s within 135 us after
    2 s and 12 us after 10 s (the drift is the limit: a few samples per window
    leave the hull slope noisy for the first seconds); every frame with edges
    (3000/s, no counter) within 14 us after 10 s.

    A sample more than ``reset_ns`` below the line (the ECU timer jumped
    forward), or ``reset_samples`` consecutive samples more than
    ``reset_ns`` above it (it jumped back: a restart), restarts the
    estimate from that sample (``resets`` counts it).

    Parameters
    ----------
    window_s : float, optional
        Window of ECU time per envelope point (s). Default 0.05.
    windows : int, optional
        Windows kept for the drift fit. Default 400 (20 s).
    min_delay_ns : int, optional
        Smallest edge-to-receive-stamp latency (ns), subtracted (e.g. a frame's
        wire time, ~0.23 ms at 500 kbit/s). Default 0.
    reset_ns : int, optional
        Residual that restarts the estimate (ns). Default 0.2 s.
    reset_samples : int, optional
        Consecutive high residuals that restart it. Default 20.
    wrap_bits : int, optional
        Width of the ECU timer. Default 32 (wraps after 71.6 min).
    tick_ns : int, optional
        Send period of the frames (ns), tick model. Default 1 ms.
    counter_bits : int, optional
        Width of the frame counter, tick model. Default 4 (AliveCounter).
    ready_samples, ready_ns, ready_s : optional
        :attr:`ready` thresholds. Defaults 50 samples, 20 us, 2 s.
    max_drift : float, optional
        Largest rate difference of the two clocks (-), within (0, 0.1]: the fitted drift of the edges
        and of the send tick grid stays within it. Default :data:`MAX_DRIFT` (500 ppm). A sender whose
        frames fall behind (a loaded HIL plant, its lag growing tens of ms a second) looks like a clock
        running slow by percents to a free fit: the grid's slope came out at 52 us per 1 ms tick, its
        line 30 ms past the frames' send ticks, and 600 engine edges were moved behind batch horizons.
    """

    def __init__(self, window_s: float = 0.05, windows: int = 400, min_delay_ns: int = 0,
                 reset_ns: int = 200_000_000, reset_samples: int = 20, wrap_bits: int = 32,
                 tick_ns: int = 1_000_000, counter_bits: int = 4, ready_samples: int = 50,
                 ready_ns: int = 20_000, ready_s: float = 2.0, max_drift: float = MAX_DRIFT):
        self._window_us = float(window_s) * 1e6
        self._windows = int(windows)
        self._min_delay = int(min_delay_ns)
        self._reset_ns = float(reset_ns)
        self._reset_samples = int(reset_samples)
        self._modulus = 1 << int(wrap_bits)
        self._half = self._modulus >> 1
        self._tick_ns = int(tick_ns)
        if self._tick_ns <= 0:
            raise ValueError(f'SensorTimer: tick_ns must be > 0, got {tick_ns!r}')
        self._counter_mod = 1 << int(counter_bits)
        self._max_drift = float(max_drift)
        if not 0.0 < self._max_drift <= 0.1:
            raise ValueError(f'SensorTimer: max_drift must be within (0, 0.1], got {max_drift!r}')
        self._ready_samples = int(ready_samples)
        self._ready_ns = float(ready_ns)
        self._ready_us = float(ready_s) * 1e6
        #: samples fed, estimate restarts, samples above the tick interval (late frames) kept off the upper edge
        self.samples = 0
        self.resets = 0
        self.late = 0
        self._start()

    def _start(self) -> None:
        self._last_raw: Optional[int] = None
        self._last_us = 0          # unwrapped ECU time of the latest sample (us)
        self._e0 = 0               # unwrapped ECU time of the reference sample (us)
        self._d0 = 0               # tick_ns - 1000 * ecu_us at the reference (ns)
        self._r0 = 0               # receive time of the reference sample (ns)
        self._x = 0.0              # x of the latest sample
        self._n = 0                # samples since the (re)start
        self._high = 0
        self._tick: Optional[int] = None   # tick mode (counters given): the send period (ns); else None
        self._m = 0                # tick index of the latest sample, its counter, receive time and ECU time
        self._c = 0
        self._r = 0
        self._e = 0
        # lines in x = e - e0 (us), y = d - d0 (ns): the lower edge of d, and (tick mode) the lower edge of -d
        # the offset line's and the grid's slopes within the drift bound: ns per us, ns per tick (the upper
        # edge's slope is no drift: it converges slowly, from the delays' maxima, 1 % at 0.5 s)
        self._low = _Envelope(self._window_us, self._windows, 1000.0 * self._max_drift)
        self._up = _Envelope(self._window_us, self._windows)
        # tick mode: receive time - r0 - m * tick_ns over the tick index m (the send tick grid plus the
        # shortest bus delay)
        self._grid = _Envelope(self._window_us * 1000.0 / self._tick_ns, self._windows,
                               self._tick_ns * self._max_drift)

    @property
    def ready(self) -> bool:
        """True once the estimate is usable: enough samples and (tick model) a small uncertainty."""
        if self._last_raw is None or self._n < self._ready_samples or self._x < self._ready_us:
            return False
        return self._tick is None or self.uncertainty_ns <= self._ready_ns

    @property
    def uncertainty_ns(self) -> float:
        """Error scale of the offset estimate at the latest sample (ns); ``inf`` without the tick model.

        The smaller of half the interval the offset is known to lie in (between the upper edge of the
        tick-to-edge delays minus a tick period and their lower edge) and twice the expected gap between
        the lower edge and the offset (the delays' range over the number of samples).
        """
        if self._last_raw is None or self._tick is None:
            return math.inf
        low, high = self._low(self._x), -self._up(self._x)
        n = self._n
        return max(0.0, min(low - (high - self._period()), 2.0 * (high - low) / max(n - 1, 1)))

    def _line(self, x: float) -> float:
        """The offset line at x: the lower edge (no tick model), else the estimate between the edges."""
        low = self._low(x)
        if self._tick is None:
            return low
        high = -self._up(x)
        p = self._period()
        n = self._n
        # the delays are uniform over [0, w): w = p for sparse edges, the edge spacing when denser; w from
        # their range (unbiased), at most p; the offset is then the middle of the range widened to w, and
        # never below high - p (an edge is never older than the previous send tick)
        w = p if n < 2 else min(p, (high - low) * (n + 1) / (n - 1))
        return max(high - p, (low + high - w) / 2.0)

    def _period(self) -> float:
        return self._tick + self._grid.b

    @property
    def drift(self) -> float:
        """Estimated rate of the receiver clock against the ECU timer, minus 1 (-, 1e-6 = 1 ppm)."""
        return self._low.b / 1000.0

    def unwrap(self, ecu_us: int) -> int:
        """Unwrapped ECU time (us) of a raw timer value, the nearest to the latest sample's."""
        if self._last_raw is None:
            return int(ecu_us) % self._modulus
        delta = (int(ecu_us) - self._last_raw + self._half) % self._modulus - self._half
        return self._last_us + delta

    def update(self, ecu_us: int, receive_ns: int, counter: Optional[int] = None) -> None:
        """One sample: an ECU timer value and the receive time of the frame carrying it.

        Parameters
        ----------
        ecu_us : int
            Raw ECU timer value (us, 0 .. 2**wrap_bits - 1), e.g. LastEdgeTime.
        receive_ns : int
            Receive time of its frame on the receiver's clock (ns).
        counter : int, optional
            The frame's AliveCounter (mod ``2**counter_bits``, +1 per send tick): the tick model. Give it
            for every sample or for none (until a restart).
        """
        e = self.unwrap(ecu_us)
        first = self._last_raw is None
        if first or e >= self._last_us:
            self._last_raw = int(ecu_us) % self._modulus
            self._last_us = e
        self.samples += 1
        r = int(receive_ns)
        if first:
            self._reference(e, r, counter)
            return
        if (counter is None) != (self._tick is None):
            raise ValueError('SensorTimer: give the counter with every sample or with none')
        s = self._send_tick(r, counter, e)
        x = float(e - self._e0)
        y = float(s - 1000 * e - self._d0)
        residual = y - self._low(x)
        if residual < -self._reset_ns or self._high >= self._reset_samples:
            self.resets += 1
            self._start()
            self._last_raw, self._last_us = int(ecu_us) % self._modulus, e
            self._reference(e, r, counter)
            return
        self._high = self._high + 1 if residual > self._reset_ns else 0
        self._n += 1
        self._x = max(self._x, x)
        self._low.add(x, y)
        if self._tick is not None:
            # the edge came after the previous send tick: a delay past a period is a late frame, not a bound
            if y - self._low(x) < self._period():
                self._up.add(x, -y)
            else:
                self.late += 1

    def _reference(self, e: int, r: int, counter: Optional[int]) -> None:
        self._e0, self._r0, self._d0 = e, r, r - 1000 * e
        if counter is not None:
            self._tick = self._tick_ns
            self._m, self._c, self._r, self._e = 0, int(counter) % self._counter_mod, r, e
        self._n = 1
        self._x = 0.0
        self._low.add(0.0, 0.0)
        if self._tick is not None:
            self._grid.add(0.0, 0.0)
            self._up.add(0.0, 0.0)

    def _send_tick(self, r: int, counter: Optional[int], e: int) -> float:
        """Receive time -> its frame's send tick (plus the shortest bus delay), on the receiver clock.

        The tick index advances by the counter step plus the whole counter periods that fit the ECU time
        step of the two samples' edges best: the latest edge of a frame lies within the tick before its
        send tick, so the edge step is within a tick of the ticks elapsed, whatever the frames' delays
        (the receive time step, used before, picked a wrong number of counter periods whenever two
        frames' delays differed by more than half a counter period: a receiver stalled for 8 ms or more
        put a step into the grid, read as a drift of -1000 ppm and more).
        """
        if self._tick is None:
            return float(r)
        g = self._grid
        c = int(counter) % self._counter_mod
        dc = (c - self._c) % self._counter_mod
        steps = (e - self._e) * 1000.0 / self._tick
        self._m += dc + self._counter_mod * round((steps - dc) / self._counter_mod)
        self._c, self._r, self._e = c, r, e
        m = float(self._m)
        g.add(m, float(r - self._r0) - m * self._tick)
        return self._r0 + m * self._tick + g(m)

    def tick_ns(self, counter: int, receive_ns: int) -> Optional[int]:
        """Receiver-clock time (ns) of the send tick of a frame after the latest sample (tick model).

        The frame's tick index is the latest sample's plus its AliveCounter step, plus the whole counter
        periods that fit its receive time step (frames held up and delivered in a burst keep their
        counter steps, so their ticks stay where the ECU sent them). None without the tick model or a
        sample. The edges of later frames lie after this time: the horizon of what the frames so far
        tell (a frame without a new edge says there was none up to its send tick). A frame whose
        receive step is off its tick step by half a counter period (8 ms) or more -- held up that long
        with no new edge since the latest sample -- is placed whole counter periods off (the bridge
        caps its horizon at the receive time; a frame with a new edge is itself the latest sample).
        """
        if self._tick is None or self._last_raw is None:
            return None
        mod = self._counter_mod
        dc = (int(counter) - self._c) % mod
        steps = (int(receive_ns) - self._r) / self._tick
        return self.tick_time_ns(self._m + dc + mod * max(0, round((steps - dc) / mod)))

    @property
    def tick_index(self) -> Optional[int]:
        """Tick index of the latest sample's frame (-, 0 at the (re)start's reference); None without the
        tick model or a sample. A receiver that counts the frames after it (their AliveCounter steps)
        knows a later frame's index exactly, held up or not: :meth:`tick_time_ns` gives its send tick."""
        if self._tick is None or self._last_raw is None:
            return None
        return self._m

    def tick_time_ns(self, m: int) -> int:
        """Receiver-clock time (ns) of send tick ``m`` (:attr:`tick_index` counting); tick model only.

        Raises
        ------
        RuntimeError
            No tick model or no sample yet.
        """
        if self._tick is None or self._last_raw is None:
            raise RuntimeError('SensorTimer: no tick model or no sample yet')
        x = float(m)
        return round(self._r0 + x * self._tick + self._grid(x))

    def to_receiver_ns(self, ecu_us: int) -> int:
        """Receiver-clock time (ns) of an ECU timer value (raw, wrapping; near the latest sample's).

        Raises
        ------
        RuntimeError
            No sample fed yet.
        """
        if self._last_raw is None:
            raise RuntimeError('SensorTimer: no sample yet')
        e = self.unwrap(ecu_us)
        x = float(e - self._e0)
        return 1000 * e + self._d0 + round(self._line(x)) - self._min_delay
