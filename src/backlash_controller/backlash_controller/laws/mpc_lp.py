"""Minimum-time LPs of the MPC laws on the PWA model (one per mode schedule), with HiGHS.

One :class:`ScheduleLP` is the finite-horizon problem of Paper III eqs. 5-10
for one mode schedule sigma_0 .. sigma_{N-1} (the first ``s`` steps in one
mode, the rest in the next: old contact -> gap in phase 1, gap -> new contact
in phase 2), in the tip-in frame (a tip-out is mirrored, x -> -x, u -> -u).
Sparse form in the coordinates z = [omega_d, omega_l, theta_d, T_m] (omega_d =
omega_m / i - omega_l, so that the relative speed of eqs. 29 and 32 is a
column bound), columns ``z_1 .. z_N`` (4 each), ``u_0 .. u_{N-1}``,
``d_0 .. d_{N-1}`` (d_k >= |u_k - u_{k-1}|); rows::

    z_{k+1} - A_sk z_k - B_sk u_k = f_sk alpha        (dynamics, k = 0: A z_0 moves to the bounds)
    d_k -+ (u_k - u_{k-1}) >= 0                       (the 1-norm of the request's steps)
    h_a z_k  (phase 2)                                (wheel acceleration in co+, eq. 27)
    H_C z_k  (phase 2, approach C)                    (derivative of the relative speed, eq. 33)

The minimum-time problem (eq. 10) is solved as a sequence of LPs in the
arrival step T: the target set holds at x_T; the mode constraints (the
schedule's theta_d boxes, eq. 44 theta_d <= alpha in phase 1), the
engine-torque limits (37) and the request limits (38) hold on
z_1 .. z_T, u_0 .. u_{T-1}; beyond T the columns are fixed at 0 and their
rows free (the LP the simplex works on is T steps long). The cost is
``w_du sum_{k<T} |u_k - u_{k-1}|``: among the sequences that arrive at T,
the smoothest. Everything that changes between periods -- x_0, u_{-1},
alpha, T, the target bounds, the side's limits -- is in the bounds and the
costs: the matrix is built once, and HiGHS's dual simplex restarts from the
previous basis (hot start) after each bound change.
"""
from __future__ import annotations

import ctypes
import math
import os
import sys
from typing import Optional

import highspy
import numpy as np

from .mpc_model import CO_NEG, CO_POS, GAP, T_M, TH_D, PWAModel, accel_row, omega_diff_row

__all__ = ['ScheduleLP', 'MinTimeSearch', 'Bounds', 'INF']

INF = math.inf
#: scale of the request columns (Nm)
SU = 100.0


class Bounds:
    """Limits of one side in the tip-in frame: request [u_lo, u_hi], engine torque [t_lo, t_hi] (Nm)."""

    __slots__ = ('u_lo', 'u_hi', 't_lo', 't_hi')

    def __init__(self, u_lo: float, u_hi: float, t_lo: float, t_hi: float):
        self.u_lo, self.u_hi, self.t_lo, self.t_hi = float(u_lo), float(u_hi), float(t_lo), float(t_hi)

    @classmethod
    def of_side(cls, vehicle, side: int) -> 'Bounds':
        """The vehicle's limits, mirrored for side -1 (tip-out)."""
        v = vehicle
        if side > 0:
            return cls(v.u_min, v.T_m_max, v.T_m_min, v.T_m_max)
        return cls(-v.T_m_max, -v.u_min, -v.T_m_max, -v.T_m_min)


def new_highs() -> 'highspy.Highs':
    """A silent HiGHS instance: the banner its first instance prints (C stdout, before any option can be
    set) is kept off the process's stdout, where commands print their tables."""
    global _BANNER_SHOWN
    if not _BANNER_SHOWN:
        sys.stdout.flush()
        saved = os.dup(1)
        try:
            with open(os.devnull, 'w') as null:
                os.dup2(null.fileno(), 1)
                h = highspy.Highs()
                ctypes.CDLL(None).fflush(None)          # what C buffered goes to /dev/null too
        finally:
            os.dup2(saved, 1)
            os.close(saved)
        _BANNER_SHOWN = True
    else:
        h = highspy.Highs()
    h.setOptionValue('output_flag', False)
    return h


