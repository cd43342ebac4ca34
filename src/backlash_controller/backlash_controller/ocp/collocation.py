"""Multiphase direct transcription (Hermite-Simpson collocation) with casadi ``Opti`` and IPOPT.

The method of thesis Paper II §3 (after Betts 2001): the trajectory is split
into phases, each with its own dynamics, path bounds, number of intervals and
free duration; the states are continuous across phase borders (linkage), and
each phase border can carry event (switching) conditions. On every phase the
dynamics are transcribed by separated Hermite-Simpson collocation: on each of
the N intervals of length h = T_p / N, with nodes x_k, x_k+1 and the midpoint
x_m (controls u_k, u_m, u_k+1, all free)::

    x_m    = (x_k + x_k+1) / 2 + h / 8 (f_k - f_k+1)        (Hermite interpolation)
    x_k+1  = x_k + h / 6 (f_k + 4 f_m + f_k+1)               (Simpson quadrature)

(4th order; Paper II's TOMOC used trapezoidal collocation). The objective is
the total time, plus an optional tiny penalty on the steps of the scaled
control between neighbouring points, which picks one solution where the
minimum-time problem leaves the control free (e.g. after the last instant at
which it can still change the final time).

Mesh refinement (:func:`solve_refined`): solve on a coarse mesh, then re-solve
on finer meshes, each warm-started from the previous solution interpolated in
the normalised time of its phase. Every solve is checked: an IPOPT return
status other than success (or "solved to acceptable level") or a collocation
defect above ``defect_tol`` raises :class:`SolverError` carrying IPOPT's
status string; there is no silent result.

Variables are scaled (``x = x_scale * x_opt``) and the defects divided by
``x_scale``: the powertrain's states differ by four orders of magnitude.
"""
from __future__ import annotations

import time
from typing import Callable, Optional, Sequence

import casadi as ca
import numpy as np

from .multiphase import (OK_STATUS, ConditionFn, MultiphaseProblem, Phase, PhaseSolution, Solution, SolverError,
                         interp_guess, max_defect, reintegration_error)

__all__ = ['Phase', 'MultiphaseProblem', 'PhaseSolution', 'Solution', 'SolverError', 'solve', 'solve_refined',
           'OK_STATUS']


def _conditions(fn: Optional[ConditionFn], nx: int, nu: int):
    """Function of (x, u) -> (g, lb, ub) for a condition callable, or None."""
    if fn is None:
        return None
    xs, us = ca.SX.sym('x', nx), ca.SX.sym('u', nu)
    conds = list(fn(xs, us))
    if not conds:
        return None
    g = ca.vertcat(*[c[0] for c in conds])
    lb = np.array([float(c[1]) for c in conds])
    ub = np.array([float(c[2]) for c in conds])
    return ca.Function('g', [xs, us], [g]), lb, ub


def _dynamics_fn(phase: Phase, nx: int, nu: int) -> ca.Function:
    xs, us = ca.SX.sym('x', nx), ca.SX.sym('u', nu)
    return ca.Function('f', [xs, us], [phase.dynamics(xs, us)])


