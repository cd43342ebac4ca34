"""Tooth angles from CAN pulse frames: an edge COUNT at the time of its latest edge (ROS-free core).

On CAN (issue 11, ``config/can/backlash.dbc``) the sensor ECU sends every
1 ms ``EdgeCount`` (cumulative real edges, 16 bit, wrapping) and
``LastEdgeTime`` (the time of the latest of them). Each frame with new edges
therefore gives the exact count at one exact time (one *stamped* edge); the
other edges of the millisecond are counted but carry no time. Unlike
:class:`~backlash_estimator.pulses.PulseDecoder` (every edge stamped, teeth
counted from the timing), the count here is authoritative: no edge can be
lost or spurious in between, so the angle of a stamped edge follows from its
count alone, exactly, at any speed:

    theta = 2 pi n / N                                          (Paper VI eq. 8)

with N the teeth per revolution *including* the missing ones and n the tooth
index, the missing teeth of a 60-2 wheel counted too (as ``PulseDecoder``
does: the edge after the gap lies ``missing + 1`` pitches after the one
before it).

- Wheel without missing teeth: ``n = count - count0``, ``count0`` the count
  of the first frame (its edge has angle 0). Exact from the first frame on.
- Wheel with missing teeth (60-2 engine): the count counts real edges only
  (58 per revolution); the angle of an edge depends on where it sits
  relative to the gap, i.e. on the *phase* ``count_at_gap`` (the count of
  an edge right after the gap, tooth 0). With it,
  ``k = count - count_at_gap``,
  ``n = N * floor(k / (N - missing)) + k mod (N - missing)``.

Synchronisation policy (``missing > 0``)
----------------------------------------
The phase can only be seen from the timing of *single-step* frames: a frame
whose count is one more than the previous stamped edge's, so both edges of
the interval are stamped and consecutive. That needs a low speed (fewer
than one edge per frame: engine start or idle, 800 rpm = 773 edges/s on a
60-2 wheel), as a real crank-angle decoder needs a synchronisation phase
before it can run the engine. Four stamped edges with counts
``c-2, c-1, c, c+1`` (three single steps, intervals d1, d2, d3) are tested:

    r = d2 / ((missing + 1) (d1 + d3) / 2)

is the ratio of the middle interval to ``missing + 1`` pitches predicted
from its neighbours (their mean: linear in the pitch, so robust to a
constant acceleration; a gap-free middle interval gives r ~ 1 / (missing +
1), or less when a neighbour is the gap). ``|r - 1| <= gap_tolerance``
(default 0.25) marks the gap between ``c - 1`` and ``c``: edge c is tooth 0.

- Before the phase is known the decoder outputs NOTHING for such a wheel;
  the stamped edges dropped are counted in ``waiting_for_sync``. The first
  gap found (``gaps_found``) synchronises: edges ``c`` and ``c + 1`` are
  returned at once (``c`` at angle 0; after a phase was dropped, at the
  angle the count gives from the last returned edge), every later edge as
  it comes.
- Synchronised, every four-edge single-step pattern is checked against the
  phase: a gap where the phase says tooth 0 is counted in ``gaps_found``; a
  gap-shaped interval elsewhere re-anchors the phase at once on it, and a
  gap-free interval where the phase expects the gap drops the phase (wait
  for the next gap); both are counted in ``resyncs``. Edges already
  returned are not corrected (the check needs the edge after the interval,
  so edge ``c`` was returned with the old phase); after a re-anchoring the
  angles from ``c + 1`` on are consistent again with those before ``c``
  (``c`` itself stays ``missing`` pitches short), so the angle stays
  increasing and in step with the shaft.
- At high speed (several edges per frame) there is nothing to check: the
  count alone carries the angle, as long as no edge count is lost. A
  re-based count stream (``PulseFrameStream.resyncs`` grew: edges unknown)
  breaks the phase: call :meth:`CountedPulseDecoder.reset`.

Counts: the input count may be already unwrapped (``PulseEvent.count``) or
the raw 16-bit ``EdgeCount``: steps are taken modulo ``2**count_bits`` by
the half-range rule (a step of ``2**(count_bits - 1)`` or more modulo the
wrap is a count that went backwards: dropped, counted). Direction: the
sensors are direction-blind, the angle always increases.
"""
from __future__ import annotations