_BANNER_SHOWN = False


class ScheduleLP:
    """The LP of one phase and mode schedule (see the module notes).

    Parameters
    ----------
    model : PWAModel
        Discretised dynamics.
    n : int
        Horizon N (steps).
    first, then : int
        Modes of the schedule: steps 0 .. s-1 in ``first``, s .. N-1 in ``then``.
    s : int
        Steps in ``first``.
    phase : int
        1 (to the almost-contact set) or 2 (into co+ to the acceleration target).
    damped : bool
        Phase 2 of approach C: the rows of H_C z.
    time_limit : float
        HiGHS's time limit per solve (s; 0: none): a guard, a solve cut short counts as
        infeasible (the back-up runs), which makes the law's output depend on the load.
    """

    def __init__(self, model: PWAModel, n: int, first: int, then: int, s: int, phase: int,
                 damped: bool = False, time_limit: float = 0.0):
        self.n, self.phase, self.damped = n, phase, damped
        self.sched = [first] * s + [then] * (n - s)
        i = model.i
        wd_row = omega_diff_row(i)
        # scaled variables z^ = D S x, x = [omega_m, omega_l, theta_d, T_m], S x = [omega_d, omega_l, theta_d,
        # T_m], u^ = u / SU (rad/s, 10 rad/s, 10 mrad, 100 Nm): entries of order 1, so that HiGHS's
        # tolerances mean the same on every row (unscaled, ~5 % of the solves ended 'unknown')
        self.D = np.array([1.0, 0.1, 100.0, 0.01])
        self.S = np.diag(self.D) @ np.vstack([wd_row, np.eye(4)[1:]])     # x -> z^
        self.S_inv = np.linalg.inv(self.S)
        az = {md: self.S @ model.ad[md] @ self.S_inv for md in set(self.sched)}
        bz = {md: self.S @ model.bd[md] * SU for md in set(self.sched)}
        fz = {md: self.S @ model.fd1[md] for md in set(self.sched)}
        self.a0s = az[self.sched[0]] @ self.S      # x_0 -> its part of the first prediction row
        self.f_stack = np.concatenate([fz[md] for md in self.sched])        # per unit alpha
        self.h_a, self.g_a = accel_row(model)         # co+ d omega_l/dt = h_a x + g_a alpha (x coordinates)
        self.h_c = wd_row @ model.a[CO_POS]             # co+ d omega_d/dt = h_c x + g_c alpha
        self.g_c = float(wd_row @ model.f1[CO_POS])
        h_az, h_cz = self.h_a @ self.S_inv, self.h_c @ self.S_inv     # rows in z^
        self.nx = 4 * n
        self.iu = self.nx                 # first u column
        self.id = self.nx + n             # first d column
        self.ncol = self.nx + 2 * n
        rows = []        # (list of (col, value))
        for k in range(n):
            sk = self.sched[k]
            ad, bd = az[sk], bz[sk]
            for j in range(4):
                ent = [(4 * k + j, 1.0)] + ([(self.iu + k, -bd[j])] if bd[j] != 0.0 else [])
                if k > 0:
                    ent += [(4 * (k - 1) + c, -ad[j, c]) for c in range(4) if abs(ad[j, c]) > 1e-15]
                rows.append(ent)
        self.r_abs = 4 * n
        for k in range(n):
            for sign in (-1.0, 1.0):
                ent = [(self.id + k, 1.0), (self.iu + k, sign)]
                if k > 0:
                    ent.append((self.iu + k - 1, -sign))
                rows.append(ent)
        self.r_acc = len(rows)
        if phase == 2:
            for k in range(n):
                rows.append([(4 * k + c, h_az[c]) for c in range(4) if h_az[c] != 0.0])
        self.r_c = len(rows)
        if phase == 2 and damped:
            for k in range(n):
                rows.append([(4 * k + c, h_cz[c]) for c in range(4) if h_cz[c] != 0.0])
        self.nrow = len(rows)
        # theta_d boxes of z_1 .. z_N per unit alpha: the mode the schedule gives step k (eq. 44 in phase 1:
        # its schedules hold no co+, so theta_d stays <= alpha)
        self.th_lo = np.empty(n)
        self.th_hi = np.empty(n)
        for k in range(1, n + 1):
            md = self.sched[min(k, n - 1)]
            lo, hi = {CO_NEG: (-INF, -1.0), CO_POS: (1.0, INF), GAP: (-1.0, 1.0)}[md]
            self.th_lo[k - 1], self.th_hi[k - 1] = lo, hi
        # the first sample in co+ after the gap (phase 2): its relative speed bounds the impact
        self.first_contact = s if (phase == 2 and first == GAP and 1 <= s < n) else None
        cols = [[] for _ in range(self.ncol)]
        for r, ent in enumerate(rows):
            for c, val in ent:
                cols[c].append((r, val))
        start, index, value = [0], [], []
        for c in cols:
            for r, val in c:
                index.append(r)
                value.append(val)
            start.append(len(index))
        lp = highspy.HighsLp()
        lp.num_col_, lp.num_row_ = self.ncol, self.nrow
        lp.col_cost_ = np.zeros(self.ncol)
        lp.col_lower_ = np.zeros(self.ncol)
        lp.col_upper_ = np.zeros(self.ncol)
        lp.row_lower_ = np.full(self.nrow, -INF)
        lp.row_upper_ = np.full(self.nrow, INF)
        lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
        lp.a_matrix_.start_ = np.array(start, dtype=np.int32)
        lp.a_matrix_.index_ = np.array(index, dtype=np.int32)
        lp.a_matrix_.value_ = np.array(value, dtype=float)
        h = new_highs()
        h.setOptionValue('presolve', 'off')          # tiny LP, and a hot start needs the model as it is
        h.setOptionValue('solver', 'simplex')
        h.setOptionValue('simplex_strategy', 1)      # serial dual simplex
        if time_limit > 0:
            h.setOptionValue('time_limit', float(time_limit))
        h.passModel(lp)
        self.h = h
        self._cidx = np.arange(self.ncol, dtype=np.int32)
        self._ridx = np.arange(self.nrow, dtype=np.int32)
        self._optimal = highspy.HighsModelStatus.kOptimal
        self._cost_t = None

    def solve(self, x0: np.ndarray, u_prev: float, alpha: float, t_arr: int, b: 'Bounds', target: dict,
              w_du: float) -> Optional[np.ndarray]:
        """Solve for arrival at step ``t_arr`` (1..N); the column values, or None if infeasible.

        ``x0`` = [omega_m, omega_l, theta_d, T_m] (tip-in frame). ``target``:
        phase 1 {'theta': (lo, hi), 'wd': (lo, hi), 'tm': (lo, hi)}; phase 2
        {'a_l': a_l,min (rad/s^2), 'impact': omega_d max at the first co+
        sample or None, and for approach C 'wd': (lo, hi), 'dwd': (lo, hi)}.
        """
        n = self.n
        t = int(min(max(t_arr, 1), n))
        col_lo = np.zeros(self.ncol)           # the tail (beyond T) fixed at 0
        col_hi = np.zeros(self.ncol)
        row_lo = np.full(self.nrow, -INF)
        row_hi = np.full(self.nrow, INF)
        zl = col_lo[:4 * t].reshape(t, 4)
        zh = col_hi[:4 * t].reshape(t, 4)
        zl[:, :TH_D] = -INF
        zh[:, :TH_D] = INF
        d = self.D
        zl[:, TH_D] = self.th_lo[:t] * (alpha * d[TH_D])
        zh[:, TH_D] = self.th_hi[:t] * (alpha * d[TH_D])
        zl[:, T_M] = b.t_lo * d[T_M]
        zh[:, T_M] = b.t_hi * d[T_M]
        col_lo[self.iu:self.iu + t] = b.u_lo / SU
        col_hi[self.iu:self.iu + t] = b.u_hi / SU
        col_hi[self.id:self.id + t] = INF
        rhs = self.f_stack[:4 * t] * alpha
        rhs[:4] += self.a0s @ x0
        row_lo[:4 * t] = rhs
        row_hi[:4 * t] = rhs
        ra = self.r_abs
        row_lo[ra:ra + 2 * t] = 0.0
        row_lo[ra] = -u_prev / SU
        row_lo[ra + 1] = u_prev / SU
        last = zl[t - 1], zh[t - 1]
        if self.phase == 1:
            lo, hi = target['theta']
            last[0][TH_D] = max(last[0][TH_D], lo * d[TH_D])
            last[1][TH_D] = min(last[1][TH_D], hi * d[TH_D])
            lo, hi = target['tm']
            last[0][T_M], last[1][T_M] = max(last[0][T_M], lo * d[T_M]), min(last[1][T_M], hi * d[T_M])
            last[0][0], last[1][0] = target['wd'][0] * d[0], target['wd'][1] * d[0]
        else:
            last[0][TH_D] = max(last[0][TH_D], alpha * d[TH_D])            # arrival in co+
            row_lo[self.r_acc + t - 1] = target['a_l'] - self.g_a * alpha    # (27)
            if self.damped:
                last[0][0], last[1][0] = target['wd'][0] * d[0], target['wd'][1] * d[0]   # (32)
                lo, hi = target['dwd']
                row_lo[self.r_c + t - 1] = lo - self.g_c * alpha              # (33)
                row_hi[self.r_c + t - 1] = hi - self.g_c * alpha
            fc = self.first_contact
            if fc is not None and fc <= t:
                zh[fc - 1, 0] = min(zh[fc - 1, 0], target['impact'] * d[0])
        h = self.h
        h.changeColsBounds(self.ncol, self._cidx, col_lo, col_hi)
        h.changeRowsBounds(self.nrow, self._ridx, row_lo, row_hi)
        if self._cost_t != (t, w_du):
            cost = np.zeros(self.ncol)
            cost[self.id:self.id + t] = w_du * SU
            h.changeColsCost(self.ncol, self._cidx, cost)
            self._cost_t = (t, w_du)
        h.run()
        if h.getModelStatus() != self._optimal:
            return None
        sol = np.asarray(h.getSolution().col_value)
        sol[self.iu:] *= SU                     # requests and their steps in Nm
        return sol

    def states(self, sol: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Predicted x_0 .. x_N (N+1, 4) of a solution, x = [omega_m, omega_l, theta_d, T_m]."""
        z = sol[:self.nx].reshape(self.n, 4)    # z^
        return np.vstack([x0, z @ self.S_inv.T])

    def inputs(self, sol: np.ndarray) -> np.ndarray:
        """Predicted u_0 .. u_{N-1}."""
        return sol[self.iu:self.iu + self.n]


class MinTimeSearch:
    """Minimum-time search (eq. 10) over the schedule LPs of one phase, within a budget of solves.

    The first arrival step tried is the plan's (T_prev - 1), at the start of
    a phase the last manoeuvre's minimum (or N). Feasible, one step earlier
    is tried next (at a phase's start, or each period with ``recheck``);
    infeasible, later ones while the budget lasts, then the horizon N
    (infeasible there too: outside the controllable set K_N). A bisection
    then narrows the interval (lo infeasible, hi feasible) as far as the
    budget allows; the interval carries over to the next period, one step
    shorter. The checks of the first step and of N are made whatever the
    budget (a plan, or the verdict "outside K_N", every period).

    Parameters
    ----------
    model : PWAModel
        For the earliest mode switch.
    lps : list of ScheduleLP
        The phase's LPs: [single-mode schedule, switch after 1, 2, ... steps].
    phase : int
        1 or 2.
    max_solves : int
        LPs per period beyond the forced ones.
    max_schedules : int
        Schedules tried per arrival step.
    recheck : bool
        Each period also try one step earlier than the plan.
    w_du : float
        The LP cost per Nm of request step.
    """

    def __init__(self, model: PWAModel, lps: list, phase: int, max_solves: int, max_schedules: int,
                 recheck: bool, w_du: float):
        self.model, self.lps, self.phase = model, lps, phase
        self.n = lps[0].n
        self.max_solves, self.max_schedules, self.recheck, self.w_du = max_solves, max_schedules, recheck, w_du
        self.guess = None          # minimum arrival of the last manoeuvre, from the phase's start
        self.restart()

    def restart(self) -> None:
        """A new phase: no plan."""
        self.t_arr = None          # planned arrival step
        self.lo = None             # an arrival step found infeasible
        self.order = None          # the schedule of the plan
        self.k = 0                 # periods since the phase started
        self.guessed = False       # this manoeuvre's minimum is stored in guess

    def first_switch(self, x: np.ndarray, alpha: float, b: Bounds, limit: int) -> int:
        """Earliest period at which the mode of x changes (the request at its limit), capped at limit + 1."""
        mode = PWAModel.mode_of(x, alpha)
        for k in range(1, limit + 1):
            x = self.model.step(x, b.u_hi, alpha)
            if PWAModel.mode_of(x, alpha) != mode:
                return k
        return limit + 1

    def candidates(self, x: np.ndarray, alpha: float, b: Bounds) -> list:
        """Schedules that start in x's mode: the plan's (and its successor) first, then from the earliest switch."""
        mode = PWAModel.mode_of(x, alpha)
        start, before = (GAP, CO_NEG) if self.phase == 1 else (CO_POS, GAP)   # single-mode; before the switch
        if mode == start:
            return [0]
        if mode != before:
            return []
        m = len(self.lps)
        prev = () if self.order is None else (self.order - 1, self.order)
        idx = [j for j in prev if 1 <= j < m]
        if len(idx) < self.max_schedules:        # the model stepped only when the plan's leave room
            s_min = self.first_switch(x, alpha, b, m - 1)
            idx += [j for j in range(s_min, m) if j not in idx]
        return idx[:self.max_schedules]

    def solve(self, x: np.ndarray, u_prev: float, alpha: float, b: Bounds, tg: dict,
              budget: Optional[int] = None):
        """(schedule index, solution, T) of the earliest arrival found, or None (outside K_N: restarts)."""
        res = self._search(x, u_prev, alpha, b, tg, self.max_solves if budget is None else budget)
        if res is None:
            self.restart()
        else:
            self.order, self.t_arr = res[0], res[2]
        return res

    def _search(self, x, u_prev, alpha, b, tg, budget):
        lps = self.lps
        idx = self.candidates(x, alpha, b)
        if not idx:
            return None
        n, w = self.n, self.w_du
        left = [budget]
        best = None

        def feasible(t, force=False):
            order = idx if best is None else [best[0]] + [j for j in idx if j != best[0]]
            for j in order:
                if left[0] <= 0 and not force:
                    return 'budget'
                left[0] -= 1
                sol = lps[j].solve(x, u_prev, alpha, t, b, tg, w)
                if sol is not None:
                    return j, sol
            return None

        lo = 0
        if self.t_arr is not None and self.t_arr > 1:          # continuing a plan
            first = self.t_arr - 1
            lo = max(self.lo - 1, 0) if self.lo is not None else 0
            if self.recheck:
                lo = max(min(lo, first - 2), 0)
        else:                                                  # a phase starts
            first = min(self.guess or n, n)
            self.k = 0
        hit = feasible(first, force=True)
        probe = isinstance(hit, tuple)     # feasible where expected: one step earlier is the likely answer
        if probe:
            best = (hit[0], hit[1], first)
        else:
            lo = max(lo, first)
            t = first + 1
            while best is None and t < n:    # a little later (model error), within the budget
                hit = feasible(t)
                if isinstance(hit, tuple):
                    best = (hit[0], hit[1], t)
                elif hit is None:
                    lo = t
                    t += 1
                else:
                    break
            if best is None:
                if lo >= n:
                    return None
                hit = feasible(n, force=True)
                if not isinstance(hit, tuple):
                    return None                              # outside the controllable set K_N
                best = (hit[0], hit[1], n)
        while best[2] - lo > 1:      # one step earlier (after a feasible first try), else bisection
            mid = best[2] - 1 if probe else (lo + best[2]) // 2
            probe = False
            hit = feasible(mid)
            if hit == 'budget':
                break
            if hit is None:
                lo = mid
            else:
                best = (hit[0], hit[1], mid)
        self.lo = lo
        if best[2] - lo <= 1 and not self.guessed:
            self.guess = best[2] + self.k      # the minimum from the phase's start
            self.guessed = True
        self.k += 1
        return best
