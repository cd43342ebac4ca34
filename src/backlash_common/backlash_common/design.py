"""Design models of the estimators, in the thesis's state order.

The backlash-free 6-state model of the size estimator (Paper V eqs. 15-17)
and the switched 7-state model of the state estimator (Paper IV eqs.
32-35). They are the estimators' models of the car, not the simulator's
plant (:mod:`powertrain_sim.model`), and live here so that the in-vehicle
nodes run without the simulator.
"""
from __future__ import annotations

import numpy as np

from .vehicle import Vehicle

__all__ = ['backlash_free_matrices', 'switched_matrices']


def _check_square(a: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != n:
        raise ValueError(f'{name} must be a 2-D array with {n} rows, got shape {a.shape}')
    return a


def backlash_free_matrices(v: Vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Backlash-free design model of the size estimator (Paper V eqs. 15-17).

    State [theta_m omega_m theta_l omega_l T_l T_m], input u (delayed request),
    output [theta_m theta_l].
    """
    k, c, i, jm, jl = v.k, v.c, v.i, v.J_m, v.J_l
    a = np.array([
        [0, 1, 0, 0, 0, 0],
        [-k / (jm * i ** 2), -(c / i ** 2 + v.b_m) / jm, k / (jm * i), c / (jm * i), 0, 1 / jm],
        [0, 0, 0, 1, 0, 0],
        [k / (jl * i), c / (jl * i), -k / jl, -(c + v.b_l) / jl, -1 / jl, 0],
        [0, 0, 0, 0, 0, 0],
        [0, 0, 0, 0, 0, -1 / v.tau_eng],
    ], dtype=float)
    b = np.array([[0], [0], [0], [0], [0], [1 / v.tau_eng]], dtype=float)
    cm = np.array([[1, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0]], dtype=float)
    return a, b, cm


def switched_matrices(v: Vehicle) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Switched design model of the state estimator (Paper IV eqs. 32-35).

    State [theta_m omega_m theta_l omega_l T_l T_m theta_b]; returns
    (A_co, A_bl, B, C).
    """
    k, c, i, jm, jl = v.k, v.c, v.i, v.J_m, v.J_l
    a6, b6, _ = backlash_free_matrices(v)
    a_co = np.zeros((7, 7))
    a_co[:6, :6] = a6
    a_co[1, 6] = k / (jm * i)     # eq. 32: theta_b enters the shaft torque
    a_co[3, 6] = -k / jl
    a_bl = np.zeros((7, 7))
    a_bl[0, 1] = 1
    a_bl[1, 1] = -v.b_m / jm
    a_bl[1, 5] = 1 / jm
    a_bl[2, 3] = 1
    a_bl[3, 3] = -v.b_l / jl
    a_bl[3, 4] = -1 / jl
    a_bl[5, 5] = -1 / v.tau_eng
    a_bl[6] = [k / (c * i), 1 / i, -k / c, -1, 0, 0, -k / c]  # eq. 30
    b = np.zeros((7, 1))
    b[5, 0] = 1 / v.tau_eng
    cm = np.zeros((2, 7))
    cm[0, 0] = 1
    cm[1, 2] = 1
    return (_check_square(a_co, 7, 'A_co'), _check_square(a_bl, 7, 'A_bl'), b, cm)
