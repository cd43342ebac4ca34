"""The decoder's per-edge loop, with runs of clean engine edges decided at once (numpy).

:meth:`~.pulses.PulseDecoder.push_all` hands its batch to :func:`feed_edges`, which runs
the per-edge rules of :mod:`.pulse_rules` edge by edge -- except where the decoder is
synchronised to the tooth gap with a full history and the batch is long (an offline
replay hands it 65 536 edges at a time). There nearly every edge takes the rules' fast
path (``EdgeRules._fresh``): it lies within half the tolerance of the one tooth expected
next, and is accepted with no other question asked. :func:`clean_run` speculates that
the next edges all do: their tooth indices, gap crossings and histories follow from
that, so the prediction of each (the quadratic of :func:`~.pulse_rules.predict_pitch`)
and its test are array operations -- the same IEEE operations in the same order, on
the same values, so the same decisions to the bit. An edge that fails the test goes
through the per-edge rules, which decide it as always; if they take it as the tooth
speculated, the decisions computed for the edges after it still hold and the run goes
on, otherwise (a spurious, lost or held edge, or a stamp that is not a plain increasing
int) it ends there. Results, counters and state are identical to the per-edge loop's
(``tests/test_pulse_batch.py`` compares them on clean, noisy, lossy and stop-and-go
wheels).

Measured on a simulated 60 s estimation drive (157 112 engine edges, 56 runs): 0.42-0.45 us
an edge here against 1.3-2.6 us edge by edge (BENCHMARKS.md, "Where the replay's time goes").
"""
from __future__ import annotations

import math
from itertools import repeat
from typing import Optional

import numpy as np

from .pulse_rules import TWO_PI, virtual_edges

__all__ = ['feed_edges', 'clean_run', 'BULK_MIN']

#: batches shorter than this go edge by edge (a node's 10 ms message: numpy's call costs
#: would exceed the per-edge path's)
BULK_MIN = 128
#: edges speculated at once: from WINDOW_MIN after a run that ended early, doubled after each whole one
WINDOW_MIN, WINDOW_MAX = 64, 4096
#: history the speculation needs (the decoder keeps its last 7 accepted edges)
_HIST = 7
#: stamps beyond this (ns, about 104 days) are not exact as doubles: the per-edge path takes them
_EXACT = 2 ** 53


def feed_edges(dec, seq: list, lost_before: int) -> None:
    """Run the decoder ``dec`` over the stamps ``seq`` (its ``push_all`` loop); outputs go to ``dec._out``.

    After a speculated run shorter than :data:`WINDOW_MIN` (the speculation did not pay:
    spurious, lost or held edges one after the other) the next edges go one by one for a while,
    twice as long after each such run in a row, so that a batch of bad edges costs at most
    about as many array calls as it has runs of good ones.
    """
    counters = dec.counters
    bulk = dec.missing > 0 and len(seq) >= BULK_MIN
    window, pause, resume, i, n = WINDOW_MIN, 0, 0, 0, len(seq)
    while i < n:
        if bulk and lost_before <= 0 and i >= resume and ready(dec):
            size = min(window, n - i)
            m = clean_run(dec, seq, i, window)
            i += m
            if m == size:                          # all clean: speculate further
                window, pause = min(2 * window, WINDOW_MAX), 0
                continue
            window = WINDOW_MIN                     # off the speculated track: seq[i] edge by edge, below
            if m < WINDOW_MIN:
                pause = min(2 * pause, WINDOW_MAX) if pause else WINDOW_MIN
                resume = i + 1 + pause
            else:
                pause = 0
        s = seq[i]
        i += 1
        stamp = s if type(s) is int else _as_ns(s)  # plain ints: the common case
        if stamp is None:
            counters['invalid'] += 1
            continue
        last = dec._last_in
        if last is not None and stamp <= last:
            counters['duplicates'] += 1
            if stamp < last:
                counters['backwards'] += 1
            continue
        dec._last_in = stamp
        if lost_before > 0:
            dec._edge_after_loss(stamp, int(lost_before))
            lost_before = 0
        else:
            dec._edge(stamp)


def ready(dec) -> bool:
    """Whether the decoder's state allows a speculated run: synchronised, a full history, no edge held."""
    return dec._pos is not None and dec._pending is None and dec._boot is None and dec._n >= 0 \
        and len(dec._hist) == _HIST and 0 <= dec._pos < dec.present


def _as_ns(s) -> Optional[int]:
    """An int stamp (ns) from an int-like value; None if not integral or not finite."""
    if isinstance(s, (int, np.integer)) and not isinstance(s, bool):
        return int(s)
    try:
        f = float(s)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(f) or f != math.floor(f):
        return None
    return int(f)


def _plain_prefix(block: list) -> int:
    """Length of the leading run of plain ints (not bool, not numpy) within the exact range."""
    for j, s in enumerate(block):
        if type(s) is not int or not -_EXACT < s < _EXACT:
            return j
    return len(block)


