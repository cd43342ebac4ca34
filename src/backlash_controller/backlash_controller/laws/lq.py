"""``lq``: linear state feedback with integral action in contact (Paper III §4).

Paper III uses "a linear state feedback controller (LQ), roughly tuned to
reduce the oscillations when the system is in contact mode; integral
action is used to reach the desired acceleration; bumpless transfer
initialises the control signal" when it takes over. Here it is the
contact-mode law; in the gap the modified backlash law (eq. 17 of Paper I)
steers the engine side onto the wheel side, as in ``switching_mod``, aiming
``landing_offset`` beyond the contact on tip-ins and ``landing_offset_out``
on tip-outs: the engine's torque range is lopsided (T_m_min = -50 Nm,
T_m_max = 200 Nm on the reference car), so it accelerates into the gap
hard and brakes weakly on a tip-in and the other way round on a tip-out.

Design model, contact on side s (theta_i = s alpha), b_m = b_l = 0 part of
the dynamics (the rest, with the road load, is a disturbance that the
integral removes)::

    x = [theta_s, omega_d, T_m, z],  theta_s = theta_d - theta_i,  omega_d = omega_m / i - omega_l
    T_s = k theta_s + c omega_d
    d theta_s / dt = omega_d
    d omega_d / dt = T_m / (J_m i) - T_s (1 / (J_m i^2) + 1 / J_l)
    d T_m / dt     = (u - T_m) / tau_eng
    d z / dt       = a - a_ref,   a = r T_s / J_l

discretised (zero-order hold) at the control period; the gain K of the
discrete LQ problem min sum x' Q x + r_u u^2, Q = diag(q_twist, q_osc,
q_torque, q_int), plus r_du (u[k] - u[k-1])^2, a penalty on the change of
the request per period that keeps the request smooth on noisy estimates,
from the discrete Riccati equation, with the engine delay as d = L_e / dt
stored past requests in the state. u = -K x. The
integral state is initialised (and back-calculated after limits) so that
u continues from the previous request: bumpless transfer, anti-windup.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

import numpy as np
from scipy.linalg import solve_discrete_are

from backlash_estimator.kalman import discretize
from backlash_estimator.params import ParamSpec, ValidatedParams

from ..base import BACKLASH, CONTACT, Controller
from .switching import backlash_mod_law

__all__ = ['LQ', 'LQParams', 'lq_gain', 'lq_model']

_POS = ParamSpec('weight', lambda v: v > 0, '> 0')


@dataclasses.dataclass(frozen=True)
class LQParams(ValidatedParams):
    """Weights of the contact-mode LQ and the backlash-mode law."""

    q_int: float = 1.0e4           #: weight on the integral of the acceleration error ((m/s)^-2)
    q_osc: float = 1.0e3           #: weight on the relative speed omega_d ((rad/s)^-2)
    q_twist: float = 1.0           #: weight on the twist theta_s (rad^-2)
    q_torque: float = 1.0e-4       #: weight on T_m (Nm^-2)
    r_u: float = 1.0e-2            #: weight on the request (Nm^-2)
    r_du: float = 0.0              #: weight on the change of the request per period (Nm^-2)
    k5: float = 8.0e3              #: backlash law, s^0 coefficient (1/s^3)
    k6: float = 1.2e3              #: backlash law, s^1 coefficient (1/s^2)
    k7: float = 60.0               #: backlash law, s^2 coefficient (1/s)
    landing_offset: float = 0.01   #: aim this far beyond the contact, tip-ins (rad)
    landing_offset_out: float = 0.01   #: the same on tip-outs (rad)
    gap_at_tip: bool = False       #: the gap-mode law from the tip-in/out on (see the arbiter)
    contact_lead: float = 0.0      #: contact mode this long before the predicted contact (s)
    steady_after: float = 0.0      #: steady-driving gain after this long with an unchanged a_ref in contact (s; 0: off)
    r_du_steady: float = 0.0       #: r_du of the steady-driving gain (Nm^-2)
    steady_blend: float = 0.5      #: the gain moves to the steady one over this long (s)

    SOURCE = 'controller lq'
    SPEC = {
        'q_int': _POS, 'q_osc': _POS, 'q_twist': _POS, 'q_torque': _POS, 'r_u': _POS,
        'r_du': ParamSpec('weight', lambda v: v >= 0, '>= 0'),
        'k5': _POS, 'k6': _POS, 'k7': _POS,
        'landing_offset': ParamSpec('aim beyond the contact (rad)', lambda v: 0 <= v <= 0.2, 'within [0, 0.2] rad'),
        'landing_offset_out': ParamSpec('aim beyond the contact on tip-outs (rad)', lambda v: 0 <= v <= 0.2,
                                        'within [0, 0.2] rad'),
        'contact_lead': ParamSpec('lead of the contact mode (s)', lambda v: 0 <= v <= 0.1, 'within [0, 0.1] s'),
        'steady_after': ParamSpec('time before the steady-driving gain (s)', lambda v: 0 <= v <= 60,
                                  'within [0, 60] s'),
        'r_du_steady': ParamSpec('weight', lambda v: v >= 0, '>= 0'),
        'steady_blend': ParamSpec('blend time (s)', lambda v: 0 <= v <= 10, 'within [0, 10] s'),
    }


def lq_model(v) -> tuple[np.ndarray, np.ndarray]:
    """Continuous design model (A 4x4, B 4x1) on [theta_s, omega_d, T_m, z] (see module notes)."""
    jm_i = v.J_m * v.i
    g = 1.0 / (v.J_m * v.i ** 2) + 1.0 / v.J_l
    a = np.array([
        [0.0, 1.0, 0.0, 0.0],
        [-v.k * g, -v.c * g, 1.0 / jm_i, 0.0],
        [0.0, 0.0, -1.0 / v.tau_eng, 0.0],
        [v.r_wheel * v.k / v.J_l, v.r_wheel * v.c / v.J_l, 0.0, 0.0],
    ])
    b = np.array([[0.0], [0.0], [1.0 / v.tau_eng], [0.0]])
    return a, b


def lq_gain(v, params: LQParams, dt: float, keep_prev: bool = False) -> np.ndarray:
    """State-feedback gain K (1 x (4 + h)) of the discrete LQ problem at period dt.

    The engine delay L_e is d = round(L_e / dt) periods of input delay: the
    design state is [theta_s, omega_d, T_m, z, u[k-1], ..., u[k-h]], h = d
    (h = 1 when d = 0 and r_du > 0 or ``keep_prev``: u[k-1] is then kept
    for the rate penalty only). The cost per period is::

        x' Q x + r_u u[k]^2 + r_du (u[k] - u[k-1])^2
          = x' Q' x + (r_u + r_du) u^2 + 2 x' N u,   Q' = Q + r_du e4 e4',  N = -r_du e4

    (e4 picks u[k-1]); K = (R + G' P G)^-1 (G' P F + N') with P from the
    discrete Riccati equation with the cross term N.
    """
    a, b = lq_model(v)
    f, g, _ = discretize(a, b, np.zeros((4, 4)), dt)
    d = int(round(v.L_e / dt))
    h = max(d, 1 if (params.r_du > 0 or keep_prev) else 0)
    n = 4 + h
    fa = np.zeros((n, n))
    ga = np.zeros((n, 1))
    fa[:4, :4] = f
    if d == 0:
        ga[:4] = g
    else:
        fa[:4, 4 + d - 1:4 + d] = g    # the oldest stored request acts now
    if h:
        ga[4, 0] = 1.0                 # u[k] is stored
        for j in range(5, n):
            fa[j, j - 1] = 1.0         # shift
    q = np.zeros((n, n))
    q[:4, :4] = np.diag([params.q_twist, params.q_osc, params.q_torque, params.q_int])
    r = np.array([[params.r_u + params.r_du]])
    cross = np.zeros((n, 1))
    if params.r_du > 0:
        q[4, 4] += params.r_du
        cross[4, 0] = -params.r_du
    p = solve_discrete_are(fa, ga, q, r, s=cross)
    return np.linalg.solve(r + ga.T @ p @ ga, ga.T @ p @ fa + cross.T)


class LQ(Controller):
    """LQ acceleration controller in contact, eq. 17 in the gap.

    Gain scheduling (``steady_after`` > 0): after ``steady_after`` s in
    contact with an unchanged a_ref the gain moves, linearly over
    ``steady_blend`` s, to the one of ``r_du_steady`` (steady driving: a
    smooth request on noisy estimates matters more than bandwidth); the
    transient gain returns at once at the next change of a_ref or gap. At
    every change of gain the integral is re-derived from the last applied
    request, so that the request continues (bumpless).
    """

    name = 'lq'
    switching = True

    def __init__(self, vehicle, params: LQParams = LQParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        sched = params.steady_after > 0
        self.K_transient = lq_gain(vehicle, params, dt, keep_prev=sched)[0]
        self.K_steady = (lq_gain(vehicle, dataclasses.replace(params, r_du=params.r_du_steady), dt,
                                 keep_prev=True)[0] if sched else None)
        for k in (self.K_transient, self.K_steady):
            if k is not None and not abs(k[3]) > 0:
                raise ValueError('controller lq: the integral gain came out zero; raise q_int')
        self.delay_steps = len(self.K_transient) - 4        #: requests in flight the gain feeds back (d)
        self._hist = [0.0] * self.delay_steps              # u[k-1] .. u[k-d] (Nm)
        self.z = None           # integral state; None: initialise bumplessly at the next update
        self._resume = 0.0
        self._use(self.K_transient)
        self.steady = 0.0       # weight of the steady-driving gain in use (0..1)
        self._quiet = 0.0       # s in contact with an unchanged a_ref
        self._a_ref = math.nan
        self._x = np.zeros(len(self._kx))
        self._applied = 0.0

    def _use(self, k: np.ndarray) -> None:
        self.K = k
        self._kx = np.concatenate([k[:3], k[4:]])   # all but the integral's gain

    def reset(self, inp, u_prev: float, history: Optional[Sequence[float]] = None) -> None:
        """Continue from u_prev (Nm); ``history``: the requests before the takeover, latest first (Nm),
        the delay states (a law that hands over knows them; None or too short: u_prev for the rest)."""
        self.z = None
        self._resume = float(u_prev)
        self._applied = float(u_prev)
        known = [float(u) for u in (history or ())][:len(self._hist)]
        self._hist = known + [known[-1] if known else float(u_prev)] * (len(self._hist) - len(known))
        self.mode = CONTACT
        self._quiet = 0.0
        self._set_steady(0.0)

    def _set_steady(self, w: float) -> None:
        if w != self.steady:
            self.steady = w
            self._use(self.K_transient if w <= 0 else (1.0 - w) * self.K_transient + w * self.K_steady)
            if self.z is not None:           # bumpless: the integral takes up the change of gain
                self.z = (-self._applied - float(self._kx @ self._x)) / self.K[3]

    def _state(self, inp, side: int) -> np.ndarray:
        v = self.vehicle
        return np.array([inp.theta_d - side * inp.alpha, inp.omega_d(v.i), inp.t_m] + self._hist)

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        p = self.params
        if mode == BACKLASH:
            self.mode = BACKLASH
            self.z = None
            self._quiet = 0.0
            self._set_steady(0.0)
            offset = p.landing_offset if side > 0 else p.landing_offset_out
            self._resume = demand        # contact mode starts from the demand (slew-bounded)
            return backlash_mod_law(self.vehicle, inp, side, p.k5, p.k6, p.k7, offset)
        self.mode = CONTACT
        if self.K_steady is not None:
            same = abs(a_ref - self._a_ref) <= 1e-6 and self.z is not None
            self._quiet = self._quiet + self.dt if same else 0.0
            ramp = (self._quiet - p.steady_after) / p.steady_blend if p.steady_blend > 0 else (
                1.0 if self._quiet >= p.steady_after - 1e-9 else -1.0)
            self._set_steady(min(max(ramp, 0.0), 1.0))
        self._a_ref = a_ref
        x = self._state(inp, side)
        kx = float(self._kx @ x)
        if self.z is None:               # bumpless: u = -K x - K_z z = u_prev
            self.z = (-self._resume - kx) / self.K[3]
        else:
            self.z += (inp.accel - a_ref) * self.dt
        self._x = x
        return -kx - self.K[3] * self.z

    def track(self, u_applied: float) -> None:
        self._applied = float(u_applied)
        if self.mode == CONTACT and self.z is not None:
            self.z = (-u_applied - float(self._kx @ self._x)) / self.K[3]   # back-calculation
        if self._hist:
            self._hist = [float(u_applied)] + self._hist[:-1]
