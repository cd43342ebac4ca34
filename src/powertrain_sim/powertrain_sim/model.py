"""Linear pieces of the two-inertia powertrain with backlash.

The powertrain of thesis section 2.3.1 (eqs. 2.3-2.8) is piecewise linear:
in each mechanical mode (positive contact, gap, negative contact) and each
engine mode (free first-order lag, saturated at a torque limit) it is a
linear system dx/dt = A x + B w. This module builds those matrices, in the
style of python-control (validated 2-D arrays, ``dynamics(t, x, u)``).

Plant state (this module's order)::

    x = [theta_m, omega_m, theta_l, omega_l, T_m, theta_b]
    w = [u_delayed, T_l]

theta_b is the position in the backlash gap (Nordin et al. 1997). It is
constant (+-alpha) in contact and follows eq. 2.4 in the gap.

The estimators' design models (Paper V eqs. 15-17, Paper IV eqs. 32-35)
live in :mod:`backlash_common.design`: the in-vehicle nodes need them
without the simulator.
"""
from __future__ import annotations

import enum

import numpy as np

from backlash_common.vehicle import Vehicle

__all__ = [
    'BacklashModel', 'Mech', 'EngineMode', 'N_STATE', 'IDX',
    'mode_matrices', 'shaft_torque_row', 'release_row', 'PowertrainModel',
]

N_STATE = 6
IDX = {'theta_m': 0, 'omega_m': 1, 'theta_l': 2, 'omega_l': 3, 'T_m': 4, 'theta_b': 5}


class BacklashModel(str, enum.Enum):
    """Backlash model of the shaft."""

    #: Physical model, eqs. 2.3-2.4 (Nordin et al. 1997). Default.
    PHYSICAL = 'physical'
    #: Dead zone without damping, eq. 2.1.
    DEADZONE = 'deadzone'
    #: Dead zone with damping, eq. 2.2 (not physical: the torque can change
    #: sign while in contact).
    DEADZONE_DAMPED = 'deadzone_damped'


class Mech(enum.IntEnum):
    """Mechanical mode of the backlash."""

    CONTACT_NEG = -1
    GAP = 0
    CONTACT_POS = 1


class EngineMode(enum.IntEnum):
    """Mode of the engine torque state."""

    SAT_LOW = -1
    FREE = 0
    SAT_HIGH = 1


def _check_square(a: np.ndarray, n: int, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[0] != n:
        raise ValueError(f'{name} must be a 2-D array with {n} rows, got shape {a.shape}')
    return a


def shaft_torque_row(v: Vehicle, model: BacklashModel) -> np.ndarray:
    """Row s with T_s = s @ x in contact (eq. 2.3 with theta_b fixed).

    The damping term is dropped for the undamped dead zone (eq. 2.1).
    """
    c = 0.0 if model == BacklashModel.DEADZONE else v.c
    return np.array([v.k / v.i, c / v.i, -v.k, -c, 0.0, -v.k])


def release_row(v: Vehicle, model: BacklashModel) -> np.ndarray:
    """Row r whose sign change releases a contact (r @ x crosses zero).

    Physical model: the shaft torque itself (eq. 2.4: the contact opens when
    the torque would change sign). Dead-zone models: the spring part
    k (theta_d - theta_b), i.e. theta_d leaving the contact region.
    """
    c = v.c if model == BacklashModel.PHYSICAL else 0.0
    return np.array([v.k / v.i, c / v.i, -v.k, -c, 0.0, -v.k])


def mode_matrices(v: Vehicle, mech: Mech, engine: EngineMode,
                  model: BacklashModel = BacklashModel.PHYSICAL) -> tuple[np.ndarray, np.ndarray]:
    """A (6x6) and B (6x2) of one linear mode, dx/dt = A x + B [u_d, T_l].

    Parameters
    ----------
    v : Vehicle
        Vehicle parameters.
    mech : Mech
        Mechanical mode (contact on either side, or gap).
    engine : EngineMode
        Engine torque state free (eq. 2.8) or held at a limit.
    model : BacklashModel
        Shaft/backlash model.
    """
    a = np.zeros((N_STATE, N_STATE))
    b = np.zeros((N_STATE, 2))
    s = shaft_torque_row(v, model) if mech != Mech.GAP else np.zeros(N_STATE)
    a[0, 1] = 1.0
    a[2, 3] = 1.0
    # eq. 2.5 with T_g = T_s / i (2.7)
    a[1] = -s / (v.i * v.J_m)
    a[1, 1] -= v.b_m / v.J_m
    a[1, 4] += 1.0 / v.J_m
    # eq. 2.6
    a[3] = s / v.J_l
    a[3, 3] -= v.b_l / v.J_l
    b[3, 1] = -1.0 / v.J_l
    if engine == EngineMode.FREE:  # eq. 2.8 (delay handled by the caller)
        a[4, 4] = -1.0 / v.tau_eng
        b[4, 0] = 1.0 / v.tau_eng
    if mech == Mech.GAP:
        # eq. 2.4, |theta_b| < alpha: d theta_b = d theta_d + k/c (theta_d - theta_b)
        a[5, 1] = 1.0 / v.i
        a[5, 3] = -1.0
        if model == BacklashModel.PHYSICAL:
            a[5, 0] = v.k / (v.c * v.i)
            a[5, 2] = -v.k / v.c
            a[5, 5] = -v.k / v.c
    return a, b


class PowertrainModel:
    """Nonlinear powertrain with backlash, python-control style.

    ``dynamics(t, x, u)`` evaluates eqs. 2.3-2.8 for state x (order of this
    module) and input u = [u_delayed, T_l]. The engine delay is the caller's
    (it is a shift of the input); torque limits are not part of the vector
    field (the simulator treats them as modes).
    """

    def __init__(self, vehicle: Vehicle, model: BacklashModel = BacklashModel.PHYSICAL):
        self.vehicle = vehicle
        self.model = BacklashModel(model)
        self.nstates = N_STATE
        self.ninputs = 2
        self._mats = {m: mode_matrices(vehicle, m, EngineMode.FREE, self.model) for m in Mech}
        self._release = release_row(vehicle, self.model)

    def mech_mode(self, x: np.ndarray) -> Mech:
        """Mechanical mode implied by state x (eq. 2.4 / 2.1 conditions)."""
        alpha = self.vehicle.alpha
        tb = x[5]
        r = float(self._release @ x)
        if tb >= alpha and r >= 0.0:
            return Mech.CONTACT_POS
        if tb <= -alpha and r <= 0.0:
            return Mech.CONTACT_NEG
        return Mech.GAP

    def dynamics(self, t: float, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """dx/dt of the switched model at state x and input u = [u_d, T_l]."""
        x = np.asarray(x, dtype=float).reshape(-1)
        u = np.asarray(u, dtype=float).reshape(-1)
        if x.shape != (N_STATE,) or u.shape != (2,):
            raise ValueError(f'x must have {N_STATE} and u 2 elements, got {x.shape} and {u.shape}')
        a, b = self._mats[self.mech_mode(x)]
        return a @ x + b @ u

    def shaft_torque(self, x: np.ndarray) -> float:
        """Shaft torque T_s (Nm) at state x (zero in the gap)."""
        mech = self.mech_mode(x)
        if mech == Mech.GAP:
            return 0.0
        return float(shaft_torque_row(self.vehicle, self.model) @ x)
