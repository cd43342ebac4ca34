"""The piecewise affine (PWA) powertrain model of Paper III §5.1, its sets, and a simulator.

Model (Paper III eqs. 13-25): two inertias, a stiff shaft behind a dead-zone
backlash of half gap alpha, a first-order engine, no shaft damping, no
engine delay, the road load lumped into the wheel-side friction b_l (5.6
Nm/(rad/s) on the reference car, SPEC §1) and T_l = 0. State and modes::

    x = [omega_m, omega_l, theta_d, T_m],   theta_d = theta_m / i - theta_l
    dx/dt = A_co x + B u + f_co+   theta_d >= alpha          (co+, positive contact)
            A_bl x + B u           -alpha < theta_d < alpha  (bl, the gap)
            A_co x + B u + f_co-   theta_d <= -alpha         (co-, negative contact)

    A_co = [[-b_m/J_m, 0, -k/(J_m i), 1/J_m],      A_bl = A_co with k = 0
            [0, -b_l/J_l, k/J_l, 0],               B = [0, 0, 0, 1/tau_eng]'
            [1/i, -1, 0, 0],                       f_co+- = +-alpha [k/(J_m i), -k/J_l, 0, 0]'
            [0, 0, 0, -1/tau_eng]]                                            (19-25)

``c`` > 0 adds the shaft damping c (omega_m / i - omega_l) to the shaft
torque in contact (not in Paper III; an option of the laws). Discretised at
the control period with a zero-order hold, exactly per mode: the matrix
exponential of [[A, B, f], [0, 0, 0], [0, 0, 0]] gives (A_d, B_d, f_d) of
x[k+1] = A_d x[k] + B_d u[k] + f_d, the mode chosen by x[k] (eq. 1-3); f is
proportional to alpha, so f_d is stored per unit alpha.

Sets (polytopes H x <= K, Paper III §5.2):

- :func:`almost_contact_set`: eqs. 28-31, theta_d, the relative speed
  omega_m / i - omega_l and T_m in small boxes just before +alpha;
- :func:`accel_target_set`: eq. 27, a >= a_min in co+;
- :func:`damped_target_set`: eq. 36 (approach C), eq. 27 plus the relative
  speed and its derivative (eqs. 32-35) small.

:class:`PWASimulator` propagates the continuous-time PWA system exactly per
mode (matrix exponentials over 1 ms sub-steps, the instants where theta_d
crosses +-alpha located by bisection), the engine torque kept within
[T_m_min, T_m_max]; for tests and figures. ROS-free, numpy/scipy only.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np
from scipy.linalg import expm

from backlash_estimator.kalman import discretize

from ..signals import ControlInput

__all__ = ['PWAModel', 'CO_NEG', 'GAP', 'CO_POS', 'MODES', 'almost_contact_set', 'accel_target_set',
           'damped_target_set', 'tip_in_state', 'PWASimulator', 'SimResult', 'pwa_input', 'mirror']

CO_NEG, GAP, CO_POS = -1, 0, 1
MODES = (CO_NEG, GAP, CO_POS)
#: index of theta_d, omega_m, omega_l, T_m in x
W_M, W_L, TH_D, T_M = 0, 1, 2, 3


class PWAModel:
    """Paper III's PWA model of one car, continuous and discretised at ``dt``.

    Parameters
    ----------
    vehicle : Vehicle
        J_m, J_l, b_m, k, i, tau_eng, limits (its alpha is the default half gap).
    dt : float
        Sampling period (s).
    b_l : float
        Wheel-side friction with the road load lumped in (Nm/(rad/s)).
    c : float
        Shaft damping in contact (Nm/(rad/s)); 0 in Paper III.

    Attributes
    ----------
    a, b, f1 : dict
        Continuous A (4x4), B (4,) and f per unit alpha (4,) per mode.
    ad, bd, fd1 : dict
        The same discretised (zero-order hold, exact).
    """

    def __init__(self, vehicle, dt: float = 0.01, b_l: float = 5.6, c: float = 0.0):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f'PWA model: dt must be > 0, got {dt!r}')
        v = vehicle
        self.vehicle, self.dt, self.b_l, self.c = v, float(dt), float(b_l), float(c)
        self.i, self.k, self.J_m, self.J_l, self.r = v.i, v.k, v.J_m, v.J_l, v.r_wheel
        jm, jl, i, k = v.J_m, v.J_l, v.i, v.k
        a_bl = np.array([[-v.b_m / jm, 0.0, 0.0, 1.0 / jm],
                         [0.0, -b_l / jl, 0.0, 0.0],
                         [1.0 / i, -1.0, 0.0, 0.0],
                         [0.0, 0.0, 0.0, -1.0 / v.tau_eng]])
        a_co = a_bl.copy()
        a_co[W_M, TH_D] = -k / (jm * i)
        a_co[W_L, TH_D] = k / jl
        # damping: T_s += c (omega_m / i - omega_l)
        a_co[W_M, W_M] -= c / (jm * i * i)
        a_co[W_M, W_L] += c / (jm * i)
        a_co[W_L, W_M] += c / (jl * i)
        a_co[W_L, W_L] -= c / jl
        b = np.array([0.0, 0.0, 0.0, 1.0 / v.tau_eng])
        f_pos = np.array([k / (jm * i), -k / jl, 0.0, 0.0])     # per unit alpha (23)
        self.a = {CO_NEG: a_co, GAP: a_bl, CO_POS: a_co}
        self.b = {m: b for m in MODES}
        self.f1 = {CO_NEG: -f_pos, GAP: np.zeros(4), CO_POS: f_pos}
        self.ad, self.bd, self.fd1 = {}, {}, {}
        for m in MODES:      # zero-order hold of [u, alpha] (alpha constant: its offset held exactly too)
            self.ad[m], bf, _ = discretize(self.a[m], np.column_stack([b, self.f1[m]]), np.zeros((4, 4)), self.dt)
            self.bd[m], self.fd1[m] = bf[:, 0], bf[:, 1]

    # ------------------------------------------------------------------ maps
    @staticmethod
    def mode_of(x, alpha: float) -> int:
        """Mode of state x (eq. 18): co+ for theta_d >= alpha, co- for <= -alpha, else the gap."""
        th = x[TH_D]
        return CO_POS if th >= alpha else (CO_NEG if th <= -alpha else GAP)

    def step(self, x, u: float, alpha: float) -> np.ndarray:
        """The discrete PWA map x[k+1] = A_d x + B_d u + f_d of the mode of x."""
        m = self.mode_of(x, alpha)
        return self.ad[m] @ np.asarray(x, float) + self.bd[m] * u + self.fd1[m] * alpha

    def deriv(self, x, u: float, alpha: float) -> np.ndarray:
        """dx/dt of the continuous PWA system at x."""
        m = self.mode_of(x, alpha)
        return self.a[m] @ np.asarray(x, float) + self.b[m] * u + self.f1[m] * alpha

    def accel(self, x, alpha: float) -> float:
        """Chassis acceleration r d omega_l / dt (m/s^2) of the continuous system."""
        return self.r * float(self.deriv(x, 0.0, alpha)[W_L])


def mirror(x) -> np.ndarray:
    """x -> -x: a tip-out in the frame of a tip-in (the model is odd with T_l = 0)."""
    return -np.asarray(x, dtype=float)


def omega_diff_row(i: float) -> np.ndarray:
    """Row of omega_m / i - omega_l."""
    return np.array([1.0 / i, -1.0, 0.0, 0.0])


def almost_contact_set(alpha: float, i: float, theta_min: float, theta_max: float, w_min: float,
                       w_max: float, t_min: float, t_max: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase-1 target of approaches B and C (eqs. 28-31) as H x <= K.

    theta_min <= theta_d <= theta_max, w_min <= omega_m / i - omega_l <= w_max,
    t_min <= T_m <= t_max (alpha is not used: the bounds are absolute).
    """
    wd = omega_diff_row(i)
    h = np.array([[0, 0, 1, 0], [0, 0, -1, 0], wd, -wd, [0, 0, 0, 1], [0, 0, 0, -1]], dtype=float)
    k = np.array([theta_max, -theta_min, w_max, -w_min, t_max, -t_min], dtype=float)
    return h, k