import math
import numbers
from typing import Optional

__all__ = ['CountedPulseDecoder', 'COUNTED_COUNTER_KEYS']

TWO_PI = 2.0 * math.pi

#: Keys of :attr:`CountedPulseDecoder.counters`.
COUNTED_COUNTER_KEYS = ('accepted', 'count_backwards', 'duplicates', 'stamp_backwards', 'invalid',
                        'gaps_found', 'resyncs', 'waiting_for_sync', 'wraps', 'gap_checks_ignored')


class CountedPulseDecoder:
    """Online decoder of (edge count, stamp of the latest edge) pairs into tooth angles.

    Feed one :meth:`push` per pulse frame that carries new edges; it returns
    ``(stamp_ns, angle_rad)`` of the stamped edges whose angle is known,
    angle cumulative and increasing (see the module notes for the gap
    synchronisation of a wheel with missing teeth).

    Parameters
    ----------
    teeth : int
        Teeth per revolution including the missing ones (-): 60 (engine), 48 (ABS wheel).
    missing_teeth : int
        Missing teeth (-): 2 on the 60-2 engine wheel, 0 on the ABS wheel.
    sensor : str
        Sensor name, for messages and diagnostics.
    timer_resolution : float
        Stamp resolution (s), informative (the decoder works on differences); 1e-6 for
        ``LastEdgeTime``.
    count_bits : int
        Width of the sensor's edge counter (bits): 16 for ``EdgeCount``.
    gap_tolerance : float
        Largest ``|r - 1|`` of a gap-shaped interval (-), in (0, 0.5); see the module notes.
    confirm : int
        Checks in a row that must contradict the phase (the gap found elsewhere, at the same place
        each time, or missing where the phase puts it) before it is moved (re-anchored on the gap
        found) or dropped (-); fewer are counted in ``gap_checks_ignored``. Default 3.

    Attributes
    ----------
    counters : dict of str to int
        ``accepted`` edges returned; ``count_backwards`` frames whose count went back (dropped);
        ``duplicates`` frames without a count step (dropped: no new edge); ``stamp_backwards``
        frames with new edges but a stamp not after the previous one (edges counted, no angle
        returned); ``invalid`` non-integer counts or stamps; ``gaps_found`` gap-shaped intervals
        recognised (the synchronising one and each confirmation); ``resyncs`` mismatches of the
        phase with an observed interval; ``waiting_for_sync`` stamped edges dropped for want of a
        phase (net: an edge returned later by the synchronising frame is not counted); ``wraps``
        counter wraps crossed (multiples of ``2**count_bits`` passed, also by an unwrapped count).
    """

    def __init__(self, teeth: int, missing_teeth: int = 0, sensor: str = '', timer_resolution: float = 0.0,
                 count_bits: int = 16, gap_tolerance: float = 0.25, confirm: int = 3):
        teeth, missing = int(teeth), int(missing_teeth)
        if teeth < 3 or not 0 <= missing < teeth - 2:
            raise ValueError(f'{sensor or "pulse"} counted decoder: invalid tooth count {teeth}-{missing}')
        if not 2 <= int(count_bits) <= 64:
            raise ValueError(f'counted decoder: count_bits must be in [2, 64], got {count_bits!r}')
        if not 0 < gap_tolerance < 0.5:
            raise ValueError(f'counted decoder: gap_tolerance must be in (0, 0.5), got {gap_tolerance!r}')
        if not (math.isfinite(timer_resolution) and timer_resolution >= 0):
            raise ValueError(f'counted decoder: timer_resolution must be >= 0, got {timer_resolution!r}')
        self.teeth = teeth
        self.missing = missing
        self.present = teeth - missing
        self.pitch = TWO_PI / teeth
        self.sensor = sensor
        self.timer_resolution = float(timer_resolution)
        self.gap_tolerance = float(gap_tolerance)
        if isinstance(confirm, bool) or not isinstance(confirm, int) or confirm < 1:
            raise ValueError(f'counted decoder: confirm must be an integer >= 1, got {confirm!r}')
        self.confirm = confirm
        self._modulus = 1 << int(count_bits)
        self._half = self._modulus >> 1
        self.counters = {k: 0 for k in COUNTED_COUNTER_KEYS}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the count reference, the phase and the interval history; counters are kept."""
        self._raw: Optional[int] = None     # last count as given, reduced modulo the wrap (-)
        self._c = 0                         # unwrapped count of the last frame (-)
        self._t: Optional[int] = None       # stamp of the last stamped edge (ns)
        self._hist: list = []               # last (count, stamp ns) of consecutive single steps, at most 4
        self._anchor: Optional[int] = None  # count of a tooth-0 edge (None: no phase yet)
        self._anchor_angle = 0.0            # its angle (rad)
        self._last_angle: Optional[float] = None
        self._last_count = 0                # unwrapped count of the last returned edge (-)
        self._contra = 0                    # consecutive checks against the phase, all alike
        self._cand: Optional[int] = None    # their finding: the gap's count modulo the real teeth, or None

    @property
    def synchronised(self) -> bool:
        """True when the angle of a count is known (always after the first frame without missing teeth)."""
        return self._anchor is not None

    @property
    def last_count(self) -> Optional[int]:
        """Unwrapped count of the last frame (-), None before any."""
        return None if self._raw is None else self._c

    @property
    def last_angle(self) -> Optional[float]:
        """Angle of the last returned edge (rad), None before any."""
        return self._last_angle

    @property
    def next_angle(self) -> Optional[float]:
        """Angle of the next real tooth after the last returned edge (rad), None before any.

        One pitch on, ``missing + 1`` pitches after the tooth before the gap: the bound of
        :meth:`~backlash_estimator.prefilter.EventPrefilter.edge`'s ``next_angle``.
        """
        if self._last_angle is None or self._anchor is None:
            return None
        return self.angle_of(self._c + 1)

    def tooth_index(self, count: int) -> Optional[int]:
        """Index within the revolution (0 = the tooth after the gap) of an unwrapped count (-), None if unsynced."""
        if self._anchor is None:
            return None
        return (int(count) - self._anchor) % self.present

    def angle_of(self, count: int) -> Optional[float]:
        """Cumulative angle (rad) of the edge with unwrapped count ``count``, None if unsynced."""
        if self._anchor is None:
            return None
        k = int(count) - self._anchor
        return self._anchor_angle + self.pitch * (self.teeth * (k // self.present) + k % self.present)

    # ------------------------------------------------------------------ public
    def push(self, count: int, stamp_ns: int) -> list[tuple[int, float]]:
        """Decode one pulse frame with new edges.

        Parameters
        ----------
        count : int
            The sensor's cumulative edge count at the stamped edge (-), unwrapped or wrapping at
            ``2**count_bits``.
        stamp_ns : int
            Time of that edge (ns), on the receiver's clock (e.g. ``PulseEvent.stamp_ns``).

        Returns
        -------
        list of (int, float)
            ``(stamp_ns, angle_rad)`` oldest first: usually the frame's edge alone; empty while
            waiting for the gap synchronisation or for a rejected frame; two edges on the frame
            that completes the synchronisation. Never raises on data.
        """
        if not _is_int(count) or not _is_int(stamp_ns):
            self.counters['invalid'] += 1
            return []
        count, stamp = int(count), int(stamp_ns)
        raw = count % self._modulus
        c = self.counters
        if self._raw is None:
            self._raw, self._c = raw, count
            self._t = stamp
            self._hist = [(count, stamp)]
            if self.missing == 0:
                self._anchor, self._anchor_angle = count, 0.0
                return self._emit([], stamp, count)
            c['waiting_for_sync'] += 1
            return []
        step = (raw - self._raw) % self._modulus
        if step == 0:
            c['duplicates'] += 1
            return []
        if step >= self._half:
            c['count_backwards'] += 1
            return []
        if self._raw + step >= self._modulus:
            c['wraps'] += 1
        self._raw = raw
        self._c += step
        n = self._c
        if stamp <= self._t:
            c['stamp_backwards'] += 1
            self._hist = []
            return []
        self._t = stamp
        if step == 1 and self._hist and self._hist[-1][0] == n - 1:
            self._hist.append((n, stamp))
            del self._hist[:-4]
        else:
            self._hist = [(n, stamp)]
        out: list = []
        if self.missing and len(self._hist) == 4:
            self._check_gap(out)
        if self._anchor is None:
            c['waiting_for_sync'] += 1
            return out
        return self._emit(out, stamp, n)

    # ------------------------------------------------------------------ internals
    def _emit(self, out: list, stamp: int, n: int) -> list:
        angle = self.angle_of(n)
        out.append((stamp, angle))
        self._last_angle = angle
        self._last_count = n
        self.counters['accepted'] += 1
        return out

    def _check_gap(self, out: list) -> None:
        """Test the middle interval of the last four single-step edges against the phase."""
        (_, t0), (_, t1), (c2, t2), (_, t3) = self._hist
        d1, d2, d3 = t1 - t0, t2 - t1, t3 - t2
        r = d2 / (0.5 * (self.missing + 1) * (d1 + d3))
        gap = abs(r - 1.0) <= self.gap_tolerance
        c = self.counters
        if self._anchor is None:
            if gap:                          # synchronise: c2 is tooth 0; return c2 now, c2 + 1 next
                c['gaps_found'] += 1
                c['waiting_for_sync'] -= 1   # c2 was counted waiting at its frame
                self._anchor, self._anchor_angle = c2, 0.0
                if self._last_angle is not None:     # after a lost phase: continue from the last edge
                    self._anchor_angle = self._last_angle - self.angle_of(self._last_count)
                self._emit(out, t2, c2)
            return
        at_gap = self.tooth_index(c2) == 0
        if gap and at_gap:
            c['gaps_found'] += 1
            self._contra, self._cand = 0, None
            return
        if not gap and not at_gap:
            return
        # evidence against the phase. The count is authoritative (no edge is lost between frames), so
        # a phase once found is wrong only if the synchronising gap was a false one; one contradicting
        # check is more often a stamp error (a sensor timer not yet converged, a late frame: measured on
        # a HIL run, an isolated miss dropped the phase and the engine angle was lost for 8600 edges at
        # a speed with no single steps to find it again). Act after `confirm` in a row.
        # (a wrong phase shows both ways each revolution: the gap seen elsewhere, always at the same
        # place, and none where the phase puts it; a gap seen at another place restarts the tally)
        if gap:
            cand = c2 % self.present
            if self._cand is not None and cand != self._cand:
                self._contra = 0
            self._cand = cand
        self._contra += 1
        if self._contra < self.confirm:
            c['gap_checks_ignored'] += 1
            return
        self._contra, self._cand = 0, None
        c['resyncs'] += 1
        if gap:                              # the gap is elsewhere: re-anchor on it
            c['gaps_found'] += 1
            # c2 was returned one pitch after c2 - 1 under the old phase; from c2 + 1 on the angles
            # are again consistent with the edges before c2 (c2 itself stays missing pitches short)
            self._anchor_angle = self._last_angle + self.missing * self.pitch
            self._anchor = c2
        else:                                # the phase expects the gap, the intervals are one pitch
            self._anchor = None


def _is_int(x) -> bool:
    """True for an integral value (int or numpy integer), not bool."""
    return type(x) is int or (isinstance(x, numbers.Integral) and not isinstance(x, bool))  # int: the fast path
