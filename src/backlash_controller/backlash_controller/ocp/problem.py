"""The minimum-time backlash traverse of thesis Paper II (§7-8, eqs. 23-30), three phases.

Find u(t) and t_F minimising J = t_F (eq. 23) subject to the dynamics (24,
:mod:`.model`), the initial steady retardation (25), the phase changes (26,
27), the final acceleration (28) and the bounds (29, 30)::

    phase 1  contact_neg  from x(0) = steady retardation; T_s <= 0 on the phase;
                          ends when the gap opens: T_s = k (theta_d + alpha) + c omega_d = 0
                          (eq. 26: the backlash model (22) leaves theta_b = -alpha when
                          omega_d + k/c (theta_d - theta_b) turns positive, a linear
                          combination of states a x = 0, as Paper II says)
    phase 2  gap          -alpha <= theta_b <= alpha; ends at contact theta_b = +alpha with
                          omega_b = d theta_b/dt = 0 (eq. 27, variants soft, no_oscillation)
                          or omega_b >= 0 with the jerk just after contact <= jerk_level
                          (variant jerk; or 0 <= omega_b <= impact_speed when given)
    phase 3  contact_pos  T_s >= 0 on the phase; ends at a = a_final (eq. 28);
                          no_oscillation also: omega_d = 0, d omega_d/dt = 0, u = T_m
                          (Paper II Fig. 4: "additional constraints on the speed difference
                          and engine torque at the end point": steady acceleration, nothing
                          left to oscillate)
    bounds   T_m_min <= T_m <= T_m_max (29); u_min <= u <= T_m_max (30)

At contact theta_d - theta_b decays as exp(-k/c t) through the gap (eq. 22),
so theta_d = alpha and omega_d = omega_b to within ~1e-6 rad and ~1e-4 rad/s
after the ~0.1 s in the gap: eq. 27 is the contact condition "theta_d =
+alpha with omega_d = 0" up to that (measured: 5e-7 rad, 4e-5 rad/s).

``jerk``: Paper II Fig. 3 lets the sides meet at a positive speed, "a jerk
at the impact ... on the same magnitude as in the simulations of feedback
controllers in (Lagerberg and Egardt, 2002)" (Paper I). The thesis gives no
number. Paper I tuned its controllers to the contact jerk of the industrial
traverse (thesis Fig. 3.5/3.6 captions: "the maximum jerk at contact is
approximately equal to the result in Figure 3.2"); these figures and
Paper II Fig. 3 plot the jerk on the same -20..40 m/s^3 axis (the curves
themselves are not in the text), so 35 m/s^3 is taken as the level, an
assumption. Paper II defines the jerk as the acceleration
derivative, which on its solution is the continuous model's da/dt within a
phase (the step of a by r c omega_d / J_l at contact sits on a phase border).
So the default ``jerk`` variant bounds that jerk just after contact::

    da/dt(t_c+) = r (k omega_d + c d omega_d/dt - b_l d omega_l/dt) / J_l <= jerk_level = 35 m/s^3

(the derivatives of the contact mode at the contact state), with
omega_b >= 0; the impact speed follows (1.55 rad/s on the reference car,
which gives the thesis's contact at 0.11 s and response at 0.15 s). An
explicit ``impact_speed`` bound (Paper II's own formulation: "the relative
speed at contact is constrained to a positive value") replaces the jerk bound.
Measured with this project's contact_jerk (10 ms window, which includes the
step) that traverse has a larger jerk than the Paper I controllers here;
:func:`impact_speed_for_jerk` gives the impact speed that keeps the windowed
measure at a level instead (0.67 rad/s for 35 m/s^3).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from backlash_common.vehicle import Vehicle

from . import model as M
from .collocation import MultiphaseProblem, Phase
from .guess import simulate_guess

__all__ = ['VARIANTS', 'OcpInfeasible', 'JERK_ACCEPTED', 'JERK_WINDOW', 'A_START', 'V_START', 'MIN_A_FINAL',
           'impact_speed_for_jerk', 'initial_state', 'check_request', 'build_problem']

VARIANTS = ('soft', 'jerk', 'no_oscillation')
#: jerk accepted at contact (Paper I level, m/s^3; see the module notes)
JERK_ACCEPTED = 35.0
#: window of the jerk metric (s), as powertrain_sim.metrics (the 10 ms ECS period)
JERK_WINDOW = 0.01
#: SPEC section 6 tip-in start: steady retardation (m/s^2) at vehicle speed (m/s)
A_START, V_START = -0.5, 5.0
#: smallest a_final (m/s^2): below it phase 3 shrinks to nothing
MIN_A_FINAL = 0.05


class OcpInfeasible(ValueError):
    """The request cannot be met with the vehicle's torque limits (found before solving)."""


