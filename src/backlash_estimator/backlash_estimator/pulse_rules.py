"""How :class:`~.pulses.PulseDecoder` classifies each edge (the rules, split from its state).

The decoder's public side (state, ``push``, ``flush``; the rules in words)
is :mod:`.pulses`; this mixin holds the per-edge decisions: clean, lost,
spurious or ambiguous edges, the 60-2 gap synchronisation, start-up and
restart after a standstill, the period prediction, and -- when the sender's
cumulative edge count says that real edges were lost in transport (a lost
pulse message) -- the placement of the first edge after them by that count
(:meth:`EdgeRules._edge_after_loss`) instead of by the timing alone.
"""
from __future__ import annotations

import math
from typing import Optional

__all__ = ['EdgeRules', 'virtual_edges', 'predict_offsets', 'predict_pitch', 'TWO_PI']

TWO_PI = 2.0 * math.pi


def virtual_edges(t_before: float, n_before: int, t_after: float, n_after: int,
                  teeth: int) -> list[tuple[float, float]]:
    """Teeth re-inserted between two real edges by linear interpolation.

    Paper VI §3.3: "the missing teeth are virtually inserted, by linear
    interpolation from the teeth before and after the tooth gap". The same
    applies to lost edges.

    Parameters
    ----------
    t_before, t_after : float
        Times of the real edges before and after (any unit, returned in it).
    n_before, n_after : int
        Their cumulative tooth indices (-); ``n_after - n_before - 1`` teeth
        are inserted.
    teeth : int
        Teeth per revolution including missing ones (-).

    Returns
    -------
    list of (float, float)
        ``(time, angle_rad)`` of each inserted tooth, oldest first; tooth
        ``n_before + j`` at ``t_before + j / k * (t_after - t_before)``,
        ``k = n_after - n_before``, angle ``2 pi (n_before + j) / teeth``.
    """
    k = int(n_after) - int(n_before)
    dt = t_after - t_before
    return [(t_before + dt * j / k, TWO_PI * (n_before + j) / teeth) for j in range(1, k)]


