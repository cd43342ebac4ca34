"""Tooth-edge decoding: from edge time stamps to shaft angles (ROS-free core).

A tooth-wheel sensor gives one edge per tooth flank (thesis Paper VI §3.3).
The angle of an edge is the count-based angle of eq. 8,

    theta = 2 pi n / N                                          (Paper VI eq. 8)

with N the teeth per revolution *including* the missing ones and n the
cumulative tooth index counted from the first edge, the missing teeth of a
60-2 engine wheel counted too: angles are uniform in tooth pitches, and the
edge after the gap lies ``missing + 1`` pitches after the one before it.

:class:`PulseDecoder` does this online and robustly (gap synchronisation,
lost and spurious edges, duplicate or backward stamps); :func:`decode_offline`
runs it over a whole recording and re-inserts the missing teeth "virtually
... by linear interpolation from the teeth before and after the tooth gap"
(Paper VI §3.3); :func:`quantised_angle` is the count-based angle a
fixed-rate system sees (the "continuous quantized signal" of Paper IV §3.1),
the input of the baseline filter. :func:`count_delta` and
:class:`TimerUnwrapper` handle wrapping hardware counters.

Direction: the sensors are direction-blind (Hall and variable-reluctance
pick-ups give edges turning either way), so the decoded angle ALWAYS
INCREASES, also while the shaft turns backwards; the sign of the motion is
not observable from the edges alone.
"""
from __future__ import annotations

import math
from typing import Iterable, Optional, Sequence

import numpy as np

from .pulse_batch import _as_ns, feed_edges
from .pulse_rules import TWO_PI, EdgeRules, predict_offsets, virtual_edges

__all__ = ['PulseDecoder', 'decode_offline', 'quantised_angle', 'virtual_edges',
           'count_delta', 'TimerUnwrapper', 'COUNTER_KEYS']


#: Keys of :attr:`PulseDecoder.counters`.
COUNTER_KEYS = ('accepted', 'spurious', 'lost', 'duplicates', 'backwards', 'invalid',
                'resyncs', 'gaps', 'restarts', 'deferred', 'virtual', 'lost_in_transport')


def count_delta(prev: int, new: int, bits: int = 32) -> int:
    """Increment of a wrapping hardware counter (e.g. PulseEvents.edge_count).

    Parameters
    ----------
    prev, new : int
        Previous and new counter values (-), in ``[0, 2**bits)`` (other
        values are reduced modulo ``2**bits``).
    bits : int
        Width of the counter (bits); 32 for ``PulseEvents.edge_count``.

    Returns
    -------
    int
        ``(new - prev) mod 2**bits`` (-): the number of counts in between,
        assuming less than one full wrap between the two readings. Compare it
        with ``len(edge_stamps_ns)`` to detect lost messages.
    """
    if bits < 1:
        raise ValueError(f'count_delta: bits must be >= 1, got {bits!r}')
    return (int(new) - int(prev)) % (1 << int(bits))


class TimerUnwrapper:
    """Extends a wrapping raw hardware timer to a monotone 64-bit time base.

    A raw timer counts ns modulo ``wrap_ns`` (e.g. a 32-bit counter of 1 ns
    ticks wraps every 4.29 s). Successive readings are unwrapped by the
    half-range rule: a forward step of less than ``wrap_ns / 2`` (modulo the
    wrap) is taken as forward time, a larger one as a reading that went
    BACKWARDS (out of order) by ``wrap_ns`` minus that step. A backward
    reading is returned as such (its unwrapped value is smaller than the
    previous one, so :class:`PulseDecoder` drops and counts it) and does not
    move the reference. The readings must therefore come at least twice per
    wrap period.

    Parameters
    ----------
    wrap_ns : int
        Wrap period of the raw timer (ns), e.g. ``2**32`` for a 32-bit ns
        counter or ``2**16 * 2000`` for a 16-bit counter of 2 us ticks.
    start_ns : int
        Unwrapped value of a raw reading of 0 before the first wrap (ns).

    Attributes
    ----------
    wraps : int
        Number of forward wraps seen (-).
    counters : dict
        ``'backwards'`` readings and ``'out_of_range'`` raw values (reduced
        modulo the wrap before use).
    """

    def __init__(self, wrap_ns: int, start_ns: int = 0):
        wrap_ns = int(wrap_ns)
        if wrap_ns < 2:
            raise ValueError(f'TimerUnwrapper: wrap_ns must be >= 2, got {wrap_ns!r}')
        self.wrap_ns = wrap_ns
        self._base = int(start_ns)
        self._last_raw: Optional[int] = None
        self._last = None
        self.wraps = 0
        self.counters = {'backwards': 0, 'out_of_range': 0}

    def unwrap(self, raw: int) -> int:
        """Unwrapped time (ns) of one raw reading (ns modulo ``wrap_ns``)."""
        raw = int(raw)
        wrap = self.wrap_ns
        if not 0 <= raw < wrap:
            self.counters['out_of_range'] += 1
            raw %= wrap
        if self._last_raw is None:
            self._last_raw = raw
            self._last = self._base + raw
            return self._last
        d = (raw - self._last_raw) % wrap
        if 2 * d < wrap:                      # forward (possibly across a wrap)
            if raw < self._last_raw:
                self.wraps += 1
            self._last_raw = raw
            self._last += d
            return self._last
        self.counters['backwards'] += 1       # out of order: reference unchanged
        return self._last - (wrap - d)

    def unwrap_array(self, raws: Iterable[int]) -> np.ndarray:
        """Unwrapped times (ns, int64) of a sequence of raw readings, in order."""
        return np.array([self.unwrap(r) for r in raws], dtype=np.int64)