def impact_speed_for_jerk(v: Vehicle, jerk: float = JERK_ACCEPTED, window: float = JERK_WINDOW) -> float:
    """Impact speed omega_d (rad/s) whose contact jerk, over ``window``, is about ``jerk`` (m/s^3).

    At contact the shaft torque steps by c omega_d and then rises at about
    k omega_d, so a(t_c + w) - a(t_c-) = r (c + k w) omega_d / J_l, i.e.
    jerk = r (c + k w) omega_d / (J_l w) (the engine-torque term of d omega_d/dt
    neglected: T_m is small at contact).
    """
    return float(jerk * v.J_l * window / (v.r_wheel * (v.c + v.k * window)))


def initial_state(v: Vehicle, a_start: float = A_START, v_start: float = V_START) -> np.ndarray:
    """Steady retardation in negative contact (eq. 25), see :func:`.model.steady_contact`.

    On the reference car (b_l = b_m = 0) the retardation is all engine
    braking: T_s = J_l a / r = -212 Nm, T_m = -23.1 Nm, theta_d = -alpha - 0.0212 rad.

    Raises
    ------
    OcpInfeasible
        The state is not in negative contact, or its T_m is outside the torque limits.
    """
    x0 = M.steady_contact(v, a_start, v_start, -1)
    ts = M.shaft_torque(v, 'contact_neg', x0)
    if not ts < 0:
        raise OcpInfeasible(f'the start (a = {a_start:g} m/s^2 at {v_start:g} m/s) is not in negative contact: '
                            f'shaft torque {ts:.1f} Nm >= 0')
    tm = x0[M.T_M]
    if not v.T_m_min <= tm <= v.T_m_max:
        bound = 'T_m_min' if tm < v.T_m_min else 'T_m_max'
        raise OcpInfeasible(f'the start (a = {a_start:g} m/s^2 at {v_start:g} m/s) needs T_m = {tm:.1f} Nm, '
                            f'outside the bound {bound} = {getattr(v, bound):g} Nm')
    return x0


def check_request(v: Vehicle, a_final: float, v_start: float = V_START) -> float:
    """Refuse, before solving, an a_final the engine cannot hold at steady state; returns its steady T_m.

    Steady acceleration a in positive contact needs (b terms at the start speed)
    T_m = J_m i a / r + b_m omega_m + (J_l a / r + b_l omega_l) / i <= T_m_max.

    Raises
    ------
    OcpInfeasible
        Naming the bound and the numbers.
    ValueError
        a_final not finite or below :data:`MIN_A_FINAL`.
    """
    if not (isinstance(a_final, (int, float)) and math.isfinite(a_final)) or a_final < MIN_A_FINAL:
        raise ValueError(f'a_final must be a finite number >= {MIN_A_FINAL:g} m/s^2 (a tip-in), got {a_final!r}')
    tm = float(M.steady_contact(v, a_final, v_start, +1)[M.T_M])
    if tm > v.T_m_max:
        tm0 = float(M.steady_contact(v, 0.0, v_start, +1)[M.T_M])
        per = float(M.steady_contact(v, 1.0, v_start, +1)[M.T_M]) - tm0     # steady T_m is affine in a
        a_max = (v.T_m_max - tm0) / per
        raise OcpInfeasible(f'a_final = {a_final:g} m/s^2 is infeasible: at steady state it needs T_m = {tm:.1f} Nm '
                            f'(J_m i a / r + J_l a / (r i) + friction), above the bound T_m_max = {v.T_m_max:g} Nm '
                            f'of the vehicle; the largest steady acceleration is {a_max:.3g} m/s^2')
    return tm


def _guess_fn(t: np.ndarray, x: np.ndarray, u: np.ndarray):
    tau = (t - t[0]) / max(t[-1] - t[0], 1e-12)

    def fn(tt):
        xs = np.array([np.interp(tt, tau, x[:, j]) for j in range(x.shape[1])])
        return xs, np.interp(tt, tau, u)[None, :]
    return fn


