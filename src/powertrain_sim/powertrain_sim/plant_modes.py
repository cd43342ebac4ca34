"""Per-mode exact propagation and event location of the simulated plant (:class:`.plant.Plant`).

:class:`ModeTable` holds, for every (mechanical, engine) mode of the
piecewise linear model (:mod:`.model`), the mode's matrices, its event
functions and caches of the matrix exponentials over the step lengths the
plant uses. It answers the two questions a step asks:

- :meth:`ModeTable.stacked`: one matrix giving the state after dt and the
  event values at both ends (the event-free fast path: one product);
- :meth:`ModeTable.first_event`: the earliest event inside a step -- a cubic
  Hermite interpolant of each event function (value and exact derivative at
  both ends) gives a first estimate, Newton iterations on the exact solution
  refine it, and the instant is placed just past the crossing (whole
  nanoseconds) so that the new mode's entry condition holds.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.linalg import expm

from .model import BacklashModel, EngineMode, Mech, N_STATE, mode_matrices
from backlash_common.vehicle import Vehicle

__all__ = ['Event', 'ModeTable', 'NS', 'hermite_first_crossing']

NS = 1_000_000_000

#: An event function further than _FAR * scale below its boundary at the
#: start of a step and below it at the end cannot have crossed it inside the
#: step: the curvature bound of the reference car over a 1 ms step is ~0.03 Nm
#: for the shaft torque and ~6e-6 rad for theta_b (0.025 and 0.0002 of the
#: 1 Nm / 1.45e-4 rad margins this gives), and the engine torque is monotone
#: within a step. Closer to the boundary, the Hermite graze test runs.
_FAR = 0.005


class Event:
    """A linear event function g(x) = G x + g0; the event fires when g > 0."""

    __slots__ = ('row', 'offset', 'kind', 'scale')

    def __init__(self, row: np.ndarray, offset: float, kind: str, scale: float):
        self.row = row
        self.offset = offset
        self.kind = kind
        self.scale = scale  # typical magnitude, for the tolerance

    def value(self, x: np.ndarray) -> float:
        return float(self.row @ x) + self.offset


class ModeTable:
    """Matrices, event functions and propagators of every mode of the plant.

    Parameters
    ----------
    vehicle : Vehicle
        Vehicle parameters.
    model : BacklashModel
        The backlash model (eqs. 2.1-2.4).
    rel_row : ndarray
        Row of the contact-release function (the shaft torque's sign, eq. 2.4) on the state.
    """

    def __init__(self, vehicle: Vehicle, model: BacklashModel, rel_row: np.ndarray):
        v = vehicle
        e_tb = np.zeros(N_STATE)
        e_tb[5] = 1.0
        e_tm = np.zeros(N_STATE)
        e_tm[4] = 1.0
        torque_scale = max(abs(v.T_m_max), abs(v.T_m_min), 1.0)
        mech_events = {
            Mech.CONTACT_POS: [Event(-rel_row, 0.0, 'release', torque_scale)],
            Mech.CONTACT_NEG: [Event(rel_row, 0.0, 'release', torque_scale)],
            Mech.GAP: [Event(e_tb, -v.alpha, 'contact+', max(v.alpha, 1e-3)),
                       Event(-e_tb, -v.alpha, 'contact-', max(v.alpha, 1e-3))],
        }
        engine_events = {
            EngineMode.FREE: [Event(e_tm, -v.T_m_max, 'sat+', torque_scale),
                              Event(-e_tm, v.T_m_min, 'sat-', torque_scale)],
            EngineMode.SAT_HIGH: [],
            EngineMode.SAT_LOW: [],
        }
        #: (mech, eng) -> (A, B) of dx/dt = A x + B [u_d, T_l]
        self.mats = {}
        #: (mech, eng) -> (events, their rows, offsets, far margins)
        self.events = {}
        for mech in Mech:
            for eng in EngineMode:
                self.mats[(mech, eng)] = mode_matrices(v, mech, eng, model)
                evs = mech_events[mech] + engine_events[eng]
                self.events[(mech, eng)] = (
                    evs, np.array([e.row for e in evs]), np.array([e.offset for e in evs]),
                    [-_FAR * e.scale for e in evs])
        self._prop_cache: dict = {}
        self._stack_cache: dict = {}

    # ------------------------------------------------------------------ propagation
    def propagator(self, mech: Mech, eng: EngineMode, dt_ns: int) -> tuple:
        """(Phi, Gamma) of the mode over dt_ns (ns): x(dt) = Phi x + Gamma [u_d, T_l], cached."""
        key = (mech == Mech.GAP, eng, dt_ns)  # both contacts share one matrix
        hit = self._prop_cache.get(key)
        if hit is None:
            hit = self.expm(mech, eng, dt_ns * 1e-9)
            if len(self._prop_cache) > 256:
                self._prop_cache.clear()
            self._prop_cache[key] = hit
        return hit

    def stacked(self, mech: Mech, eng: EngineMode, dt_ns: int) -> tuple:
        """One matrix giving x(dt) and the event values at both ends.

        Acting on [x, u_d, T_l, 1], its rows are [Phi Gam 0] (the state after
        dt), [G Phi, G Gam, g0] (events at the end) and [G, 0, g0] (events at
        the start), so the event-free step -- nearly every step -- costs one
        matrix-vector product. Returns (matrix, number of events, far margins).
        """
        key = (mech == Mech.GAP, mech, eng, dt_ns)
        hit = self._stack_cache.get(key)
        if hit is None:
            phi, gam = self.propagator(mech, eng, dt_ns)
            events, rows, offsets, far = self.events[(mech, eng)]
            n = len(events)
            r = np.zeros((N_STATE + 2 * n, N_STATE + 3))
            r[:N_STATE, :N_STATE] = phi
            r[:N_STATE, N_STATE:N_STATE + 2] = gam
            if n:
                r[N_STATE:N_STATE + n, :N_STATE] = rows @ phi
                r[N_STATE:N_STATE + n, N_STATE:N_STATE + 2] = rows @ gam
                r[N_STATE:N_STATE + n, -1] = offsets
                r[N_STATE + n:, :N_STATE] = rows
                r[N_STATE + n:, -1] = offsets
            if len(self._stack_cache) > 256:
                self._stack_cache.clear()
            # the curvature margin grows with the square of the step
            grow = max(1.0, (dt_ns / 1e6) ** 2)
            hit = (r, n, [f * grow for f in far])
            self._stack_cache[key] = hit
        return hit

    def expm(self, mech: Mech, eng: EngineMode, dt: float) -> tuple:
        """(Phi, Gamma) of the mode over dt (s), from the matrix exponential (not cached)."""
        a, b = self.mats[(mech, eng)]
        m = np.zeros((N_STATE + 2, N_STATE + 2))
        m[:N_STATE, :N_STATE] = a
        m[:N_STATE, N_STATE:] = b
        e = expm(m * dt)
        return e[:N_STATE, :N_STATE].copy(), e[:N_STATE, N_STATE:].copy()

    def state_at(self, mech: Mech, eng: EngineMode, x0: np.ndarray, w: np.ndarray, s: float) -> np.ndarray:
        """Exact state s seconds after x0 in the given mode (inputs w = [u_d, T_l] held)."""
        phi, gam = self.expm(mech, eng, s)
        return phi @ x0 + gam @ w

    # ------------------------------------------------------------------ events
    def first_event(self, mech: Mech, eng: EngineMode, w: np.ndarray, x0: np.ndarray, x1: np.ndarray,
                    dt: float) -> Optional[tuple]:
        """Earliest event in (0, dt] from x0 (x1: the exact state at dt); (s_ns, state there, event) or None."""
        a, b = self.mats[(mech, eng)]
        events, rows, offsets, far = self.events[(mech, eng)]
        g0s = rows @ x0 + offsets
        g1s = rows @ x1 + offsets
        candidates = []
        d0s = d1s = None
        for k, ev in enumerate(events):
            g1 = g1s[k]
            g0 = g0s[k]
            if g1 <= 0.0 and g0 < far[k]:
                continue  # far from the boundary and not beyond it at the end
            if d0s is None:
                d0s = rows @ (a @ x0 + b @ w)
                d1s = rows @ (a @ x1 + b @ w)
            s = hermite_first_crossing(float(g0), float(d0s[k]), float(g1), float(d1s[k]), dt)
            if s is not None:
                candidates.append((s, ev))
        for s, ev in sorted(candidates, key=lambda c: c[0]):
            hit = self._refine(mech, eng, a, b, w, x0, s, dt, ev)
            if hit is not None:  # None: the interpolant's graze was not real
                return hit
        return None

    def _refine(self, mech, eng, a, b, w, x0, s, dt, ev):
        """Locate the crossing on the exact solution; land just past it.

        Newton iterations on g(x(s)) from the Hermite estimate, then the
        instant is rounded up to whole nanoseconds and moved forward until
        g > 0 holds, so that the new mode's entry condition is met. Returns
        None when the exact solution does not cross (a false graze).
        """
        dt_ns = int(round(dt * NS))
        for _ in range(6):
            x = self.state_at(mech, eng, x0, w, s)
            g = ev.value(x)
            d = float(ev.row @ (a @ x + b @ w))
            if d <= 0.0:
                break
            ds = -g / d
            s = min(max(s + ds, 0.0), dt)
            if abs(ds) < 1e-11:
                break
        s_ns = min(max(int(math.ceil(s * NS)), 1), dt_ns)
        x = self.state_at(mech, eng, x0, w, s_ns * 1e-9)
        creep = 1
        while ev.value(x) <= 0.0:
            if s_ns >= dt_ns:
                return None
            s_ns = min(dt_ns, s_ns + creep)
            creep *= 2
            x = self.state_at(mech, eng, x0, w, s_ns * 1e-9)
        return s_ns, x, ev


def hermite_first_crossing(g0: float, d0: float, g1: float, d1: float, dt: float) -> Optional[float]:
    """First s in (0, dt] where the cubic Hermite interpolant of g exceeds 0.

    g0, d0, g1, d1 are the value and derivative of g at 0 and dt. The event
    is a crossing from g <= 0 to g > 0; an end value g1 > 0 always counts
    (the end state is exact), a graze inside the step counts when the
    interpolant's maximum is above zero.
    """
    if g0 > 0 and g1 > 0 and d0 >= 0:
        # already beyond (should not happen after a clean switch): fire at once
        return dt * 1e-9 if dt > 0 else None
    # cubic p(tau) = c0 + c1 tau + c2 tau^2 + c3 tau^3 on tau in [0, 1]
    m0 = d0 * dt
    m1 = d1 * dt
    c0 = g0
    c1 = m0
    c2 = 3 * (g1 - g0) - 2 * m0 - m1
    c3 = 2 * (g0 - g1) + m0 + m1

    def p(tau):
        return ((c3 * tau + c2) * tau + c1) * tau + c0

    hi = None
    if g1 > 0:
        hi = 1.0
    else:
        # graze: maximum of the cubic inside (0, 1)
        qa, qb, qc = 3 * c3, 2 * c2, c1
        roots = []
        if abs(qa) > 1e-300:
            disc = qb * qb - 4 * qa * qc
            if disc >= 0:
                sq = math.sqrt(disc)
                roots = [(-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)]
        elif abs(qb) > 1e-300:
            roots = [-qc / qb]
        for r in sorted(roots):
            if 0 < r < 1 and p(r) > 0:
                hi = r
                break
        if hi is None:
            return None
    lo = 0.0
    # the first crossing lies in (lo, hi]: bisect p <= 0 / p > 0
    # (if p(0) > 0 the crossing is at once)
    if p(lo) > 0:
        return dt * 1e-9
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if p(mid) > 0:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-12:
            break
    return hi * dt