def accel_row(model: PWAModel) -> tuple[np.ndarray, float]:
    """(h, g): the co+ wheel acceleration d omega_l / dt = h x + g alpha (rad/s^2), no input."""
    return model.a[CO_POS][W_L].copy(), float(model.f1[CO_POS][W_L])


def accel_target_set(model: PWAModel, alpha: float, a_min: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase-2 target (eq. 27): chassis acceleration >= a_min (m/s^2) in co+, as H x <= K.

    [0, b_l/J_l, -k/J_l, 0] x <= -a_min / r - k alpha / J_l (with damping the
    row has its c terms too).
    """
    h, g = accel_row(model)
    return -h[None, :], np.array([g * alpha - a_min / model.r])


def damped_target_set(model: PWAModel, alpha: float, a_min: float, w_tol: float,
                      dw_tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Phase-2 target of approach C (eq. 36) as H x <= K.

    a >= a_min (27), |omega_m / i - omega_l| <= w_tol (32) and |H_C x + K_C|
    <= dw_tol (33-35), H_C x + K_C the co+ derivative of the relative speed
    (rad/s^2): reached, the driveline oscillation is small.
    """
    h_a, k_a = accel_target_set(model, alpha, a_min)
    wd = omega_diff_row(model.i)
    hc = wd @ model.a[CO_POS]
    kc = float(wd @ model.f1[CO_POS]) * alpha
    h = np.vstack([h_a, wd, -wd, hc, -hc])
    k = np.concatenate([k_a, [w_tol, w_tol, dw_tol - kc, dw_tol + kc]])
    return h, k


def tip_in_state(model: PWAModel, alpha: float, a0: float = -0.5, v0: float = 5.0) -> tuple[np.ndarray, float]:
    """Steady retardation a0 (m/s^2) at v0 (m/s) in negative contact: (x0, u0).

    Both inertias decelerate alike: T_s = J_l a_l + b_l omega_l, T_m = u0 =
    J_m i a_l + b_m omega_m + T_s / i, theta_d = -alpha + T_s / k (a_l = a0 / r).
    """
    v = model.vehicle
    w_l = v0 / model.r
    a_l = a0 / model.r
    t_s = model.J_l * a_l + model.b_l * w_l
    t_m = model.J_m * model.i * a_l + v.b_m * model.i * w_l + t_s / model.i
    side = -1.0 if t_s < 0 else 1.0
    x0 = np.array([model.i * w_l, w_l, side * alpha + t_s / model.k, t_m])
    return x0, t_m


# ---------------------------------------------------------------------- simulator
@dataclasses.dataclass
class SimResult:
    """A PWA simulation at the sub-step.

    Attributes
    ----------
    t : ndarray
        Time (s).
    x : ndarray (n, 4)
        State [omega_m, omega_l, theta_d, T_m].
    theta_l : ndarray
        Wheel angle (rad).
    u : ndarray
        Request held at each sample (Nm).
    accel : ndarray
        Chassis acceleration (m/s^2).
    mode : ndarray of int
        -1, 0, +1.
    events : list of (t, mode_from, mode_to, omega_diff)
        Mode changes, with the relative speed at the crossing (rad/s).
    log : list
        What the control callback returned besides u (per control period).
    """

    t: np.ndarray
    x: np.ndarray
    theta_l: np.ndarray
    u: np.ndarray
    accel: np.ndarray
    mode: np.ndarray
    events: list
    log: list


class PWASimulator:
    """Continuous-time PWA system, propagated exactly per mode.

    Parameters
    ----------
    model : PWAModel
        Dynamics (its continuous matrices are used).
    alpha : float
        True half gap (rad).
    substep : float
        Propagation and recording step (s); a mode change inside it is
        located by bisection to ``tol`` s.
    """

    def __init__(self, model: PWAModel, alpha: float, substep: float = 0.001, tol: float = 1e-7):
        self.model, self.alpha, self.h, self.tol = model, float(alpha), float(substep), tol
        v = model.vehicle
        self.t_lo, self.t_hi = v.T_m_min, v.T_m_max
        # extended state [x, theta_l]: theta_l' = omega_l
        self._m = {}
        for mode in MODES:
            m = np.zeros((7, 7))
            m[:4, :4] = model.a[mode]
            m[4, W_L] = 1.0
            m[:4, 5] = model.b[mode]
            m[:4, 6] = model.f1[mode] * self.alpha
            self._m[mode] = m
        self._eh = {mode: expm(self._m[mode] * self.h) for mode in MODES}

    def _prop(self, mode: int, s: np.ndarray, u: float, tau: float, full: bool = False) -> np.ndarray:
        e = self._eh[mode] if full else expm(self._m[mode] * tau)
        return e[:5, :5] @ s + e[:5, 5] * u + e[:5, 6]

    def _clamp(self, s: np.ndarray) -> None:
        s[T_M] = min(max(s[T_M], self.t_lo), self.t_hi)

    def _step(self, s: np.ndarray, u: float, events: list, t: float) -> np.ndarray:
        """One sub-step from s with request u, locating crossings of +-alpha."""
        left = self.h
        tt = t
        for _ in range(4):   # at most a few mode changes per sub-step
            mode = PWAModel.mode_of(s, self.alpha)
            end = self._prop(mode, s, u, left, full=(left == self.h))
            if PWAModel.mode_of(end, self.alpha) == mode:
                self._clamp(end)
                return end
            lo, hi = 0.0, left    # bisection on the first instant the mode differs
            while hi - lo > self.tol:
                mid = 0.5 * (lo + hi)
                if PWAModel.mode_of(self._prop(mode, s, u, mid), self.alpha) == mode:
                    lo = mid
                else:
                    hi = mid
            s = self._prop(mode, s, u, hi)
            new = PWAModel.mode_of(s, self.alpha)
            wd = s[W_M] / self.model.i - s[W_L]
            events.append((tt + hi, mode, new, float(wd)))
            tt += hi
            left -= hi
            if left <= 0:
                break
        self._clamp(s)
        return s

    def run(self, x0, t_end: float, control: Callable, dt_ctrl: Optional[float] = None,
            theta_l0: float = 0.0) -> SimResult:
        """Simulate from x0 for t_end s; ``control(t, x, theta_l, accel)`` every dt_ctrl s.

        ``control`` returns u (Nm) or (u, info); u is clipped to [u_min,
        T_m_max] of the vehicle and held over the period (zero-order hold).
        """
        v = self.model.vehicle
        dt_ctrl = self.model.dt if dt_ctrl is None else dt_ctrl
        every = int(round(dt_ctrl / self.h))
        n = int(round(t_end / self.h))
        s = np.concatenate([np.asarray(x0, float), [theta_l0]])
        ts, xs, ths, us, acc, modes, events, log = [], [], [], [], [], [], [], []
        u = 0.0
        for j in range(n + 1):
            t = j * self.h
            a = self.model.accel(s[:4], self.alpha)
            if j % every == 0 and j < n:
                out = control(t, s[:4].copy(), float(s[4]), a)
                if isinstance(out, tuple):
                    out, info = out
                    log.append((t, info))
                u = min(max(float(out), v.u_min), v.T_m_max)
            ts.append(t)
            xs.append(s[:4].copy())
            ths.append(float(s[4]))
            us.append(u)
            acc.append(a)
            modes.append(PWAModel.mode_of(s, self.alpha))
            if j < n:
                s = self._step(s, u, events, t)
        return SimResult(np.array(ts), np.array(xs), np.array(ths), np.array(us), np.array(acc),
                         np.array(modes), events, log)


def pwa_input(model: PWAModel, t: float, x, theta_l: float, alpha: float, accel: float) -> ControlInput:
    """A :class:`ControlInput` (truth) from a PWA state, for running the laws on the PWA model."""
    th_d = float(x[TH_D])
    return ControlInput(t=float(t), theta_m=model.i * (th_d + theta_l), omega_m=float(x[W_M]),
                        theta_l=float(theta_l), omega_l=float(x[W_L]), accel=float(accel), t_m=float(x[T_M]),
                        t_l=0.0, theta_d=th_d, alpha=float(alpha), source='truth')