class PulseDecoder(EdgeRules):
    """Online decoder of tooth-edge stamps into angles (Paper VI eq. 8).

    Feed batches of edge stamps (int ns, oldest first, as in
    ``backlash_msgs/PulseEvents.edge_stamps_ns``) to :meth:`push`; it returns
    ``(stamp_ns, angle_rad)`` for every ACCEPTED real edge, with
    ``angle = 2 pi n / teeth`` and n the cumulative tooth index from the
    first edge (n = 0), the missing teeth included. The angle always
    increases: the sensors are direction-blind, a shaft turning backwards
    still advances the decoded angle.

    How an edge is classified
    -------------------------
    The decoder predicts when the next teeth are due from the recent
    accepted edges: a quadratic through three of the last seven (tooth
    index, time) points (linear extrapolation of the tooth period, i.e.
    acceleration is followed; the curvature is limited to a 20 % change of
    the period per pitch). ``T1`` is the predicted time of the next pitch,
    ``r = (t - t_last) / T1`` the elapsed pitches, and for each advance
    ``k = 1 .. missing + 1 + max_lost`` the deviation
    ``dev_k = (t - t_pred(k)) / T1`` (in pitches). Then:

    - ``r < spurious_ratio`` (0.5): a period less than half the predicted
      one cannot be a real tooth (the shaft cannot double its speed within
      one pitch): SPURIOUS edge, dropped, counted.
    - ``r > missing + 1 + max_lost + 0.5``: longer than any gap plus
      ``max_lost`` lost edges: the shaft stood (nearly) still. RESTART: the
      edge is taken as the next tooth (+1 pitch; how far the shaft moved
      while no edge came cannot be known), the period history is cleared and
      the gap synchronisation dropped; counted in ``restarts``.
    - the advance k with the smallest cost ``dev_k**2`` (+ ``sync_penalty``
      if k would land on a missing tooth, see below) is CLEAN if its
      ``|dev_k| <= tolerance`` (0.25 pitch) and k is consistent with the
      synchronisation: accepted at once; ``k - 1`` skipped real teeth are
      LOST edges (counted; the gap's missing teeth are not).
    - otherwise the edge is AMBIGUOUS (e.g. a spurious edge at 0.7 pitch, or
      a real tooth where the synchronisation expects the gap): it is held
      back and decided when the next edge comes (counted in ``deferred``),
      by comparing the cost of "it is real" (its cost plus the next edge's
      cost after it) with "it is spurious" (``spurious_penalty`` plus the
      next edge's cost without it). Only ambiguous edges are delayed, by
      one edge. If no edge follows within 1.5 predicted pitches (see
      ``now_ns`` of :meth:`push`) or on :meth:`flush`, an ambiguous edge
      with ``|dev| < 0.5`` is accepted, otherwise dropped as spurious.

    The angle of an edge follows the elapsed time (k is the number of
    pitches that fit the predicted periods), so a misclassified spurious
    edge never slips the index of later edges; a spurious edge within
    ``tolerance`` of a real tooth cannot be told from it and takes its
    place (the real edge then comes too early and is dropped).

    Gap synchronisation (``missing > 0``)
    -------------------------------------
    A gap shows as an advance of ``missing + 1`` pitches, i.e. a period
    ``missing + 1`` times the predicted (extrapolated, so robust to
    acceleration) one, followed by one of about 1 pitch (the ratio to the
    period that follows). Unsynchronised, the first such advance followed by
    a one-pitch advance synchronises the revolution position (the edge after
    the gap is tooth 0). Synchronised, the decoder expects the gap exactly
    after every ``teeth - missing`` real teeth (the advances are checked
    against the wheel geometry: an advance may only land on a real tooth)
    and counts each gap it crosses in ``gaps``. An edge that would land on
    a missing tooth means the synchronisation is wrong (if it is not a
    spurious edge, see above): counted in ``resyncs``, and the decoder
    re-synchronises at once on a gap-shaped advance seen elsewhere in the
    last revolution (whose "lost" edges are then re-counted as a gap), or
    else at the next gap. A gap-shaped advance elsewhere is counted as
    ``missing`` lost edges until the synchronisation proves it was the gap.

    Start-up (and restart): the first edge is tooth 0 (accepted at once;
    after a restart, the last tooth + 1). The second is held until the
    third (or until ``now_ns`` is two first periods past it, or
    :meth:`flush`), then the two periods decide: a gap-shaped pair (ratio
    ``missing + 1`` +- 0.5) puts the gap in the longer one, else both are
    one pitch. Lost and spurious edges are not detected among these first
    three edges (no period prediction yet); after a restart from standstill
    the first period says little, so a gap there may be misplaced, which
    the synchronisation check corrects within a revolution (the angle may
    then be off by whole pitches against the angle before the standstill).

    Parameters
    ----------
    teeth : int
        Teeth per revolution including the missing ones (-): 60 (engine), 48
        (ABS wheel).
    missing : int
        Missing teeth (-), the last ``missing`` of each revolution: 2 on the
        engine wheel, 0 on the ABS wheel.
    name : str
        Sensor name, for messages and diagnostics.
    timer_resolution : float
        Stamp resolution (s), informative (the decoder works on differences).
    emit_virtual : bool
        Make :meth:`push` also return the re-inserted missing and lost teeth
        (as :meth:`push_all` does, but without the flag).
    tolerance : float
        Largest deviation of a clean edge from the predicted tooth (pitch).
    spurious_ratio : float
        Periods shorter than this fraction of the predicted one are spurious (-).
    max_lost : int
        Largest number of consecutive lost edges told from a standstill (-).
    spurious_penalty, sync_penalty : float
        Costs (pitch^2) of the hypotheses "spurious edge" and "the gap
        synchronisation is wrong" in the decision of ambiguous edges.

    Attributes
    ----------
    counters : dict
        ``accepted`` real edges returned, ``spurious`` edges dropped,
        ``lost`` edges (real teeth skipped), ``duplicates`` (all
        non-increasing stamps, dropped), ``backwards`` (the subset that went
        backwards), ``invalid`` (non-integer or non-finite stamps),
        ``resyncs`` (gap synchronisation found wrong), ``gaps`` (gaps
        crossed and verified), ``restarts`` (after a standstill),
        ``deferred`` (ambiguous edges decided one edge later), ``virtual``
        (teeth re-inserted).
    """

    def __init__(self, teeth: int, missing: int, name: str = '', timer_resolution: float = 0.0,
                 emit_virtual: bool = False, tolerance: float = 0.25,
                 spurious_ratio: float = 0.5, max_lost: int = 3,
                 spurious_penalty: float = 0.1, sync_penalty: float = 0.25):
        teeth, missing = int(teeth), int(missing)
        if teeth < 3 or not 0 <= missing < teeth - 2:
            raise ValueError(f'{name or "pulse"} decoder: invalid tooth count {teeth}-{missing}')
        if not 0 < tolerance < 0.5:
            raise ValueError(f'decoder: tolerance must be in (0, 0.5), got {tolerance!r}')
        if not 0 < spurious_ratio < 1:
            raise ValueError(f'decoder: spurious_ratio must be in (0, 1), got {spurious_ratio!r}')
        if int(max_lost) < 0:
            raise ValueError(f'decoder: max_lost must be >= 0, got {max_lost!r}')
        self.teeth = teeth
        self.missing = missing
        self.present = teeth - missing
        self.name = name
        self.timer_resolution = float(timer_resolution)
        self.emit_virtual = bool(emit_virtual)
        self.tolerance = float(tolerance)
        self.spurious_ratio = float(spurious_ratio)
        self.max_lost = int(max_lost)
        self.spurious_penalty = float(spurious_penalty)
        self.sync_penalty = float(sync_penalty)
        self.kmax = missing + 1 + self.max_lost
        self.counters = {k: 0 for k in COUNTER_KEYS}
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all edges (the next edge is tooth 0 again); counters are kept."""
        self._n = -1                 # cumulative index of the last accepted edge
        self._t: Optional[int] = None  # its stamp (ns)
        self._hist: list = []        # last accepted (n, t_ns float), at most 7
        self._boot: Optional[int] = None  # second edge held at start-up (ns)
        self._pending: Optional[int] = None  # ambiguous edge held back (ns)
        self._pos: Optional[int] = None      # revolution position of the last edge, None: unsynced
        self._cand: Optional[int] = None     # n of an unconfirmed gap-shaped advance (unsynced)
        self._elsewhere: Optional[int] = None  # n of a gap-shaped advance seen while synced
        self._last_in: Optional[int] = None  # last stamp that came in (ns)
        self._out: list = []

    @property
    def synchronised(self) -> bool:
        """True when the revolution position (gap) is known; always True without missing teeth."""
        return self.missing == 0 or self._pos is not None

    @property
    def last_index(self) -> int:
        """Cumulative tooth index of the last accepted edge (-1 before any) (-)."""
        return self._n

    @property
    def last_stamp(self) -> Optional[int]:
        """Stamp of the last accepted edge (ns), None before any."""
        return self._t

    @property
    def next_angle(self) -> Optional[float]:
        """Angle of the next REAL tooth after the last accepted edge (rad).

        One pitch on, or ``missing + 1`` pitches when synchronised and the
        last edge is the tooth before the gap; None before any edge. Used by
        :class:`~backlash_estimator.prefilter.EventPrefilter` to bound its
        prediction while no edge comes.
        """
        if self._n < 0:
            return None
        k = 1
        if self.missing and self._pos is not None and self._pos == self.present - 1:
            k = self.missing + 1
        return TWO_PI * (self._n + k) / self.teeth

    def period_estimate(self) -> Optional[float]:
        """Predicted duration of the next tooth pitch (s), None if unknown."""
        if len(self._hist) < 2:
            return None
        return predict_offsets(self._hist, 1)[0] * 1e-9

    # ------------------------------------------------------------------ public
    def push(self, stamps_ns: Iterable[int], now_ns: Optional[int] = None,
             lost_before: int = 0) -> list[tuple[int, float]]:
        """Decode a batch of edge stamps.

        Parameters
        ----------
        stamps_ns : iterable of int
            Edge stamps (ns), oldest first. Non-increasing stamps are dropped
            and counted, non-integer or non-finite ones too; never raises.
        now_ns : int, optional
            Time up to which the sensor is known to have produced no further
            edge (ns), e.g. the batch header stamp. Lets an ambiguous edge
            be decided when no edge follows it (see the class notes).
        lost_before : int
            Real edges known to be lost in transport just before this batch
            (the sender's cumulative edge count says so, e.g. a lost pulse
            message): the first edge of the batch is placed that many real
            teeth after the last one, gap included, rather than by the
            timing alone (which cannot count 20 lost pitches reliably, and
            calls a long silence a standstill). Counted in
            ``lost_in_transport``.

        Returns
        -------
        list of (int, float)
            ``(stamp_ns, angle_rad)`` of the accepted real edges, oldest
            first (with ``emit_virtual`` the re-inserted teeth too, with
            interpolated stamps).
        """
        out = self.push_all(stamps_ns, now_ns, lost_before)
        if self.emit_virtual:
            return [(s, a) for s, a, _ in out]
        return [(s, a) for s, a, v in out if not v]

    def push_all(self, stamps_ns: Iterable[int], now_ns: Optional[int] = None,
                 lost_before: int = 0) -> list[tuple[int, float, bool]]:
        """As :meth:`push`, with the re-inserted teeth: ``(stamp_ns, angle_rad, virtual)``.

        A virtual tooth (missing tooth of the gap, or a lost edge) gets the
        stamp linearly interpolated (rounded to ns) between the real edges
        before and after it, see :func:`virtual_edges`; it is returned just
        before the real edge after it.
        """
        self._out = out = []
        try:
            seq = list(stamps_ns)
        except TypeError:
            self.counters['invalid'] += 1
            return out
        feed_edges(self, seq, lost_before)
        if now_ns is not None:
            now = _as_ns(now_ns)
            if now is not None:
                self._timeout(now)
        return out

    def flush(self) -> list[tuple[int, float, bool]]:
        """Decide the edges still held back (end of data), as :meth:`push_all` returns them."""
        self._out = out = []
        if self._boot is not None:
            self._boot_decide(None)
        if self._pending is not None:
            self._resolve_alone()
        return out

    def decode_offline(self, stamps: Sequence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Decode a whole recording with this decoder (see :func:`decode_offline`)."""
        stamps_ns = _stamps_to_ns(stamps)
        rows = self.push_all(stamps_ns) + self.flush()
        # virtual stamps exactly (float), not rounded to ns
        t = np.empty(len(rows))
        a = np.empty(len(rows))
        v = np.zeros(len(rows), dtype=bool)
        for j, (s, ang, virt) in enumerate(rows):
            t[j] = s
            a[j] = ang
            v[j] = virt
        # re-interpolate virtual stamps in float from their real neighbours
        idx = np.flatnonzero(v)
        if len(idx):
            real = np.flatnonzero(~v)
            n = np.rint(a * self.teeth / TWO_PI)
            t[idx] = np.interp(n[idx], n[real], t[real])
        return t * 1e-9, a, v

    # ------------------------------------------------------------------ internals
