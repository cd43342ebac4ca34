"""The event prefilter's outputs between edges, bounded when edges stop coming.

:class:`StaleBounds` is the part of
:class:`~backlash_estimator.prefilter.EventPrefilter` that answers at any
output instant (:meth:`~StaleBounds.estimate_at`,
:meth:`~StaleBounds.theta_omega_at`), says when the sensor is stale, and
keeps the angle of the next real tooth (the gap of a 60-2 wheel) that bounds
the prediction.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .prefilter_model import propagate_cov, sym_matrix

__all__ = ['StaleBounds']


class StaleBounds:
    """Mixin of :class:`~backlash_estimator.prefilter.EventPrefilter`: outputs and the stale-sensor bounds.

    Missing edges (standing still, cable cut)
    -----------------------------------------
    With no edge for longer than ``stale_time`` (default
    ``max(0.2 s, 8 x`` the last edge interval``)``) :meth:`stale` is True. The
    outputs of :meth:`estimate_at` never diverge:

    - the acceleration is extrapolated only up to the stale instant; from
      then on a is held at 0 and the angle continues at the speed reached;
    - the angle is held below the next real tooth: the shaft cannot have
      passed it without an edge. D is the distance from the last edge's
      tooth to the next real tooth: one pitch, or ``missing + 1`` pitches
      when the last edge is the tooth before the gap (the filter learns the
      gap's place from the ``missing + 1``-pitch steps of the angles it
      gets; :meth:`set_next_angle` or ``edge(..., next_angle)`` overrides it
      with the decoder's knowledge). While stale the bound is
      ``last + D (1 - 1e-6)``; before, D is at least the largest step seen
      so far (a gap the filter was not told of, lost edges) and the bound
      ``2 sqrt(r_angle)`` higher (the next flank may lie that much late:
      per-tooth error);
    - while stale, ``|omega| <= D / (t - t_edge)``: the mean speed since the
      last edge was below that, so omega -> 0 as t grows;
    - at all times the angle is bounded below by the last edge's (angles
      never decrease, the sensor being direction-blind; omega is then
      clipped at >= 0);
    - the covariance is propagated by the model and then capped (by
      symmetric scaling, which keeps it positive semi-definite) at D^2 for
      theta, ``(D / (t - t_edge))^2`` for omega (while stale) and
      ``accel_std0^2`` for a.

    The bounds act only on the outputs of :meth:`estimate_at`, never on the
    filter state.
    """

    __slots__ = ()   # the state lives in PrefilterState's slots

    def stale_time_at(self) -> float:
        """Effective stale time (s): stale_time, or max(0.2 s, 8 x last edge interval)."""
        if self.stale_time is not None:
            return self.stale_time
        iv = self._interval
        return 0.2 if iv is None else max(0.2, 8.0 * iv)

    def time_since_edge(self, t_s: float) -> float:
        """Time since the last edge instant (s); inf before any edge."""
        if not self._init:
            return math.inf
        return t_s - self._te

    def stale(self, t_s: float) -> bool:
        """True if no edge came for longer than the stale time at ``t_s`` (s), or none yet."""
        if not self._init:
            return True
        return t_s - self._te > self.stale_time_at()

    def _gap_step(self, angle: float, prev: float) -> None:
        """Learn where the gap is from a step of missing + 1 pitches."""
        step = (angle - prev) / self.pitch
        if abs(step - (self.missing + 1)) < 0.25:
            self._phase = int(round(angle / self.pitch)) % self.teeth

    def set_next_angle(self, next_angle: Optional[float]) -> None:
        """Angle of the next real tooth after the last edge (rad), for the stale bound.

        E.g. ``PulseDecoder.next_angle`` after a batch: ``missing + 1``
        pitches on when the last edge was the tooth before the gap. None or
        a value not above the last edge's angle restores one pitch.
        """
        if self._init:
            self._set_next(self._ze, next_angle)

    def _set_next(self, angle: float, next_angle: Optional[float]) -> None:
        if next_angle is not None and next_angle - next_angle == 0.0 and next_angle > angle:
            self._next = float(next_angle)
            return
        k = 1
        if self.missing and self._phase is not None:
            n = int(round(angle / self.pitch))
            if (n - self._phase) % self.teeth == self.teeth - self.missing - 1:
                k = self.missing + 1
        self._next = angle + k * self.pitch

    # ------------------------------------------------------------------ outputs
    def estimate_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Prediction of x and P to the output instant ``t_s`` (s); the filter is unchanged.

        ``t_s`` is on the true-time axis (a clock instant, no stamp
        correction). After the last edge: eqs. 21-22 with the stale-sensor
        bounds of the class notes; before it (an output instant older than
        the last edge): backward prediction (x exact, P with Q(|dt|)).
        Before the first edge (or for a non-finite t_s): x = 0 with the prior
        covariance.

        Returns
        -------
        x : ndarray, shape (3,)
            [theta, omega, a] (rad, rad/s, rad/s^2).
        P : ndarray, shape (3, 3)
            Its covariance.
        """
        try:
            ok = self._init and t_s - t_s == 0.0
        except TypeError:
            ok = False
        if not ok:
            return (np.zeros(3),
                    np.diag([self.pitch ** 2, self.omega_std0 ** 2, self.accel_std0 ** 2]))
        return self._estimate(float(t_s))

    def theta_omega_at(self, t_s: float) -> tuple[float, float]:
        """(theta, omega) of :meth:`estimate_at` without the covariance (fast path).

        Same prediction and stale-sensor bounds; for the estimators that
        sample the angle at their rate (twice per millisecond in the chain).
        """
        if not self._init or not t_s - t_s == 0.0:
            return 0.0, 0.0
        d = t_s - self._t
        th, w, a = self._th, self._w, self._a
        if d <= 0.0:
            return th + w * d + 0.5 * a * d * d, w + a * d
        since = t_s - self._te
        st = self.stale_time                    # = stale_time_at(), inlined (hot path)
        if st is None:
            iv = self._interval
            st = 0.2 if iv is None or iv < 0.025 else 8.0 * iv
        d_a = st - (self._t - self._te)
        if d_a > d:
            d_a = d
        elif d_a < 0.0:
            d_a = 0.0
        th += w * d_a + 0.5 * a * d_a * d_a
        w += a * d_a
        rest = d - d_a
        dist = self._next - self._ze
        if rest > 0.0:
            th += w * rest
            hi = self._ze + dist * (1.0 - 1e-6)
        else:
            hi = (self._ze + (dist if dist > self._maxstep else self._maxstep) * (1.0 - 1e-6)
                  + self._late)
        if th > hi:
            th = hi
        lo = self._the if self._the < self._ze else self._ze
        if th < lo:
            th = lo
            if w < 0.0:
                w = 0.0
        if rest > 0.0:
            cap = dist / since
            w = min(max(w, -cap), cap)
        return th, w

    def _estimate(self, t: float):
        d = t - self._t
        th, w, a = self._th, self._w, self._a
        P = (self._p00, self._p01, self._p02, self._p11, self._p12, self._p22)
        if d <= 0.0:
            h = 0.5 * d * d
            x = np.array([th + w * d + a * h, w + a * d, a])
            return x, sym_matrix(*propagate_cov(*P, d, self.q_jerk, self.q_omega))
        since = t - self._te
        t_stale = self.stale_time_at()
        # part of the interval predicted with the acceleration, the rest with a = 0
        d_a = min(d, max(0.0, t_stale - (self._t - self._te)))
        h = 0.5 * d_a * d_a
        th += w * d_a + a * h
        w += a * d_a
        P = propagate_cov(*P, d_a, self.q_jerk, self.q_omega)
        rest = d - d_a
        if rest > 0.0:
            a = 0.0
            th += w * rest
            P = propagate_cov(*P, rest, self.q_jerk, self.q_omega)
        p00, p01, p02, p11, p12, p22 = P
        dist = self._next - self._ze
        hi = self._ze + dist * (1.0 - 1e-6)
        lo = min(self._the, self._ze)
        cap_w = None
        if rest > 0.0:                           # stale
            cap_w = dist / since                 # mean speed since the edge was below
        else:
            # before stale: the next flank may be late by the tooth error, and a gap the
            # filter was not told of (or lost edges) spans the largest step seen
            hi = (self._ze + max(dist, self._maxstep) * (1.0 - 1e-6)
                  + 2.0 * math.sqrt(self.r_angle))
        if th > hi:
            th = hi                              # cannot have passed the next tooth
        if th < lo:
            th = lo                              # angles never decrease
            if w < 0.0:
                w = 0.0
        if cap_w is not None:
            if w > cap_w:
                w = cap_w
            elif w < -cap_w:
                w = -cap_w
        # cap the covariance by symmetric scaling S P S (keeps it PSD)
        s0 = math.sqrt(dist * dist / p00) if p00 > dist * dist else 1.0
        s1 = 1.0
        if cap_w is not None and p11 > cap_w * cap_w:
            s1 = cap_w / math.sqrt(p11)
        s2 = self.accel_std0 / math.sqrt(p22) if p22 > self.accel_std0 ** 2 else 1.0
        Pm = sym_matrix(p00 * s0 * s0, p01 * s0 * s1, p02 * s0 * s2, p11 * s1 * s1, p12 * s1 * s2,
                  p22 * s2 * s2)
        return np.array([th, w, a]), Pm
