"""Discretisation and stationary Kalman gains for the switched filters.

The thesis designs its filters in continuous time (dx/dt = A x + B u +
K (y - C x)). They run here at a fixed rate 1/T, so each linear mode is
discretised exactly:

    x[k+1] = Ad x[k] + Bd u[k],   Ad = e^{A T},  Bd = int_0^T e^{A s} ds B
    Qd     = int_0^T e^{A s} Qc e^{A' s} ds                 (Van Loan 1978)

with u held over the step (it is the delayed, 10 ms piecewise-constant
torque request), and the stationary gain is that of the discrete filter,

    P = Ad P Ad' - Ad P C' (C P C' + R)^-1 C P Ad' + Qd     (DARE)
    K = P C' (C P C' + R)^-1                                 (measurement update)

used as  x+ = x- + K (y - C x-),  x-[k+1] = Ad x+[k] + Bd u[k].
"""
from __future__ import annotations

import numpy as np

__all__ = ['discretize', 'stationary_gain', 'check_2d']


def check_2d(a, rows: int, cols: int, name: str) -> np.ndarray:
    """Validate a 2-D float array of the given shape (python-control style)."""
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape != (rows, cols):
        raise ValueError(f'{name} must be a {rows}x{cols} array, got shape {a.shape}')
    if not np.all(np.isfinite(a)):
        raise ValueError(f'{name} has non-finite entries')
    return a


def discretize(a: np.ndarray, b: np.ndarray, qc: np.ndarray, dt: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation with process noise (Van Loan).

    Parameters
    ----------
    a, b : ndarray
        Continuous model dx/dt = A x + B u (n x n, n x m).
    qc : ndarray
        Continuous process noise intensity (n x n).
    dt : float
        Sample period (s).

    Returns
    -------
    Ad, Bd, Qd : ndarray
    """
    n = a.shape[0]
    a = check_2d(a, n, n, 'A')
    b = check_2d(b, n, b.shape[1] if np.ndim(b) == 2 else 1, 'B')
    qc = check_2d(qc, n, n, 'Q')
    from scipy.linalg import expm     # (imported here: 0.2 s; the chain worker never discretises)
    m = b.shape[1]
    big = np.zeros((n + m, n + m))
    big[:n, :n] = a
    big[:n, n:] = b
    e = expm(big * dt)
    ad, bd = e[:n, :n], e[:n, n:]
    van = np.zeros((2 * n, 2 * n))
    van[:n, :n] = -a
    van[:n, n:] = qc
    van[n:, n:] = a.T
    ev = expm(van * dt)
    qd = ad @ ev[:n, n:]
    qd = 0.5 * (qd + qd.T)
    return ad, bd, qd


def stationary_gain(ad: np.ndarray, c: np.ndarray, qd: np.ndarray, r: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Stationary measurement-update gain K and prior covariance P (DARE)."""
    from scipy.linalg import solve_discrete_are
    p = solve_discrete_are(ad.T, c.T, qd, r)
    s = c @ p @ c.T + r
    k = np.linalg.solve(s.T, (p @ c.T).T).T
    return k, p