def _curve(hist: list) -> tuple[float, float, int]:
    """``(fbc, c, d)`` of the quadratic t(n) through the first, middle and last points of ``hist``.

    ``fbc``: the mean pitch (ns) between the middle and last points; ``c``: the curvature (ns /
    pitch^2), bounded so that the period changes by at most 20 % per pitch; ``d``: the pitches from
    the middle point to the last. The one fit of :func:`predict_pitch` and :func:`predict_offsets`.
    """
    nc, tc = hist[-1]
    na, ta = hist[0]
    nb, tb = hist[len(hist) // 2]
    fab = (tb - ta) / (nb - na)
    fbc = (tc - tb) / (nc - nb)
    c = (fbc - fab) / (nc - na)           # t(n) curvature (ns / pitch^2)
    lim = 0.1 * fbc                       # dT/dn = 2c: at most 20 % per pitch
    if c > lim:
        c = lim
    elif c < -lim:
        c = -lim
    return fbc, c, nc - nb


def predict_pitch(hist: list, k: int) -> tuple[float, float]:
    """(offset of the next pitch, offset of pitch k) (ns) as :func:`predict_offsets` gives them."""
    fbc, c, d = _curve(hist)
    p1 = fbc + c * (1 + d)
    if p1 < 0.5 * fbc:
        return fbc, fbc * k
    return p1, fbc * k + c * k * (k + d)


def predict_offsets(hist: list, kmax: int) -> list:
    """Predicted offsets (ns) of the next ``kmax`` pitches after the last point of ``hist``.

    ``hist``: the decoder's last accepted edges, ``(cumulative tooth index, time ns)``, oldest first
    (2 to 7 of them); a quadratic t(n) through its first, middle and last points (:func:`_curve`).
    """
    if len(hist) == 2:
        (na, ta), (nc, tc) = hist
        per = (tc - ta) / (nc - na)
        return [per * k for k in range(1, kmax + 1)]
    fbc, c, d = _curve(hist)
    out = [fbc * k + c * k * (k + d) for k in range(1, kmax + 1)]
    if out[0] < 0.5 * fbc:                # keep the next period sensible
        out = [fbc * k for k in range(1, kmax + 1)]
    return out


class EdgeRules:
    """Per-edge decisions of :class:`~.pulses.PulseDecoder` (a mixin: it owns the state)."""

    def _edge(self, t: int) -> None:
        if self._n < 0:                       # very first edge: tooth 0
            self._accept_raw(t, 0, first=True)
            return
        if self._boot is not None:            # start-up: second edge held
            self._boot_decide(t)
            return
        if len(self._hist) < 2:               # after the first edge or a restart
            self._boot = t
            return
        if self._pending is not None:
            self._resolve_pair(t)
            return
        self._fresh(t)

    def _edge_after_loss(self, t: int, n: int) -> None:
        """Edge t comes after n real edges lost in transport (the sender's count says so)."""
        if self._n < 0 or self._boot is not None or len(self._hist) < 2:
            self._edge(t)                     # start-up: nothing to place it against
            return
        if self._pending is not None:
            self._resolve_alone()             # its follower is lost: decide it alone
        k = self._pitches_for(n + 1)
        # plausible in time (about k predicted pitches)? else the count is no help
        # (e.g. a standstill during the loss): the timing rules decide
        r = (t - self._t) / predict_offsets(self._hist, 1)[0]
        if not 0.5 * k <= r <= 2.0 * k:
            self._edge(t)
            return
        self.counters['lost_in_transport'] += n
        self._accept(t, k)

    def _pitches_for(self, m: int) -> int:
        """Pitches from the last accepted tooth to the m-th real tooth after it (the gap counted)."""
        if not self.missing or self._pos is None:
            return m
        pos, k = self._pos, 0
        while m > 0:
            pos = (pos + 1) % self.teeth
            k += 1
            if pos < self.present:
                m -= 1
        return k

    def _fresh(self, t: int) -> None:
        """Classify an edge with no pending one."""
        hist = self._hist
        tc = hist[-1][1]
        pos = self._pos
        if pos is not None and len(hist) > 2:
            # fast path (nearly every edge): synchronised, and the edge lies
            # within half the tolerance of the one expected tooth -- then
            # every other advance is at least 1 - tol/2 pitches off and
            # _best would pick this one too
            k = 1 if (pos + 1) % self.teeth < self.present else self.missing + 1
            p1, pk = predict_pitch(hist, k)
            dev = (t - tc - pk) / p1
            if -0.5 * self.tolerance <= dev <= 0.5 * self.tolerance and \
                    (t - tc) / p1 >= self.spurious_ratio:
                if k == 1 and pos + 1 < self.teeth and self.missing:
                    # the next tooth, no gap crossed: _accept + _accept_raw inlined
                    # (the bookkeeping reduces to these lines; ~2/3 of the engine edges)
                    self._pos = pos + 1
                    n = self._n + 1
                    self._n = n
                    self._t = t
                    hist.append((n, float(t)))
                    if len(hist) > 7:
                        del hist[0]
                    self.counters['accepted'] += 1
                    self._out.append((t, TWO_PI * n / self.teeth, False))
                    return
                self._accept(t, k)
                return
        pred = predict_offsets(hist, self.kmax)
        t1 = pred[0]
        r = (t - tc) / t1
        if r < self.spurious_ratio:
            self.counters['spurious'] += 1
            return
        if r > self.kmax + 0.5:
            self._restart(t)
            return
        k, cost, dev, valid = self._best(t - tc, pred, self._pos)
        if valid and abs(dev) <= self.tolerance:
            self._accept(t, k)
        else:
            self._pending = t
            self.counters['deferred'] += 1

    def _best(self, dt: float, pred: list, pos: Optional[int]):
        """Best advance k for an edge dt (ns) after the last accepted one."""
        t1 = pred[0]
        best = None
        for k in range(1, len(pred) + 1):
            dev = (dt - pred[k - 1]) / t1
            valid = True
            if pos is not None:
                valid = (pos + k) % self.teeth < self.present
            cost = dev * dev + (0.0 if valid else self.sync_penalty)
            if best is None or cost < best[1]:
                best = (k, cost, dev, valid)
        return best

    def _cost_after(self, t: int, hist: list, pos: Optional[int]) -> float:
        """Cost of edge t following the state (hist, pos); restart-long costs 0."""
        tc = hist[-1][1]
        pred = predict_offsets(hist, self.kmax)
        r = (t - tc) / pred[0]
        if r < self.spurious_ratio:
            return self.spurious_penalty      # it would be spurious
        if r > self.kmax + 0.5:
            return 0.0
        return self._best(t - tc, pred, pos)[1]

    def _resolve_pair(self, e: int) -> None:
        """Decide the pending edge p with the next edge e, then handle e."""
        p = self._pending
        hist = self._hist
        tc = hist[-1][1]
        pred = predict_offsets(hist, self.kmax)
        k, cost_p, dev, valid = self._best(p - tc, pred, self._pos)
        # the edge after p is restart-long: no information, decide p alone
        hist_p = (hist + [(self._n + k, float(p))])[-7:]
        if (e - p) / predict_offsets(hist_p, 1)[0] > self.kmax + 0.5:
            self._resolve_alone()
            self._edge(e)
            return
        pos_p = None
        if self._pos is not None and valid:
            pos_p = (self._pos + k) % self.teeth
        c_real = cost_p + self._cost_after(e, hist_p, pos_p)
        c_spur = self.spurious_penalty + self._cost_after(e, hist, self._pos)
        self._pending = None
        if c_real <= c_spur:
            self._accept(p, k)
        else:
            self.counters['spurious'] += 1
        self._edge(e)

    def _resolve_alone(self) -> None:
        """Decide the pending edge without a follower (timeout or flush)."""
        p = self._pending
        self._pending = None
        hist = self._hist
        pred = predict_offsets(hist, self.kmax)
        k, cost, dev, valid = self._best(p - hist[-1][1], pred, self._pos)
        if abs(dev) < 0.5:
            self._accept(p, k)
        else:
            self.counters['spurious'] += 1

    def _timeout(self, now: int) -> None:
        if self._boot is not None and len(self._hist) == 1:
            # second edge held at start-up: decide once the third is overdue
            t0 = self._hist[-1][1]
            if now - self._boot > 2.0 * (self._boot - t0):
                self._boot_decide(None)
        if self._pending is not None:
            hist = self._hist
            tc = hist[-1][1]
            t1 = predict_offsets(hist, 1)[0]
            if now - tc > (self._pending - tc) + 1.5 * t1:
                self._resolve_alone()

    def _boot_decide(self, t2: Optional[int]) -> None:
        """Start-up: steps of the second (and third) edge from the two periods."""
        t1 = self._boot
        self._boot = None
        t0 = self._hist[-1][1]
        if t2 is None:
            self._accept(t1, 1)
            return
        p1 = t1 - t0
        p2 = t2 - t1
        g = self.missing + 1
        k1 = k2 = 1
        if self.missing:
            if g - 0.5 <= p1 / p2 <= g + 0.5:
                k1 = g
            elif g - 0.5 <= p2 / p1 <= g + 0.5:
                k2 = g
        self._accept(t1, k1)
        self._accept(t2, k2)

    def _restart(self, t: int) -> None:
        self.counters['restarts'] += 1
        self._pos = None
        self._cand = None
        self._elsewhere = None
        self._hist = []
        self._accept_raw(t, 1)

    def _accept(self, t: int, k: int) -> None:
        """Accept edge t, k pitches after the last one: bookkeeping of the gap."""
        missing = self.missing
        c = self.counters
        n_new = self._n + k
        if missing == 0:
            c['lost'] += k - 1
        elif self._pos is not None:
            pos = self._pos
            new = (pos + k) % self.teeth
            if new >= self.present:          # lands on a missing tooth: sync wrong
                c['resyncs'] += 1
                self._pos = None
                el = self._elsewhere
                self._elsewhere = None
                if el is not None and n_new - el < self.teeth \
                        and (n_new - el) % self.teeth < self.present:
                    # the gap-shaped advance seen elsewhere was the gap
                    c['lost'] -= missing
                    c['gaps'] += 1
                    self._pos = (n_new - el) % self.teeth
                else:
                    self._unsynced_step(n_new, k)
            else:
                crossed = pos + k >= self.teeth
                if crossed:
                    c['gaps'] += 1
                    c['lost'] += k - 1 - missing
                    self._elsewhere = None
                else:
                    c['lost'] += k - 1
                    if k == missing + 1:
                        self._elsewhere = n_new
                self._pos = new
        else:
            self._unsynced_step(n_new, k)
        self._accept_raw(t, k)

    def _unsynced_step(self, n_new: int, k: int) -> None:
        c = self.counters
        g = self.missing + 1
        if self._cand is not None and self._cand == self._n and k == 1:
            self._pos = 1                     # the candidate was the gap: it is tooth 0
            self._cand = None
            c['gaps'] += 1
            return
        if self._cand is not None and self._cand == self._n:
            c['lost'] += self.missing         # not confirmed: its pitches were lost edges
        self._cand = None
        if k == g:
            self._cand = n_new
        else:
            c['lost'] += k - 1

    def _accept_raw(self, t: int, k: int, first: bool = False) -> None:
        out = self._out
        if first:
            n = 0
        else:
            n = self._n + k
            if k > 1 and self._t is not None:
                for ts, ang in virtual_edges(float(self._t), self._n, float(t), n, self.teeth):
                    out.append((int(round(ts)), ang, True))
                self.counters['virtual'] += k - 1
        self._n = n
        self._t = t
        self._hist.append((n, float(t)))
        if len(self._hist) > 7:
            del self._hist[0]
        self.counters['accepted'] += 1
        out.append((t, TWO_PI * n / self.teeth, False))