def _stamps_to_ns(stamps) -> list:
    """Integer arrays are ns; floating arrays are seconds (rounded to ns)."""
    arr = np.asarray(stamps)
    if arr.ndim != 1:
        arr = arr.reshape(-1)
    if arr.dtype.kind in 'iu':
        return [int(s) for s in arr]
    if arr.dtype.kind == 'f':
        out = []
        for s in arr:
            out.append(int(round(float(s) * 1e9)) if math.isfinite(s) else float('nan'))
        return out
    return list(arr)


def decode_offline(stamps: Sequence, teeth: int, missing: int = 0, timer_resolution: float = 0.0,
                   **decoder_kwargs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode a whole recording, the missing (and lost) teeth re-inserted.

    The thesis data pre-processing (Paper VI §3.3): angles by eq. 8 and the
    missing teeth "virtually inserted, by linear interpolation from the
    teeth before and after the tooth gap".

    Parameters
    ----------
    stamps : array_like
        Edge stamps: an INTEGER array is in ns (PulseEvents), a FLOATING
        array in seconds (the ``t`` column of ``engine_pulses.csv``).
    teeth, missing : int
        Tooth geometry (-), e.g. 60 and 2.
    timer_resolution : float
        Stamp resolution (s) (informative).
    **decoder_kwargs
        Further :class:`PulseDecoder` parameters.

    Returns
    -------
    t_s : ndarray
        Edge times (s): the raw stamps of the real edges (NOT corrected for
        the floor quantisation; add ``timer_resolution / 2`` for the
        unbiased edge instant), interpolated times of the virtual ones.
    angle : ndarray
        Angles ``2 pi n / teeth`` (rad), starting at 0 at the first edge.
    is_virtual : ndarray of bool
        True for a re-inserted tooth.
    """
    dec = PulseDecoder(teeth, missing, timer_resolution=timer_resolution, **decoder_kwargs)
    return dec.decode_offline(stamps)


def quantised_angle(t: np.ndarray, stamps: Sequence, teeth: int, missing: int = 0,
                    virtual: bool = True) -> np.ndarray:
    """Count-based angle ``2 pi count(t) / N`` sampled at times t (Paper VI eq. 8).

    What a fixed-rate system sees when it samples the edge counter: the
    "continuous quantized signal" of Paper IV §3.1 (Fig. 5, dashed), the
    input of :class:`~backlash_estimator.prefilter_model.QuantizedAngleKF`. It lags
    the true angle by 0 to one pitch (half a pitch on average).

    Parameters
    ----------
    t : array_like
        Sample instants (s).
    stamps : array_like
        Edge stamps (int ns, or float s; see :func:`decode_offline`).
    teeth, missing : int
        Tooth geometry (-).
    virtual : bool
        Count the re-inserted missing teeth at their interpolated instants
        (the thesis pre-processing); False counts the whole gap at the edge
        after it.

    Returns
    -------
    ndarray
        Angle (rad) of the last (real or virtual) tooth at or before each
        instant, 0 before the first edge (the decoded angle starts at 0).
    """
    ts, ang, virt = decode_offline(stamps, teeth, missing)
    if not virtual:
        ts, ang = ts[~virt], ang[~virt]
    t = np.asarray(t, dtype=float)
    if len(ts) == 0:
        return np.zeros_like(t)
    idx = np.searchsorted(ts, t, side='right') - 1
    return np.where(idx >= 0, ang[np.maximum(idx, 0)], 0.0)
