"""Backlash size estimator: switched Kalman filter on sensor offsets (Paper V §3).

The powertrain is modelled WITHOUT backlash (eq. 9, the 6 states of
eqs. 10-17); the backlash shows up as an offset of the wheel angle that
differs between positive and negative contact (eqs. 18-19):

    theta_l,meas = theta_l - theta_o+   (positive contact)
    theta_l,meas = theta_l - theta_o-   (negative contact)

The offsets are random walks appended to the state (eqs. 22-25),

    x = [theta_m omega_m theta_l omega_l T_l T_m theta_o+ theta_o-]

and a switched filter (eq. 20) estimates the offset of the side in contact:

    x+ = x- + K* (y - C* x-)           K* in {K+, K-, K0}, C* in {C+, C-}
    alpha_hat = (theta_o+ - theta_o-) / 2                   (eq. 21)

K+ is the stationary gain of (A*, C+) with the 8th state removed (the
reduced model is observable); K- and K0 are K+ rearranged (eqs. 30-32):
K- moves the offset row to theta_o-, K0 drops it (no offset is updated).

Modes (Paper V Fig. 3, Paper VI Fig. 4): a sign change of the delayed
control signal u(t - L_e) starts ``wait+``/``wait-`` (K0, and the C of the
new side); estimation of the new side (``est+``/``est-``, K+ or K-) starts
only when the contact has settled with a margin from the gap: at least
``min_wait`` after the sign change, |u - u_zero| >= ``u_margin`` (the
torque holds the contact) and the estimated twist rate
|omega_m/i - omega_l| has stayed below ``settle_rate`` for ``settle_time``.
Estimation pauses (back to wait, same side) when the torque margin is lost
or the twist starts to move towards the gap faster than ``settle_rate``.

Rate: the filter runs at ``rate`` (default 100 Hz, the ECS rate; the
model's fastest mode, the engine lag, is 10 rad/s), discretised exactly
(:mod:`.kalman`). alpha_hat is low-passed by 1/(T s + 1) with T = 2 s
(Paper V Fig. 6) for the state estimator.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from backlash_common.design import backlash_free_matrices
from backlash_common.vehicle import Vehicle

from .delay import DelayLine
from .kalman import discretize, stationary_gain
from .params import ParamSpec, ValidatedParams

__all__ = ['SizeEstimator', 'SizeParams', 'MODES']

MODES = ('wait+', 'wait-', 'est+', 'est-')
MODE_INDEX = {m: k for k, m in enumerate(MODES)}  # as BacklashSize.MODE_*


@dataclasses.dataclass(frozen=True)
class SizeParams(ValidatedParams):
    """Tuning of the size estimator (units in the field docs)."""

    rate: float = 100.0           #: filter rate (Hz)
    q_omega_m: float = 1.0        #: process noise on omega_m ((rad/s)^2/s)
    q_omega_l: float = 1e-3       #: process noise on omega_l ((rad/s)^2/s)
    q_t_l: float = 100.0          #: random-walk intensity of T_l (Nm^2/s)
    q_t_m: float = 10.0           #: process noise on T_m (Nm^2/s)
    q_theta_o: float = 2e-6       #: random-walk intensity of the offsets (rad^2/s)
    r_theta_m: float = 5e-8       #: variance of the engine angle measurement (rad^2)
    r_theta_l: float = 1e-6       #: variance of the wheel angle measurement (rad^2)
    u_zero: float = 0.0           #: torque request that separates the sides (Nm)
    u_margin: float = 8.0         #: |u - u_zero| that holds a contact (Nm)
    min_wait: float = 0.3        #: shortest wait after a sign change (s)
    settle_time: float = 0.05     #: twist rate below settle_rate this long (s)
    settle_rate: float = 0.15     #: twist rate threshold (rad/s, load side)
    alpha_filter_tau: float = 2.0 #: time constant of the alpha_hat low-pass (s)
    alpha_min: float = 0.0        #: lower clamp of the output alpha (rad)

    SOURCE = 'size'
    SPEC = {
        'rate': ParamSpec('filter rate (Hz)', lambda v: 1.0 <= v <= 10000.0, 'within [1, 10000] Hz',
                          lo=1.0, hi=10000.0),
        'q_omega_m': ParamSpec('process noise on omega_m ((rad/s)^2/s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1e6),
        'q_omega_l': ParamSpec('process noise on omega_l ((rad/s)^2/s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1e6),
        'q_t_l': ParamSpec('random-walk intensity of T_l (Nm^2/s)', lambda v: v > 0, '> 0', lo=0.0, hi=1e8),
        'q_t_m': ParamSpec('process noise on T_m (Nm^2/s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1e8),
        'q_theta_o': ParamSpec('random-walk intensity of the offsets (rad^2/s)', lambda v: v > 0, '> 0',
                               lo=0.0, hi=1.0),
        'r_theta_m': ParamSpec('engine angle measurement variance (rad^2)', lambda v: v > 0, '> 0', lo=0.0, hi=1.0),
        'r_theta_l': ParamSpec('wheel angle measurement variance (rad^2)', lambda v: v > 0, '> 0', lo=0.0, hi=1.0),
        'u_zero': ParamSpec('torque request separating the sides (Nm)', lo=-5000.0, hi=5000.0),
        'u_margin': ParamSpec('|u - u_zero| that holds a contact (Nm)', lambda v: v >= 0, '>= 0', lo=0.0, hi=5000.0),
        'min_wait': ParamSpec('shortest wait after a sign change (s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=60.0),
        'settle_time': ParamSpec('settled twist-rate duration (s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=60.0),
        'settle_rate': ParamSpec('settled twist-rate threshold (rad/s)', lambda v: v > 0, '> 0', lo=0.0, hi=100.0),
        'alpha_filter_tau': ParamSpec('alpha_hat low-pass time constant (s)', lambda v: v > 0, '> 0',
                                      lo=0.0, hi=3600.0),
        'alpha_min': ParamSpec('lower clamp of the output alpha (rad)', lambda v: v >= 0, '>= 0', lo=0.0, hi=0.5),
    }



class SizeEstimator:
    """Switched Kalman filter for the backlash size (Paper V).

    Parameters
    ----------
    vehicle : Vehicle
        The estimator's model of the car; its ``alpha`` is the initial guess.
    params : SizeParams
        Tuning.
    """

    def __init__(self, vehicle: Vehicle, params: SizeParams = SizeParams()):
        self.vehicle = vehicle
        self.params = params
        self.dt = 1.0 / params.rate
        p = params
        a6, b6, c6 = backlash_free_matrices(vehicle)          # eqs. 15-17
        a = np.zeros((8, 8))
        a[:6, :6] = a6                                         # eq. 24
        b = np.zeros((8, 1))
        b[:6] = b6                                             # eq. 25
        qc = np.diag([0.0, p.q_omega_m, 0.0, p.q_omega_l, p.q_t_l, p.q_t_m,
                      p.q_theta_o, p.q_theta_o])
        self.F, self.B, qd = discretize(a, b, qc, self.dt)
        self.Q = qd
        self.B = self.B[:, 0]
        self.C_pos = np.array([[1, 0, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, -1, 0]], float)  # eq. 28
        self.C_neg = np.array([[1, 0, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0, -1]], float)  # eq. 29
        self.R = np.diag([p.r_theta_m, p.r_theta_l])
        # stationary gain of the reduced model (A*, C+) without the 8th state
        k7, p7 = stationary_gain(self.F[:7, :7], self.C_pos[:, :7], qd[:7, :7], self.R)
        self.K_pos = np.zeros((8, 2))
        self.K_pos[:7] = k7                                    # eq. 30
        self.K_neg = self.K_pos.copy()                         # eq. 31
        self.K_neg[6] = 0.0
        self.K_neg[7] = k7[6]
        self.K_zero = self.K_pos.copy()                        # eq. 32
        self.K_zero[6] = 0.0
        self.P = np.zeros((8, 8))
        self.P[:7, :7] = p7
        self.P[7, 7] = p7[6, 6]
        self.x = None
        self.delay = DelayLine(vehicle.L_e)
        self.mode = 'wait+'
        self.side = 0
        self.t = None
        self.t_sign_change = -math.inf
        self.settled_since = None
        self.traverses = 0
        self.last_est_side = 0
        # after restore(): None when off; 0 until the first estimation, then its side. While set,
        # the estimation moves both offsets together (the persisted alpha_hat is kept, the frame
        # -- the offsets' centre, unknown after a restart -- is learnt); the first estimation on
        # the other side ends it.
        self._hold_side: Optional[int] = None
        self.alpha_filtered = vehicle.alpha
        self._lp = 1.0 - math.exp(-self.dt / p.alpha_filter_tau)
        self.updates = 0
        self.skipped = 0  # steps before the first control signal
        self.missing_samples = 0  # samples predicted without a measurement
        self.innovation_sq = np.zeros(2)
        self._isum = [0.0, 0.0, 0.0, 0.0]  # [i0^2, i1^2, i0 i1, n] over the est modes
        # expected innovation covariance S = C P C' + R of the stationary filter
        self._s_expected = self.C_pos @ self.P @ self.C_pos.T + self.R

    # ---------------------------------------------------------------- helpers
    @property
    def theta_o_pos(self) -> float:
        """Offset of the wheel angle in positive contact (rad)."""
        return float(self.x[6]) if self.x is not None else math.nan

    @property
    def theta_o_neg(self) -> float:
        """Offset of the wheel angle in negative contact (rad)."""
        return float(self.x[7]) if self.x is not None else math.nan

    @property
    def alpha_hat(self) -> float:
        """Raw size estimate (theta_o+ - theta_o-)/2 (rad), eq. 21."""
        if self.x is None:
            return self.vehicle.alpha
        return max(0.5 * float(self.x[6] - self.x[7]), self.params.alpha_min)

    @property
    def theta_o_centre(self) -> float:
        """Sensor zero offset between the wheels, (theta_o+ + theta_o-)/2 (rad)."""
        return 0.5 * float(self.x[6] + self.x[7]) if self.x is not None else 0.0

    def _side_of(self, u: float) -> int:
        return 1 if u - self.params.u_zero >= 0 else -1

    def push_request(self, t: float, u: float) -> None:
        """Record the torque request u (Nm) sent at time t (s) (ECS signal)."""
        self.delay.push(t, u)

    def restore(self, alpha_hat: float, alpha_filtered: float, traverses: int) -> None:
        """Continue from a persisted state (a restart), before the first step.

        ``alpha_hat`` (rad) replaces the initial guess: :meth:`initialise`
        puts the two offsets that far apart, and in the wait mode that
        follows (gain K0) they stay so, so the first output is the persisted
        alpha_hat. ``alpha_filtered`` (rad) starts the low-pass,
        ``traverses`` the traverse count (what the arbiter's
        ``min_traverses`` looks at). The offsets themselves are not
        restored: they relate the two angle streams, whose origins are the
        prefilters' (a restarted prefilter starts them again). So the first
        side estimated after the restart measures no size (alpha_hat held),
        and the count goes on from the second side, the first traverse the
        new process measures: the count stays the number of traverses the
        estimate rests on, whichever side the persisted estimate ended on.
        P is the stationary filter's (fixed by the tuning), not restored
        either.
        """
        if self.x is not None:
            raise RuntimeError('SizeEstimator.restore: the filter has started already')
        if not (0.0 <= alpha_hat <= 0.5 and 0.0 <= alpha_filtered <= 0.5):
            raise ValueError(f'SizeEstimator.restore: alpha {alpha_hat!r}, {alpha_filtered!r} outside [0, 0.5] rad')
        if int(traverses) < 0:
            raise ValueError(f'SizeEstimator.restore: traverses {traverses!r} < 0')
        self.vehicle = self.vehicle.replace(alpha=float(alpha_hat))
        self.alpha_filtered = float(alpha_filtered)
        self.traverses = int(traverses)       # last_est_side stays 0 (as built): the count waits for a side
        self._hold_side = 0

    def _k_common(self, k: np.ndarray) -> np.ndarray:
        """``k`` with the estimated side's offset row on both offset rows (alpha held)."""
        k = k.copy()
        row = k[6] if self.mode == 'est+' else k[7]
        k[6] = row
        k[7] = row
        return k

    # ---------------------------------------------------------------- start
    def initialise(self, t: float, theta_m: float, theta_l: float, omega_m: float = 0.0,
                   omega_l: float = 0.0) -> None:
        """Start from a steady contact on the side of the delayed request."""
        v = self.vehicle
        u = self.delay.value_at(t - v.L_e, default=0.0)
        side = self._side_of(u)
        t_s = v.i * u  # steady shaft torque, inertia neglected
        th_o_side = theta_m / v.i - theta_l - t_s / v.k
        th_o_other = th_o_side - side * 2.0 * v.alpha
        th_pos, th_neg = (th_o_side, th_o_other) if side > 0 else (th_o_other, th_o_side)
        th_o = th_pos if side > 0 else th_neg
        self.x = np.array([theta_m, omega_m, theta_l + th_o, omega_l, t_s - v.J_l * 0.0, u,
                           th_pos, th_neg], dtype=float)
        # T_l: steady state T_s - J_l dw/dt with dw/dt unknown (0)
        self.x[4] = t_s
        self.side = side
        self.mode = 'wait+' if side > 0 else 'wait-'
        self.t = t
        self.t_sign_change = t  # the first estimation waits min_wait like after a traverse
        self.settled_since = None

    # ---------------------------------------------------------------- step
    def step(self, t: float, theta_m: float, theta_l: float, omega_m: Optional[float] = None,
             omega_l: Optional[float] = None) -> None:
        """One filter step at time t (s) with measured angles (rad).

        ``omega_m``/``omega_l`` (rad/s) are only used to initialise.
        """
        if self.x is None:
            if not self.delay.times:  # no control signal yet: the side is unknown
                self.skipped += 1
                return
            self.initialise(t, theta_m, theta_l, omega_m or 0.0, omega_l or 0.0)
        elif self.t is not None and t - self.t > 1.5 * self.dt:
            # samples without a measurement (input gaps): prediction steps only
            n = int(round((t - self.t) / self.dt)) - 1
            self.missing_samples += n
            for j in range(1, min(n, 100_000) + 1):
                u_j = self.delay.value_at(self.t + j * self.dt - self.vehicle.L_e,
                                          default=float(self.x[5]))
                self.x = self.F @ self.x + self.B * u_j
        v = self.vehicle
        u = self.delay.value_at(t - v.L_e, default=float(self.x[5]))
        self._switch_modes(t, u)
        c = self.C_pos if self.mode in ('wait+', 'est+') else self.C_neg
        k = {'est+': self.K_pos, 'est-': self.K_neg}.get(self.mode, self.K_zero)
        if self._hold_side is not None and self.mode[0] == 'e':
            k = self._k_common(k)          # restored: the side's correction moves both offsets
        y = np.array([theta_m, theta_l])
        innov = y - c @ self.x
        self.x = self.x + k @ innov                         # eq. 20, measurement update
        self.innovation_sq = 0.98 * self.innovation_sq + 0.02 * innov ** 2
        if self.mode[0] == 'e':  # est+ / est-: the offset is estimated
            i0, i1 = float(innov[0]), float(innov[1])
            acc = self._isum
            acc[0] += i0 * i0
            acc[1] += i1 * i1
            acc[2] += i0 * i1
            acc[3] += 1.0
        self.updates += 1
        a = self.alpha_hat
        self.alpha_filtered += self._lp * (a - self.alpha_filtered)
        self.x = self.F @ self.x + self.B * u               # eq. 20, prediction to t + dt
        self.t = t

    def innovation_consistency(self) -> dict:
        """Normalised innovation squared over the estimation modes.

        For the stationary filter of eq. 20 the innovation covariance is
        S = C P C' + R (P the DARE prior covariance behind eqs. 30-32); a
        consistent filter has mean i' S^-1 i = 2 (the measurement
        dimension). Returns ``n`` (updates in est+/est-), ``nis_ratio`` =
        mean NIS / 2 (1: innovations as the model expects; >> 1: the data
        do not fit the model) and ``rms_rad`` per channel.
        """
        s00, s11, s01, n = self._isum
        if n == 0:
            return {'n': 0, 'nis_ratio': None, 'rms_rad': None}
        m = np.array([[s00, s01], [s01, s11]]) / n
        nis = float(np.trace(np.linalg.solve(self._s_expected, m)))
        return {'n': int(n), 'nis_ratio': nis / 2.0,
                'rms_rad': [math.sqrt(s00 / n), math.sqrt(s11 / n)]}

    def _twist_rate(self) -> float:
        return float(self.x[1] / self.vehicle.i - self.x[3])

    def _switch_modes(self, t: float, u: float) -> None:
        p = self.params
        side = self._side_of(u)
        if side != self.side:  # sign change of the delayed control signal
            self.side = side
            self.mode = 'wait+' if side > 0 else 'wait-'
            self.t_sign_change = t
            self.settled_since = None
            return
        rate = self._twist_rate()
        margin_ok = abs(u - p.u_zero) >= p.u_margin
        still = abs(rate) < p.settle_rate
        if self.mode.startswith('wait'):
            if margin_ok and still and t - self.t_sign_change >= p.min_wait:
                if self.settled_since is None:
                    self.settled_since = t
                if t - self.settled_since >= p.settle_time:
                    self.mode = 'est+' if side > 0 else 'est-'
                    if self.last_est_side != 0 and self.last_est_side != side:
                        self.traverses += 1
                    self.last_est_side = side
                    if self._hold_side == 0:
                        self._hold_side = side
                    elif self._hold_side is not None and self._hold_side != side:
                        self._hold_side = None
            else:
                self.settled_since = None
        else:
            towards_gap = rate * side < -p.settle_rate
            if not margin_ok or towards_gap:
                self.mode = 'wait+' if side > 0 else 'wait-'
                self.settled_since = None

    @property
    def mode_index(self) -> int:
        """Mode as the BacklashSize.MODE_* constant."""
        return MODE_INDEX[self.mode]
