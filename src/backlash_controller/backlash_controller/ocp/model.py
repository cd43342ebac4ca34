"""The powertrain of Paper II per phase (eqs. 17-22), for casadi symbols and numpy arrays alike.

State and input of the optimal control problem::

    x = [theta_d, omega_d, omega_l, T_m, theta_b],   u = [u]   (requested torque, Nm)

theta_d = theta_m / i - theta_l is the total shaft displacement and
omega_d = omega_m / i - omega_l its rate, the relative speed of the two ends
(equivalent to Paper II's x = [theta_m, omega_m, theta_l, omega_l, T_m,
theta_b], eq. 31: nothing depends on the absolute angles, and omega_d keeps
the relative speed, small beside omega_m, well scaled). omega_m = i
(omega_d + omega_l). theta_b is the position in the backlash (Nordin et al.
1997), -alpha <= theta_b <= alpha.

In each of the three backlash modes the model is linear:

- contact (``contact_neg``: theta_b = -alpha, ``contact_pos``: theta_b =
  +alpha, d theta_b/dt = 0): T_s = k (theta_d - theta_b) + c omega_d (eq. 21
  with omega_b = 0);
- gap (``gap``): T_s = 0 and d theta_b/dt = omega_d + k/c (theta_d - theta_b)
  (eq. 22, |theta_b| < alpha);

and in all of them (eqs. 17-20; T_l = 0, the road load is b_l omega_l)::

    J_m d omega_m/dt = T_m - T_s / i - b_m omega_m
    J_l d omega_l/dt = T_s - b_l omega_l
    d omega_d/dt     = (d omega_m/dt) / i - d omega_l/dt
    d T_m/dt         = (u - T_m) / tau_eng          (the delay L_e: a time shift, see problem.py)

Chassis acceleration a = r_wheel d omega_l/dt; jerk da/dt.
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from backlash_common.vehicle import Vehicle

__all__ = ['STATE_NAMES', 'MODES', 'THETA_D', 'OMEGA_D', 'OMEGA_L', 'T_M', 'THETA_B', 'shaft_torque',
           'dynamics', 'acceleration', 'jerk', 'omega_b', 'omega_m', 'steady_contact', 'propagate']

STATE_NAMES = ('theta_d', 'omega_d', 'omega_l', 'T_m', 'theta_b')
THETA_D, OMEGA_D, OMEGA_L, T_M, THETA_B = range(5)
#: backlash modes: contact on the negative side, in the gap, contact on the positive side
MODES = ('contact_neg', 'gap', 'contact_pos')


def _stack(items, like):
    """casadi column for symbolic ``like``, else a numpy array (row-wise for 2-D inputs)."""
    if isinstance(like, (ca.SX, ca.MX, ca.DM)):
        return ca.vertcat(*items)
    return np.array(items)


def shaft_torque(v: Vehicle, mode: str, x):
    """Shaft torque T_s (Nm), eq. 21 in contact, 0 in the gap."""
    if mode == 'gap':
        return 0.0 * x[THETA_D]
    return v.k * (x[THETA_D] - x[THETA_B]) + v.c * x[OMEGA_D]


def omega_m(v: Vehicle, x):
    """Engine speed omega_m = i (omega_d + omega_l) (rad/s)."""
    return v.i * (x[OMEGA_D] + x[OMEGA_L])


def omega_b(v: Vehicle, x):
    """Backlash speed d theta_b/dt = omega_d + k/c (theta_d - theta_b) of the gap mode (rad/s), eq. 22."""
    return x[OMEGA_D] + v.k / v.c * (x[THETA_D] - x[THETA_B])


def _accels(v: Vehicle, mode: str, x):
    ts = shaft_torque(v, mode, x)
    dwm = (x[T_M] - ts / v.i - v.b_m * omega_m(v, x)) / v.J_m      # eq. 17, T_g = T_s / i (19)
    dwl = (ts - v.b_l * x[OMEGA_L]) / v.J_l                          # eq. 18
    return ts, dwm, dwl


def dynamics(v: Vehicle, mode: str, x, u):
    """dx/dt in backlash mode ``mode`` (see the module notes); u is the engine-lag input (Nm)."""
    if mode not in MODES:
        raise ValueError(f'mode must be one of {MODES}, got {mode!r}')
    ts, dwm, dwl = _accels(v, mode, x)
    dtb = omega_b(v, x) if mode == 'gap' else 0.0 * x[THETA_B]
    return _stack([x[OMEGA_D], dwm / v.i - dwl, dwl, (u[0] - x[T_M]) / v.tau_eng, dtb], x[THETA_D])


def acceleration(v: Vehicle, mode: str, x):
    """Chassis acceleration a = r_wheel d omega_l/dt (m/s^2)."""
    return v.r_wheel * _accels(v, mode, x)[2]


def jerk(v: Vehicle, mode: str, x):
    """Chassis jerk da/dt (m/s^3) of the continuous model (the step of a at contact not included).

    Contact: dT_s/dt = k omega_d + c d omega_d/dt (theta_b fixed); gap: T_s = 0.
    """
    ts, dwm, dwl = _accels(v, mode, x)
    dts = 0.0 * x[THETA_D] if mode == 'gap' else v.k * x[OMEGA_D] + v.c * (dwm / v.i - dwl)
    return v.r_wheel * (dts - v.b_l * dwl) / v.J_l


def steady_contact(v: Vehicle, accel: float, speed: float, side: int) -> np.ndarray:
    """State of steady acceleration ``accel`` in contact on ``side`` (-1, +1) at vehicle speed ``speed``.

    Both inertias accelerate alike (omega_d = 0, d omega_m/dt = i d omega_l/dt =
    i a / r_wheel), so from eqs. 17-18::

        T_s = J_l a / r_wheel + b_l omega_l
        T_m = J_m i a / r_wheel + b_m omega_m + T_s / i
        theta_d = side * alpha + T_s / k

    With b_m = b_l = 0 (the reference car) the state is exactly steady apart
    from the speeds; with friction it drifts slowly as the speeds change.
    """
    wl = speed / v.r_wheel
    ts = v.J_l * accel / v.r_wheel + v.b_l * wl
    tm = v.J_m * v.i * accel / v.r_wheel + v.b_m * v.i * wl + ts / v.i
    return np.array([side * v.alpha + ts / v.k, 0.0, wl, tm, side * v.alpha])


def propagate(v: Vehicle, mode: str, x: np.ndarray, u: float, duration: float) -> np.ndarray:
    """State after ``duration`` s in ``mode`` at constant input u (RK4, steps of <= 0.5 ms)."""
    n = max(1, int(math.ceil(duration / 5e-4)))
    dt = duration / n
    x = np.asarray(x, dtype=float).copy()
    uu = [u]
    for _ in range(n):
        k1 = dynamics(v, mode, x, uu)
        k2 = dynamics(v, mode, x + dt / 2 * k1, uu)
        k3 = dynamics(v, mode, x + dt / 2 * k2, uu)
        k4 = dynamics(v, mode, x + dt * k3, uu)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x