def build_problem(v: Vehicle, x0: np.ndarray, variant: str, a_final: float, jerk_level: float = JERK_ACCEPTED,
                  impact_speed: Optional[float] = None, smoothing: float = 1e-5) -> MultiphaseProblem:
    """The three-phase OCP from x0 (see the module notes), with the bang-bang guess of :mod:`.guess`.

    Parameters
    ----------
    v : Vehicle
    x0 : array (5,)
        Initial state (:func:`initial_state`).
    variant : {'soft', 'jerk', 'no_oscillation'}
    a_final : float
        Final chassis acceleration (m/s^2).
    jerk_level : float
        Variant jerk: largest jerk just after contact (m/s^3), unless ``impact_speed`` is given.
    impact_speed : float, optional
        Variant jerk: largest omega_b at contact (rad/s), instead of the jerk bound.
    smoothing : float
        Weight of the squared steps of the scaled request (s); 1e-5 changes t_F by ~3e-5 s.
    """
    if variant not in VARIANTS:
        raise ValueError(f'variant must be one of {VARIANTS}, got {variant!r}')
    w_imp, w_guess = 0.0, 0.0
    if variant == 'jerk':
        if impact_speed is not None:
            w_imp = w_guess = float(impact_speed)
            if not (math.isfinite(w_imp) and w_imp > 0):
                raise ValueError(f'impact_speed must be a finite number > 0 rad/s, got {impact_speed!r}')
        else:
            if not (isinstance(jerk_level, (int, float)) and math.isfinite(jerk_level) and jerk_level > 0):
                raise ValueError(f'jerk_level must be a finite number > 0 m/s^3, got {jerk_level!r}')
            w_imp = math.inf
            # the spring part alone: omega_d = jerk J_l / (r k) (T_m is small at contact)
            w_guess = jerk_level * v.J_l / (v.r_wheel * v.k)
    guess = simulate_guess(v, x0, a_final, w_guess)
    inf = math.inf
    alpha = v.alpha
    x_lb = [-inf, -inf, -inf, v.T_m_min, -alpha]
    x_ub = [inf, inf, inf, v.T_m_max, alpha]
    u_lb, u_ub = [v.u_min], [v.T_m_max]

    def dyn(mode):
        return lambda x, u: M.dynamics(v, mode, x, u)

    def gap_end(x, u):
        conds = [(x[M.THETA_B], alpha, alpha), (M.omega_b(v, x), 0.0, w_imp)]
        if variant == 'jerk' and impact_speed is None:
            conds.append((M.jerk(v, 'contact_pos', x), -inf, jerk_level))   # just after contact
        return conds

    def final(x, u):
        conds = [(M.acceleration(v, 'contact_pos', x), a_final, a_final)]
        if variant == 'no_oscillation':
            dx = M.dynamics(v, 'contact_pos', x, u)
            conds += [(x[M.OMEGA_D], 0.0, 0.0), (dx[M.OMEGA_D], 0.0, 0.0), (u[0] - x[M.T_M], 0.0, 0.0)]
        return conds

    spec = [('contact_neg', lambda x, u: [(M.shaft_torque(v, 'contact_neg', x), -inf, 0.0)],
             lambda x, u: [(M.shaft_torque(v, 'contact_neg', x), 0.0, 0.0)]),
            ('gap', None, gap_end),
            ('contact_pos', lambda x, u: [(M.shaft_torque(v, 'contact_pos', x), 0.0, inf)], final)]
    phases = []
    for (mode, path, end), (t, x, u) in zip(spec, guess):
        dur = float(t[-1] - t[0])
        if variant == 'no_oscillation' and mode == 'contact_pos':
            dur *= 2.0   # the oscillation must be stopped too: a longer phase 3
        phases.append(Phase(mode, dyn(mode), (1e-4, 5.0), dur, x_lb, x_ub, u_lb, u_ub, path=path, end=end,
                            guess=_guess_fn(t, x, u)))
    x_scale = [max(abs(x0[M.THETA_D]), alpha), 1.0, max(abs(x0[M.OMEGA_L]), 1.0),
               max(abs(v.T_m_max), abs(v.T_m_min)) / 2, alpha]
    return MultiphaseProblem(phases, x_scale, [max(abs(v.T_m_max), abs(v.u_min)) / 2],
                             x_initial=list(x0), smoothing=smoothing)