def _transcribe_phase(opti: ca.Opti, ph: Phase, n: int, xs: np.ndarray, us: np.ndarray):
    """Variables (scaled X, U; duration T) and constraints of one phase; returns (X, U, T, f)."""
    nx, nu, m = len(xs), len(us), 2 * n + 1
    X, U, T = opti.variable(nx, m), opti.variable(nu, m), opti.variable()
    Xr, Ur = ca.diag(xs) @ X, ca.diag(us) @ U
    f = _dynamics_fn(ph, nx, nu)
    fx = f.map(m)(Xr, Ur)
    h = T / n
    x0, xm, x1 = Xr[:, 0:m - 1:2], Xr[:, 1:m:2], Xr[:, 2:m:2]
    f0, fm, f1 = fx[:, 0:m - 1:2], fx[:, 1:m:2], fx[:, 2:m:2]
    inv = ca.diag(ca.DM(1.0 / xs))
    opti.subject_to(ca.vec(inv @ (x1 - x0 - h / 6 * (f0 + 4 * fm + f1))) == 0)     # Simpson
    opti.subject_to(ca.vec(inv @ (xm - (x0 + x1) / 2 - h / 8 * (f0 - f1))) == 0)   # Hermite midpoint
    opti.subject_to(opti.bounded(ph.duration[0], T, ph.duration[1]))
    for j in range(nx):
        lo, hi = ph.x_lb[j] / xs[j], ph.x_ub[j] / xs[j]
        if np.isfinite(lo) or np.isfinite(hi):
            opti.subject_to(opti.bounded(lo, X[j, :], hi))
    for j in range(nu):
        opti.subject_to(opti.bounded(ph.u_lb[j] / us[j], U[j, :], ph.u_ub[j] / us[j]))
    path = _conditions(ph.path, nx, nu)
    if path is not None:
        g = path[0].map(m)(Xr, Ur)
        for r in range(g.shape[0]):
            opti.subject_to(opti.bounded(path[1][r], g[r, :], path[2][r]))
    for which, col in (('start', 0), ('end', m - 1)):
        cond = _conditions(getattr(ph, which), nx, nu)
        if cond is not None:
            opti.subject_to(opti.bounded(cond[1], cond[0](Xr[:, col], Ur[:, col]), cond[2]))
    return X, U, T, f


