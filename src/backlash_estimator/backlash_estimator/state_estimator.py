"""Powertrain state and backlash position estimator: switched EKF (Paper IV §4).

State x = [theta_m omega_m theta_l omega_l T_l T_m theta_b] (eq. 26),
measurement y = [theta_m theta_l] (eq. 27). The backlash model (eq. 29)
makes the EKF switch between two linear modes (eqs. 31, 39):

    dx/dt = A_co x + B u + K_co (y - C x)    contact: theta_b = -alpha and a x < 0,
                                                       or theta_b = +alpha and a x > 0
    dx/dt = A_bl x + B u + K_bl (y - C x)    backlash: otherwise

with a = [k/(c i), 1/i, -k/c, -1, 0, 0, -k/c] (eq. 30), A_co, A_bl, B, C of
eqs. 32-35, u the request delayed by L_e. Each mode is discretised exactly
at ``rate`` (default 1 kHz) and has its own stationary gain (:mod:`.kalman`).
theta_b is not observable from the angles in either mode (in contact it is
+-alpha, in the gap no torque reaches the inertias), so both gains leave it
alone: it follows the model from the corrected theta_d, omega_d, which is
what the thesis's filter does too. alpha enters only through the switching
conditions and the clamp |theta_b| <= alpha.

The wheel angle is measured in the wheel sensor's frame; the size
estimator's centre offset (theta_o+ + theta_o-)/2 maps it to the frame in
which contact happens at theta_b = +-alpha (theta_l = theta_l,meas + theta_o).
The instant of a contact is interpolated inside the sample.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from backlash_common.design import switched_matrices
from backlash_common.vehicle import Vehicle

from .delay import DelayLine
from .kalman import discretize, stationary_gain
from .params import ParamSpec, ValidatedParams

__all__ = ['StateEstimator', 'StateParams', 'CONTACT', 'BACKLASH']

CONTACT = 'contact'
BACKLASH = 'backlash'


@dataclasses.dataclass(frozen=True)
class StateParams(ValidatedParams):
    """Tuning of the state estimator."""

    rate: float = 1000.0          #: filter rate (Hz)
    q_omega_m: float = 10.0       #: process noise on omega_m ((rad/s)^2/s)
    q_omega_l: float = 0.01       #: process noise on omega_l ((rad/s)^2/s)
    q_t_l: float = 1000.0         #: random-walk intensity of T_l (Nm^2/s)
    q_t_m: float = 1000.0         #: process noise on T_m (Nm^2/s)
    r_theta_m: float = 5e-8       #: engine angle measurement variance (rad^2)
    r_theta_l: float = 1e-6       #: wheel angle measurement variance (rad^2)
    release_hysteresis: float = 0.0  #: a x must pass -this (rad/s) to leave contact

    SOURCE = 'state'
    SPEC = {
        'rate': ParamSpec('filter rate (Hz)', lambda v: 10.0 <= v <= 20000.0, 'within [10, 20000] Hz',
                          lo=10.0, hi=20000.0),
        'q_omega_m': ParamSpec('process noise on omega_m ((rad/s)^2/s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1e6),
        'q_omega_l': ParamSpec('process noise on omega_l ((rad/s)^2/s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1e6),
        'q_t_l': ParamSpec('random-walk intensity of T_l (Nm^2/s)', lambda v: v > 0, '> 0', lo=0.0, hi=1e8),
        'q_t_m': ParamSpec('process noise on T_m (Nm^2/s)', lambda v: v > 0, '> 0', lo=0.0, hi=1e8),
        'r_theta_m': ParamSpec('engine angle measurement variance (rad^2)', lambda v: v > 0, '> 0', lo=0.0, hi=1.0),
        'r_theta_l': ParamSpec('wheel angle measurement variance (rad^2)', lambda v: v > 0, '> 0', lo=0.0, hi=1.0),
        'release_hysteresis': ParamSpec('hysteresis on leaving contact (rad/s)', lambda v: v >= 0, '>= 0',
                                        lo=0.0, hi=100.0),
    }

    @property
    def dt(self) -> float:
        """The filter period (s)."""
        return 1.0 / self.rate


class StateEstimator:
    """Switched EKF for the powertrain state and theta_b (Paper IV).

    Parameters
    ----------
    vehicle : Vehicle
        The estimator's model of the car.
    params : StateParams
        Tuning.
    """

    def __init__(self, vehicle: Vehicle, params: StateParams = StateParams()):
        self.vehicle = vehicle
        self.params = params
        self.dt = params.dt
        p = params
        a_co, a_bl, b, c = switched_matrices(vehicle)                 # eqs. 32-35
        qc = np.diag([0.0, p.q_omega_m, 0.0, p.q_omega_l, p.q_t_l, p.q_t_m, 0.0])
        self.F_co, b_co, self.Q_co = discretize(a_co, b, qc, self.dt)
        self.F_bl, b_bl, self.Q_bl = discretize(a_bl, b, qc, self.dt)
        self.B_co, self.B_bl = b_co[:, 0], b_bl[:, 0]
        self.H = c
        self.R = np.diag([p.r_theta_m, p.r_theta_l])
        # gains on the six observable states; theta_b (7th) is not corrected
        self.K_co = np.zeros((7, 2))
        self.K_bl = np.zeros((7, 2))
        self.K_co[:6], self.P_co = stationary_gain(self.F_co[:6, :6], c[:, :6], self.Q_co[:6, :6], self.R)
        self.K_bl[:6], self.P_bl = stationary_gain(self.F_bl[:6, :6], c[:, :6], self.Q_bl[:6, :6], self.R)
        v = vehicle
        self.a_row = np.array([v.k / (v.c * v.i), 1 / v.i, -v.k / v.c, -1, 0, 0, -v.k / v.c])  # eq. 30
        self.x = None           # posterior estimate at the last step's time
        self._prior = None      # prediction for the next step
        self.mode = CONTACT     # mode for the next interval
        self.mode_at_t = CONTACT  # mode at the last step's time (the output)
        self.side = -1          # contact side (+1/-1) while in contact
        self.alpha = v.alpha
        self.theta_o = 0.0      # wheel-sensor centre offset in use (rad)
        self.delay = DelayLine(v.L_e)
        self.t = None
        self.contacts: list[tuple[float, int]] = []   # (instant s, side)
        self.releases: list[tuple[float, int]] = []
        self.updates = 0
        self.skipped = 0  # steps before the first control signal
        self.missing_samples = 0  # samples predicted without a measurement
        self._isq0 = self._isq1 = 0.0
        # sums of the innovation products [i0^2, i1^2, i0 i1, n] per mode
        self._isum_co = [0.0, 0.0, 0.0, 0]
        self._isum_bl = [0.0, 0.0, 0.0, 0]

    def innovation_consistency(self) -> dict:
        """Normalised innovation squared (NIS) per mode, against its expectation.

        The expected innovation covariance of the stationary filter is
        S = H P H' + R (P the stationary prior covariance of the mode, the
        DARE solution behind eq. 36's gains); for a consistent filter the
        mean of i' S^-1 i equals the measurement dimension, 2. Returned per
        mode: ``n`` (steps), ``nis_ratio`` = mean NIS / 2 (1 when the
        innovations are as large as the model expects, >> 1 when the data
        do not fit the model), ``rms_rad`` (innovation RMS per channel).
        """
        out = {}
        for mode, p6, acc in ((CONTACT, self.P_co, self._isum_co), (BACKLASH, self.P_bl, self._isum_bl)):
            s00, s11, s01, n = acc
            name = 'contact' if mode == CONTACT else 'backlash'
            if n == 0:
                out[name] = {'n': 0, 'nis_ratio': None, 'rms_rad': None}
                continue
            m = np.array([[s00, s01], [s01, s11]]) / n
            s = p6[np.ix_([0, 2], [0, 2])] + self.R
            nis = float(np.trace(np.linalg.solve(s, m)))
            out[name] = {'n': int(n), 'nis_ratio': nis / 2.0,
                         'rms_rad': [math.sqrt(s00 / n), math.sqrt(s11 / n)]}
        return out

    @property
    def innovation_sq(self) -> np.ndarray:
        """Running mean of the squared innovations [theta_m, theta_l] (rad^2)."""
        return np.array([self._isq0, self._isq1])

    @property
    def P(self) -> np.ndarray:
        """Stationary prior covariance of the active mode (7x7, theta_b row zero)."""
        out = np.zeros((7, 7))
        out[:6, :6] = self.P_co if self.mode == CONTACT else self.P_bl
        return out

    @property
    def theta_b(self) -> float:
        """Estimated position in the gap (rad)."""
        return float(self.x[6]) if self.x is not None else math.nan

    @property
    def theta_d(self) -> float:
        """Estimated total shaft displacement theta_m/i - theta_l (rad)."""
        return float(self.x[0] / self.vehicle.i - self.x[2]) if self.x is not None else math.nan

    def push_request(self, t: float, u: float) -> None:
        """Record the torque request u (Nm) sent at time t (s)."""
        self.delay.push(t, u)

    def initialise(self, t: float, theta_m: float, theta_l: float, omega_m: float = 0.0,
                   omega_l: float = 0.0) -> None:
        """Start in steady contact on the side of the delayed request."""
        v = self.vehicle
        u = self.delay.value_at(t - v.L_e, default=0.0)
        self.side = 1 if u >= 0 else -1
        t_s = v.i * u
        self._prior = np.array([theta_m, omega_m, theta_l, omega_l, t_s, u, self.side * self.alpha])
        self.x = self._prior.copy()
        self.mode = CONTACT
        self.t = t

    def set_alpha(self, alpha: float) -> None:
        """Use a new half gap (rad), e.g. the size estimator's filtered output."""
        if not (math.isfinite(alpha) and alpha >= 0):
            return
        self.alpha = alpha
        if self._prior is None:
            return
        if self.mode == CONTACT:
            self._prior[6] = self.side * alpha
        elif abs(self._prior[6]) > alpha:
            self._prior[6] = math.copysign(alpha, self._prior[6])

    def _combined(self, mode: str) -> np.ndarray:
        """Rows [x+; F x+ + B u; a x+] as one matrix on [x-, y, u] (one product a step)."""
        k = self.K_co if mode == CONTACT else self.K_bl
        f = self.F_co if mode == CONTACT else self.F_bl
        b = self.B_co if mode == CONTACT else self.B_bl
        i_kh = np.eye(7) - k @ self.H
        g = np.zeros((15, 10))
        g[:7, :7] = i_kh                       # x+ = (I - K H) x- + K y     (eq. 39, update)
        g[:7, 7:9] = k
        g[7:14, :7] = f @ i_kh                 # x-[k+1] = F x+ + B u        (eq. 39, prediction)
        g[7:14, 7:9] = f @ k
        g[7:14, 9] = b
        g[14, :7] = self.a_row @ i_kh          # a x+                         (eq. 30)
        g[14, 7:9] = self.a_row @ k
        return g

    def set_offset(self, theta_o: float) -> None:
        """Use a new wheel-sensor centre offset (rad), (theta_o+ + theta_o-)/2.

        The measurement is theta_l,meas + theta_o; a change of theta_o is a
        change of frame, not a motion, so the state's theta_l moves with it
        (otherwise the filter would take the jump as a measurement and
        settle only over seconds).
        """
        if not math.isfinite(theta_o):
            return
        if self._prior is not None:
            d = theta_o - self.theta_o
            self._prior[2] += d
            if self.x is not None:
                self.x[2] += d
        self.theta_o = theta_o

    def _predict_missing(self, t: float) -> None:
        """Predict over samples that got no measurement (input gaps): the filter
        runs at a fixed rate, so each missing sample is one prediction step."""
        n = int(round((t - self.t) / self.dt)) - 1
        self.missing_samples += n
        v = self.vehicle
        for j in range(1, min(n, 100_000) + 1):
            tj = self.t + j * self.dt
            u = self.delay.value_at(tj - v.L_e, default=float(self._prior[5]))
            if self.mode == CONTACT:
                self._prior = self.F_co @ self._prior + self.B_co * u
                self._prior[6] = self.side * self.alpha
            else:
                self._prior = self.F_bl @ self._prior + self.B_bl * u
                if abs(self._prior[6]) >= self.alpha:
                    self.side = 1 if self._prior[6] > 0 else -1
                    self._prior[6] = self.side * self.alpha
                    self.mode = CONTACT
                    self.contacts.append((tj, self.side))

    def step(self, t: float, theta_m: float, theta_l: float, omega_m: Optional[float] = None,
             omega_l: Optional[float] = None) -> None:
        """One filter step at time t (s); theta_l in the contact frame (rad)."""
        if self._prior is None:
            if not self.delay.times:  # no control signal yet: the contact side is unknown
                self.skipped += 1
                return
            self.initialise(t, theta_m, theta_l, omega_m or 0.0, omega_l or 0.0)
            self._g = {m: self._combined(m) for m in (CONTACT, BACKLASH)}
            self._buf = np.zeros(10)
        elif self.t is not None and t - self.t > 1.5 * self.dt:
            self._predict_missing(t)
        v = self.vehicle
        prior = self._prior
        u = self.delay.value_at(t - v.L_e, default=float(prior[5]))
        mode = self.mode
        buf = self._buf                 # [x-, y, u], reused: no array built per step
        buf[:7] = prior
        buf[7] = theta_m
        buf[8] = theta_l
        buf[9] = u
        out = self._g[mode] @ buf
        x = out[:7]
        i0 = theta_m - buf[0]
        i1 = theta_l - buf[2]
        self._isq0 = 0.99 * self._isq0 + 0.01 * i0 * i0
        self._isq1 = 0.99 * self._isq1 + 0.01 * i1 * i1
        acc = self._isum_co if mode == CONTACT else self._isum_bl
        acc[0] += i0 * i0
        acc[1] += i1 * i1
        acc[2] += i0 * i1
        acc[3] += 1
        self.updates += 1
        h = out[14]
        x_next = out[7:14]
        # mode switching on the estimated state (eq. 31)
        if mode == CONTACT and h * self.side < -self.params.release_hysteresis:
            self.mode = BACKLASH
            self.releases.append((t, self.side))
            x_next = self.F_bl @ x + self.B_bl * u
        self.x = x
        self.mode_at_t = self.mode
        if self.mode == BACKLASH:
            tb0, tb1 = x[6], x_next[6]
            a = self.alpha
            for side in (1, -1):
                if side * tb1 >= a and side * tb0 < a:
                    frac = (side * a - tb0) / (tb1 - tb0) if tb1 != tb0 else 1.0
                    self.contacts.append((t + frac * self.dt, side))
                    x_next[6] = side * a
                    self.mode = CONTACT
                    self.side = side
                    break
            else:
                if abs(tb1) > a:  # beyond on the side it left (a bounce back)
                    x_next[6] = math.copysign(a, tb1)
                    self.side = 1 if tb1 > 0 else -1
                    self.mode = CONTACT
                    self.contacts.append((t + self.dt, self.side))
        if self.mode == CONTACT:  # theta_b is +-alpha in contact (no rounding drift)
            x_next[6] = self.side * self.alpha
        self._prior = x_next
        self.t = t