def clean_run(dec, seq: list, i: int, window: int) -> int:
    """Accept the edges ``seq[i:i + m]`` that the rules' fast path would accept one by one.

    Parameters
    ----------
    dec : PulseDecoder
        The decoder (its state is updated as the per-edge path would update it).
    seq : list of int
        Edge stamps (ns).
    i : int
        First edge to look at.
    window : int
        Most edges to look at.

    Returns
    -------
    int
        m, the edges consumed: accepted here, or decided by the rules where the fast path
        does not take them (0: the state does not allow a run, or ``seq[i]`` is not a plain
        int after the last stamp). Fewer than the window when an edge decided by the rules
        left the decoder off the speculated track (a spurious, lost or held edge) or a stamp
        is not a plain increasing int: ``seq[i + m]`` is then for the per-edge loop.
    """
    if not ready(dec):
        return 0
    pos0, hist = dec._pos, dec._hist
    block = seq[i:i + window]
    length = _plain_prefix(block)
    if not length:
        return 0
    s = np.array(block[:length], dtype=np.int64)
    last = dec._last_in
    rising = np.empty(length, dtype=bool)
    rising[0] = last is None or s[0] > last
    np.greater(s[1:], s[:-1], out=rising[1:])
    if not rising.all():
        length = int(np.argmin(rising))
        if not length:
            return 0
        s = s[:length]
    present, missing = dec.present, dec.missing
    # the speculation: every edge is the next real tooth (the gap crossed after tooth present - 1)
    pos = (pos0 + np.arange(1, length + 1)) % present         # position after each edge
    gap = pos == 0
    k = np.where(gap, missing + 1, 1)
    hn = np.concatenate((np.array([h[0] for h in hist], dtype=np.int64), dec._n + np.cumsum(k)))
    sf = s.astype(float)
    ht = np.concatenate((np.array([h[1] for h in hist]), sf))
    # predict_pitch(hist, k) of each edge: hist = its 7 predecessors, points 0, 3 and 6 of them
    ta, tb, tc = ht[:length], ht[3:3 + length], ht[6:6 + length]
    na, nb, nc = hn[:length], hn[3:3 + length], hn[6:6 + length]
    fab = (tb - ta) / (nb - na)
    fbc = (tc - tb) / (nc - nb)
    c = (fbc - fab) / (nc - na)
    lim = 0.1 * fbc
    c = np.where(c > lim, lim, np.where(c < -lim, -lim, c))
    d = nc - nb
    p1 = fbc + c * (1 + d)
    pk = fbc * k + c * k * (k + d)
    flat = p1 < 0.5 * fbc
    p1 = np.where(flat, fbc, p1)
    pk = np.where(flat, fbc * k, pk)
    dev = (sf - tc - pk) / p1
    half = 0.5 * dec.tolerance
    ok = (-half <= dev) & (dev <= half) & ((sf - tc) / p1 >= dec.spurious_ratio)
    stamps = s.tolist()
    j = 0
    for f in np.flatnonzero(~ok).tolist():
        if f > j:
            _accept_run(dec, stamps, hn, ht, gap, j, f)
        # the fast path does not take edge f: the rules decide it. If they accept it as the
        # tooth speculated (the usual case: a tooth error beyond half the tolerance), the
        # state is the speculation's and the decisions computed for the edges after it hold
        t = stamps[f]
        dec._last_in = t
        dec._edge(t)
        if dec._n != int(hn[_HIST + f]) or dec._t != t or dec._pos != int(pos[f]) \
                or dec._pending is not None or len(dec._hist) != _HIST:
            return f + 1
        j = f + 1
    if j < length:
        _accept_run(dec, stamps, hn, ht, gap, j, length)
    return length


def _accept_run(dec, stamps: list, hn: np.ndarray, ht: np.ndarray, gap: np.ndarray, j: int,
                m: int) -> None:
    """The bookkeeping of ``EdgeRules._fresh`` / ``_accept`` / ``_accept_raw`` for the clean edges
    ``stamps[j:m]`` (``hn``, ``ht``: the speculated history, the 7 edges before the run first)."""
    teeth, missing, c = dec.teeth, dec.missing, dec.counters
    ns = hn[_HIST + j:_HIST + m].tolist()
    run = stamps[j:m]
    angles = (TWO_PI * hn[_HIST + j:_HIST + m] / teeth).tolist()
    out = dec._out
    start = 0
    crossings = np.flatnonzero(gap[j:m]).tolist()
    for g in crossings:                       # the missing teeth re-inserted before the gap's edge
        out.extend(zip(run[start:g], angles[start:g], repeat(False)))
        tb, nb = (run[g - 1], ns[g - 1]) if g else (dec._t, dec._n)
        for ts, ang in virtual_edges(float(tb), nb, float(run[g]), ns[g], teeth):
            out.append((int(round(ts)), ang, True))
        start = g
    out.extend(zip(run[start:], angles[start:], repeat(False)))
    if crossings:
        c['gaps'] += len(crossings)
        c['virtual'] += missing * len(crossings)
        dec._elsewhere = None
    c['accepted'] += m - j
    dec._pos = (dec._pos + m - j) % dec.present
    dec._n, dec._t, dec._last_in = ns[-1], run[-1], run[-1]
    dec._hist = list(zip(hn[m:m + _HIST].tolist(), ht[m:m + _HIST].tolist()))
