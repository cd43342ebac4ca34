"""Data of a multiphase optimal control problem and of its solution, and the checks of a solution.

:class:`Phase` and :class:`MultiphaseProblem` describe the problem that
:mod:`.collocation` transcribes and solves. A phase solution holds the
2 N + 1 points of its N Hermite-Simpson intervals (nodes and midpoints in
time order). :func:`max_defect` recomputes the
scaled collocation defects from the numbers IPOPT returned;
:func:`reintegration_error` integrates each interval anew (RK4, the control
interpolated quadratically through u_k, u_m, u_k+1) and compares with the
next node: an estimate of the mesh's discretisation error, independent of
the collocation equations.
"""
from __future__ import annotations

import dataclasses
from typing import Callable, Optional, Sequence

import casadi as ca
import numpy as np

__all__ = ['Phase', 'MultiphaseProblem', 'PhaseSolution', 'Solution', 'SolverError', 'OK_STATUS', 'interp_guess',
           'max_defect', 'reintegration_error']

#: IPOPT return statuses accepted as a solution
OK_STATUS = ('Solve_Succeeded', 'Solved_To_Acceptable_Level')

#: a boundary or path condition: (expression, lower bound, upper bound); lb == ub for an equality
Condition = tuple

#: (x, u) -> list of :data:`Condition`, in casadi symbols
ConditionFn = Callable[[ca.SX, ca.SX], Sequence[Condition]]


class SolverError(RuntimeError):
    """IPOPT failed, or its solution does not meet the collocation defect tolerance.

    Attributes
    ----------
    status : str
        IPOPT's return status (``'Infeasible_Problem_Detected'``, ...), or
        ``'defect_too_large'``.
    """

    def __init__(self, message: str, status: str):
        super().__init__(message)
        self.status = status


@dataclasses.dataclass
class Phase:
    """One phase: dynamics, bounds and conditions.

    Parameters
    ----------
    name : str
        For messages and results.
    dynamics : callable
        ``dynamics(x, u) -> dx/dt`` in casadi SX (nx x 1).
    duration : (float, float)
        Bounds of the free phase duration (s).
    duration_guess : float
        Its initial guess (s), used when no previous solution is given.
    x_lb, x_ub, u_lb, u_ub : sequence of float
        Simple bounds on every point of the phase (+-inf: none).
    path : callable, optional
        Path conditions on every point.
    start, end : callable, optional
        Conditions on the first / last point of the phase (switching conditions).
    guess : callable, optional
        ``guess(tau) -> (x (nx, m), u (nu, m))`` on normalised times tau in [0, 1].
    """

    name: str
    dynamics: Callable[[ca.SX, ca.SX], ca.SX]
    duration: tuple
    duration_guess: float
    x_lb: Sequence[float]
    x_ub: Sequence[float]
    u_lb: Sequence[float]
    u_ub: Sequence[float]
    path: Optional[ConditionFn] = None
    start: Optional[ConditionFn] = None
    end: Optional[ConditionFn] = None
    guess: Optional[Callable[[np.ndarray], tuple]] = None


@dataclasses.dataclass
class MultiphaseProblem:
    """Minimum total time over phases linked by continuous states.

    Parameters
    ----------
    phases : sequence of Phase
    x_scale, u_scale : sequence of float
        Typical magnitude of each state / control (the variables are scaled by them).
    x_initial : sequence of float, optional
        Fixed initial state of the first phase (NaN: that component free).
    smoothing : float
        Weight of the sum of squared steps of the scaled control (s per unit^2).
    ipopt : dict
        IPOPT options added to the defaults.
    """

    phases: Sequence[Phase]
    x_scale: Sequence[float]
    u_scale: Sequence[float]
    x_initial: Optional[Sequence[float]] = None
    smoothing: float = 0.0
    ipopt: dict = dataclasses.field(default_factory=dict)

    @property
    def nx(self) -> int:
        return len(self.x_scale)

    @property
    def nu(self) -> int:
        return len(self.u_scale)


