"""Initial guess of the backlash traverse: a simulated bang-bang traverse.

The coarse mesh of the OCP starts from a physically consistent trajectory
rather than from straight lines between guessed end points:

1. negative contact: u = T_m_max until the shaft torque reaches zero (the gap opens);
2. gap: u = T_m_max, then u = u_min from a switch instant found by bisection
   so that the backlash sides meet with about the wanted speed (zero for a
   soft landing) - the bang-bang shape of a minimum-time traverse;
3. positive contact: u = T_m_max until a reaches a_final.

The engine torque is clipped to [T_m_min, T_m_max] after each step (the
engine saturates). Each mode is linear (:mod:`.model`), so a step is an exact
zero-order-hold update ``x <- Ad x + Bd u``.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from backlash_common.vehicle import Vehicle

from . import model as M

__all__ = ['simulate_guess', 'GuessError']

#: step of the guess simulation (s)
DT = 5e-4
#: longest simulated phase (s)
T_MAX = 2.0


class GuessError(ValueError):
    """The bang-bang guess cannot perform a phase (the request is infeasible with these torque limits)."""


def _zoh(v: Vehicle, mode: str, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of the linear mode (A, B from the model by unit vectors)."""
    n = len(M.STATE_NAMES)
    a = np.column_stack([M.dynamics(v, mode, e, [0.0]) for e in np.eye(n)])
    b = M.dynamics(v, mode, np.zeros(n), [1.0])
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n] = a * dt, b * dt
    e = expm(big)
    return e[:n, :n], e[:n, n]


class _Sim:
    def __init__(self, v: Vehicle, mode: str):
        self.v, self.mode = v, mode
        self.ad, self.bd = _zoh(v, mode, DT)

    def run(self, x0: np.ndarray, u_of_t, stop) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Simulate until ``stop(x)``; (t, x (m, 5), u (m,), stopped)."""
        ts, xs, us = [0.0], [np.asarray(x0, float)], []
        x = xs[0]
        for j in range(int(T_MAX / DT)):
            u = u_of_t(j * DT)
            us.append(u)
            x = self.ad @ x + self.bd * u
            x[M.T_M] = min(max(x[M.T_M], self.v.T_m_min), self.v.T_m_max)
            ts.append((j + 1) * DT)
            xs.append(x)
            if stop(x):
                us.append(u)
                return np.array(ts), np.array(xs), np.array(us), True
        us.append(us[-1])
        return np.array(ts), np.array(xs), np.array(us), False


def _gap(v: Vehicle, x1: np.ndarray, target: float):
    """Gap phase with a bisected switch from T_m_max to u_min; target: wanted omega_b at contact."""
    sim = _Sim(v, 'gap')

    def run(s):
        def stop(x):
            return x[M.THETA_B] >= v.alpha or (M.omega_b(v, x) <= min(target, 0.0) and x[M.THETA_B] > -v.alpha)
        return sim.run(x1, lambda t: v.T_m_max if t < s else v.u_min, stop)

    t, x, u, ok = run(T_MAX)
    if not ok or x[-1, M.THETA_B] < v.alpha:
        raise GuessError(f'the gap cannot be crossed with T_m_max = {v.T_m_max:g} Nm within {T_MAX:g} s')
    lo, hi, best = 0.0, float(t[-1]), (t, x, u)
    for _ in range(22):
        s = 0.5 * (lo + hi)
        t, x, u, ok = run(s)
        hit = ok and x[-1, M.THETA_B] >= v.alpha
        if hit:
            best = (t, x, u)
        if hit and M.omega_b(v, x[-1]) > target:
            hi = s
        else:
            lo = s
    return best


def simulate_guess(v: Vehicle, x0: np.ndarray, a_final: float, impact_speed: float = 0.0) -> list:
    """Bang-bang trajectory per phase: a list of three (t, x (m, 5), u (m,)) from x0.

    Raises
    ------
    GuessError
        T_m_max cannot open the gap, cross it, or reach a_final within 2 s per phase.
    """
    p1 = _Sim(v, 'contact_neg').run(x0, lambda t: v.T_m_max, lambda x: M.shaft_torque(v, 'contact_neg', x) >= 0)
    if not p1[3]:
        raise GuessError(f'T_m_max = {v.T_m_max:g} Nm does not open the gap within {T_MAX:g} s')
    x1 = p1[1][-1].copy()
    x1[M.THETA_B] = -v.alpha
    p2 = _gap(v, x1, impact_speed)
    x2 = p2[1][-1].copy()
    x2[M.THETA_B] = v.alpha
    p3 = _Sim(v, 'contact_pos').run(x2, lambda t: v.T_m_max, lambda x: M.acceleration(v, 'contact_pos', x) >= a_final)
    if not p3[3]:
        raise GuessError(f'T_m_max = {v.T_m_max:g} Nm does not reach a = {a_final:g} m/s^2 within {T_MAX:g} s '
                         'of contact')
    return [p[:3] for p in (p1, p2, p3)]