def solve(problem: MultiphaseProblem, n_intervals: Sequence[int], warm: Optional[Solution] = None,
          defect_tol: float = 1e-6) -> Solution:
    """Transcribe and solve on one mesh.

    Parameters
    ----------
    problem : MultiphaseProblem
    n_intervals : sequence of int
        Intervals per phase.
    warm : Solution, optional
        Previous solution (any mesh) to start from; else the phases' guesses.
    defect_tol : float
        Largest accepted scaled collocation defect (-).

    Raises
    ------
    SolverError
        IPOPT did not succeed, or the defect exceeds ``defect_tol``.
    """
    t_start = time.monotonic()
    nx, nu = problem.nx, problem.nu
    xs = np.asarray(problem.x_scale, dtype=float)
    us = np.asarray(problem.u_scale, dtype=float)
    if len(n_intervals) != len(problem.phases):
        raise ValueError(f'{len(n_intervals)} interval counts for {len(problem.phases)} phases')
    opti = ca.Opti()
    vars_, fns = [], []
    cost = 0
    prev_last, prev_u = None, None
    for p, (ph, n) in enumerate(zip(problem.phases, n_intervals)):
        X, U, T, f = _transcribe_phase(opti, ph, int(n), xs, us)
        m = 2 * int(n) + 1
        if p == 0 and problem.x_initial is not None:
            for j, v in enumerate(problem.x_initial):
                if np.isfinite(v):
                    opti.subject_to(X[j, 0] == v / xs[j])
        if prev_last is not None:
            opti.subject_to(X[:, 0] == prev_last)           # linkage: states continuous across phases
        if problem.smoothing > 0:
            cost += problem.smoothing * ca.sumsqr(ca.diff(U, 1, 1))
            if prev_u is not None:
                cost += problem.smoothing * ca.sumsqr(U[:, 0] - prev_u)
        prev_last, prev_u = X[:, m - 1], U[:, m - 1]
        cost += T
        vars_.append((X, U, T, m))
        fns.append(f)
        if warm is not None:
            xg, ug = interp_guess(warm.phases[p], m)
            tg = warm.phases[p].duration
        elif ph.guess is not None:
            xg, ug = ph.guess(np.linspace(0.0, 1.0, m))
            tg = ph.duration_guess
        else:
            xg, ug, tg = np.zeros((nx, m)), np.zeros((nu, m)), ph.duration_guess
        opti.set_initial(X, np.asarray(xg) / xs[:, None])
        opti.set_initial(U, np.asarray(ug).reshape(nu, m) / us[:, None])
        opti.set_initial(T, tg)
    opti.minimize(cost)
    opts = {'print_level': 0, 'sb': 'yes', 'tol': 1e-8, 'acceptable_tol': 1e-6, 'max_iter': 3000}
    opts.update(problem.ipopt)
    opti.solver('ipopt', {'expand': True, 'print_time': False}, opts)
    try:
        sol = opti.solve()
        stats = sol.stats()
        value = sol.value
    except RuntimeError as exc:   # casadi: "Solver failed ... return_status is '...'"
        stats = opti.stats()
        status = str(stats.get('return_status', '')) or str(exc).strip().splitlines()[-1]
        raise SolverError(f'IPOPT failed on the mesh {list(n_intervals)}: {status} after '
                          f'{stats.get("iter_count", "?")} iterations', status) from None
    status = str(stats.get('return_status', 'unknown'))
    if status not in OK_STATUS:
        raise SolverError(f'IPOPT failed on the mesh {list(n_intervals)}: {status}', status)
    phases, defect, err, t0 = [], 0.0, 0.0, 0.0
    for ph, f, (X, U, T, m) in zip(problem.phases, fns, vars_):
        x = xs[:, None] * np.asarray(value(X)).reshape(nx, m)
        u = us[:, None] * np.asarray(value(U)).reshape(nu, m)
        dur = float(value(T))
        h = dur / ((m - 1) // 2)
        defect = max(defect, max_defect(f, x, u, h, xs))
        err = max(err, reintegration_error(f, x, u, h, xs))
        phases.append(PhaseSolution(ph.name, t0 + np.linspace(0.0, dur, m), x.T.copy(), u.T.copy(), dur,
                                    (m - 1) // 2))
        t0 += dur
    out = Solution(phases, status, int(stats.get('iter_count', -1)), float(value(cost)), t0, defect, err,
                   time.monotonic() - t_start)
    if not defect <= defect_tol:
        raise SolverError(f'collocation defect {defect:.3g} above the tolerance {defect_tol:g} on the mesh '
                          f'{list(n_intervals)} (IPOPT: {status})', 'defect_too_large')
    return out


def solve_refined(problem: MultiphaseProblem, meshes: Sequence[Sequence[int]], defect_tol: float = 1e-6,
                  progress: Optional[Callable[[str], None]] = None) -> Solution:
    """Solve on each mesh in turn, each warm-started from the previous solution.

    Parameters
    ----------
    problem : MultiphaseProblem
    meshes : sequence of sequence of int
        Intervals per phase of each mesh, coarse first.
    defect_tol : float
        See :func:`solve`.
    progress : callable, optional
        ``progress(line)`` gets one line before and after each solve.

    Returns
    -------
    Solution
        The last mesh's, with ``meshes`` listing every solve (intervals, status,
        iterations, solve time, defect, total time) and ``solve_time_s`` their sum.
    """
    warm, history, total = None, [], 0.0
    for j, mesh in enumerate(meshes):
        if progress:
            progress(f'mesh {j + 1}/{len(meshes)}: intervals {"+".join(str(n) for n in mesh)} ...')
        warm = solve(problem, mesh, warm, defect_tol)
        total += warm.solve_time_s
        history.append({'intervals': [int(n) for n in mesh], 'status': warm.status, 'iterations': warm.iterations,
                        'solve_time_s': warm.solve_time_s, 'max_defect': warm.max_defect,
                        'max_integration_error': warm.max_integration_error, 'total_time': warm.total_time})
        if progress:
            progress(f'mesh {j + 1}/{len(meshes)}: {warm.status} in {warm.iterations} iterations, '
                     f'{warm.solve_time_s:.2f} s; total time {warm.total_time:.4f} s, max defect '
                     f'{warm.max_defect:.2g}, re-integration error {warm.max_integration_error:.2g}')
    warm.meshes = history
    warm.solve_time_s = total
    return warm