@dataclasses.dataclass
class PhaseSolution:
    """Solution on one phase: 2 N + 1 points (nodes and midpoints in time order)."""

    name: str
    t: np.ndarray          #: absolute time of the points (s)
    x: np.ndarray          #: states, shape (2N+1, nx)
    u: np.ndarray          #: controls, shape (2N+1, nu)
    duration: float        #: phase duration (s)
    n_intervals: int

    @property
    def t_start(self) -> float:
        return float(self.t[0])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


@dataclasses.dataclass
class Solution:
    """Result of one solve, or of the last mesh of :func:`.collocation.solve_refined`."""

    phases: list
    status: str                 #: IPOPT return status
    iterations: int
    objective: float
    total_time: float           #: sum of the phase durations (s)
    max_defect: float           #: max |collocation defect| / x_scale over all intervals (-)
    max_integration_error: float  #: max |RK4 re-integration of each interval - node| / x_scale (-)
    solve_time_s: float         #: wall time of the solve (s), incl. building the NLP
    meshes: list = dataclasses.field(default_factory=list)  #: one dict per solve of solve_refined

    @property
    def t(self) -> np.ndarray:
        return np.concatenate([p.t for p in self.phases])

    @property
    def x(self) -> np.ndarray:
        return np.vstack([p.x for p in self.phases])

    @property
    def u(self) -> np.ndarray:
        return np.vstack([p.u for p in self.phases])


def interp_guess(prev: PhaseSolution, m: int) -> tuple:
    """Previous phase solution interpolated on m points of normalised time."""
    tau_old = (prev.t - prev.t[0]) / max(prev.duration, 1e-12)
    tau = np.linspace(0.0, 1.0, m)
    x = np.array([np.interp(tau, tau_old, prev.x[:, j]) for j in range(prev.x.shape[1])])
    u = np.array([np.interp(tau, tau_old, prev.u[:, j]) for j in range(prev.u.shape[1])])
    return x, u


def max_defect(f: ca.Function, x: np.ndarray, u: np.ndarray, h: float, scale: np.ndarray) -> float:
    """Max scaled Hermite-Simpson defect of numeric points x (nx, 2N+1), u (nu, 2N+1)."""
    fx = np.array(f.map(x.shape[1])(x, u))
    x0, xm, x1 = x[:, 0:-1:2], x[:, 1::2], x[:, 2::2]
    f0, fm, f1 = fx[:, 0:-1:2], fx[:, 1::2], fx[:, 2::2]
    d1 = (x1 - x0 - h / 6 * (f0 + 4 * fm + f1)) / scale[:, None]
    d2 = (xm - (x0 + x1) / 2 - h / 8 * (f0 - f1)) / scale[:, None]
    return float(max(np.max(np.abs(d1)), np.max(np.abs(d2))))


def reintegration_error(f: ca.Function, x: np.ndarray, u: np.ndarray, h: float, scale: np.ndarray,
                 substeps: int = 8) -> float:
    """Max scaled error of RK4 integration of each interval (quadratic control through u_k, u_m, u_k+1)."""
    n = (x.shape[1] - 1) // 2
    fm = f.map(n)
    xs = x[:, 0:-1:2].copy()
    u0, um, u1 = u[:, 0:-1:2], u[:, 1::2], u[:, 2::2]

    def uq(s):  # Lagrange quadratic in s in [0, 1]
        return u0 * (2 * s - 1) * (s - 1) + um * 4 * s * (1 - s) + u1 * s * (2 * s - 1)
    dt = h / substeps
    for j in range(substeps):
        s = j / substeps
        k1 = np.array(fm(xs, uq(s)))
        k2 = np.array(fm(xs + dt / 2 * k1, uq(s + 0.5 / substeps)))
        k3 = np.array(fm(xs + dt / 2 * k2, uq(s + 0.5 / substeps)))
        k4 = np.array(fm(xs + dt * k3, uq(s + 1.0 / substeps)))
        xs = xs + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(np.max(np.abs((xs - x[:, 2::2]) / scale[:, None])))
