"""The triple-integrator shaft model of the prefilters, and the fixed-rate baseline filter.

Paper IV §3.1:

    d theta/dt = omega,  d omega/dt = a (+ v_omega),  da/dt = v_a     (Paper IV eqs. 9-11)
    x = [theta, omega, a]^T,  A = [[0,1,0],[0,0,1],[0,0,0]],  H = C = [1,0,0]  (eqs. 13-15)

with white jerk v_a of intensity ``q_jerk`` (rad^2/s^5) and optionally white
angular acceleration noise v_omega of intensity ``q_omega`` (rad^2/s^3). Over
an interval dt, eqs. 21-22 integrate to the transition and the process noise
covariance

    F(dt) = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    Q(dt) = q_jerk [[dt^5/20, dt^4/8, dt^3/6],
                    [dt^4/8,  dt^3/3, dt^2/2],
                    [dt^3/6,  dt^2/2, dt    ]]
          + q_omega [[dt^3/3, dt^2/2, 0], [dt^2/2, dt, 0], [0, 0, 0]]

(Q = integral_0^dt F(s) G Qc G^T F(s)^T ds, which is also what Van Loan's
method gives: :func:`van_loan`). :func:`propagate_cov` applies it to the six
unique entries of a symmetric P (no numpy call: the event prefilter's hot path).

:class:`QuantizedAngleKF` is the baseline of Paper IV §3.1 (eq. 16): a
stationary Kalman filter at a fixed rate on the same model, fed with the
count-based quantised angle (:func:`~backlash_estimator.pulses.quantised_angle`),
"the quantization error (wrongly) treated as a white noise disturbance".
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ['triple_integrator', 'van_loan', 'propagate_cov', 'sym_matrix', 'QuantizedAngleKF', 'TWO_PI']

TWO_PI = 2.0 * math.pi


def triple_integrator(dt: float, q_jerk: float,
                      q_omega: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation ``(F, Q)`` of the triple integrator over ``dt`` (s).

    Closed form of eqs. 21-22 of Paper IV over dt (see the module notes);
    identical to :func:`van_loan` of ``A``, ``G Qc G^T`` with
    ``Qc = diag(0, q_omega, q_jerk)``.
    """
    d = float(dt)
    d2, d3 = d * d, d * d * d
    F = np.array([[1.0, d, 0.5 * d2], [0.0, 1.0, d], [0.0, 0.0, 1.0]])
    Q = q_jerk * np.array([[d3 * d2 / 20, d2 * d2 / 8, d3 / 6],
                           [d2 * d2 / 8, d3 / 3, d2 / 2],
                           [d3 / 6, d2 / 2, d]])
    if q_omega:
        Q = Q + q_omega * np.array([[d3 / 3, d2 / 2, 0.0], [d2 / 2, d, 0.0], [0.0, 0.0, 0.0]])
    return F, Q


def van_loan(A: np.ndarray, Qc: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Van Loan's discretisation of ``dx = A x dt + dw``, ``E dw dw^T = Qc dt``.

    Returns ``F = expm(A dt)`` and ``Q = int_0^dt expm(A s) Qc expm(A s)^T ds``
    from the matrix exponential of ``[[-A, Qc], [0, A^T]] dt`` (Van Loan 1978).
    """
    from scipy.linalg import expm     # (imported here: 0.2 s; the event prefilter never needs it)
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * dt)
    F = E[n:, n:].T
    Q = F @ E[:n, n:]
    return F, 0.5 * (Q + Q.T)


def propagate_cov(p00, p01, p02, p11, p12, p22, d, q, qw):
    """F(d) P F(d)^T + Q(|d|) on the six unique entries (eq. 22 solved over d)."""
    h = 0.5 * d * d
    a00 = p00 + d * p01 + h * p02
    a01 = p01 + d * p11 + h * p12
    a02 = p02 + d * p12 + h * p22
    a11 = p11 + d * p12
    a12 = p12 + d * p22
    e = abs(d)
    e2 = e * e
    e3 = e2 * e
    n00 = a00 + d * a01 + h * a02 + q * e3 * e2 / 20.0
    n01 = a01 + d * a02 + q * e2 * e2 / 8.0
    n02 = a02 + q * e3 / 6.0
    n11 = a11 + d * a12 + q * e3 / 3.0
    n12 = a12 + q * e2 / 2.0
    n22 = p22 + q * e
    if qw:
        n00 += qw * e3 / 3.0
        n01 += qw * e2 / 2.0
        n11 += qw * e
    if d < 0:   # Q(|d|) in the backward direction: off-diagonal signs follow F(d)
        n01 -= 2.0 * q * e2 * e2 / 8.0 + (qw * e2 if qw else 0.0)
        n12 -= 2.0 * q * e2 / 2.0
    return n00, n01, n02, n11, n12, n22


def sym_matrix(p00, p01, p02, p11, p12, p22) -> np.ndarray:
    """The symmetric 3x3 array of six unique entries."""
    return np.array([[p00, p01, p02], [p01, p11, p12], [p02, p12, p22]])


class QuantizedAngleKF:
    """Baseline: fixed-rate stationary Kalman filter on the quantised angle (Paper IV §3.1).

    The thesis's eq. 16 filter ``dx/dt = A x + K (y - C x)`` on the triple
    integrator (eqs. 9-15), implemented at the fixed sample rate: the model
    is discretised EXACTLY at ``Ts = 1/rate_hz`` (the closed form of
    :func:`triple_integrator`, equal to Van Loan's method) and the
    stationary gain comes from the discrete algebraic Riccati equation
    (``scipy.linalg.solve_discrete_are``). The input is the count-based
    angle :func:`~backlash_estimator.pulses.quantised_angle`, its
    quantisation error (0 to one pitch) "(wrongly) treated as white noise"
    of variance r.

    Parameters
    ----------
    rate_hz : float
        Sample rate (Hz).
    q : float
        Jerk intensity (rad^2/s^5).
    r : float
        Measurement noise variance (rad^2); pitch^2/12 for the quantisation
        of a tooth pitch (see :meth:`for_teeth`).
    q_omega : float
        Optional white noise intensity on omega (rad^2/s^3).

    Attributes
    ----------
    F, Q, H, R : ndarray
        Discrete model.
    K : ndarray, shape (3,)
        Stationary Kalman gain.
    P, P_prior : ndarray
        Stationary a-posteriori and a-priori covariances (rad^2, ...).
    x : ndarray
        State estimate [theta, omega, a] (rad, rad/s, rad/s^2).
    counters : dict
        ``steps`` and ``non_finite`` inputs (predicted only).
    """

    def __init__(self, rate_hz: float, q: float, r: float, q_omega: float = 0.0):
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f'QuantizedAngleKF: rate_hz must be > 0, got {rate_hz!r}')
        if not (math.isfinite(q) and q > 0 and math.isfinite(r) and r > 0):
            raise ValueError(f'QuantizedAngleKF: q and r must be > 0, got {q!r}, {r!r}')
        self.dt = 1.0 / rate_hz
        self.F, self.Q = triple_integrator(self.dt, q, q_omega)
        self.H = np.array([[1.0, 0.0, 0.0]])
        self.R = np.array([[float(r)]])
        # stationary a-priori covariance of x_k|k-1: DARE of the dual system
        from scipy.linalg import solve_discrete_are
        Pp = solve_discrete_are(self.F.T, self.H.T, self.Q, self.R)
        S = float((self.H @ Pp @ self.H.T + self.R)[0, 0])
        self.K = (Pp @ self.H.T).ravel() / S
        self.P_prior = Pp
        self.P = (np.eye(3) - np.outer(self.K, self.H)) @ Pp
        self.x = np.zeros(3)
        self._init = False
        self.counters = {'steps': 0, 'non_finite': 0}

    @classmethod
    def for_teeth(cls, rate_hz: float, teeth: int, q: float, **kwargs) -> 'QuantizedAngleKF':
        """Baseline for a wheel of ``teeth`` teeth: r = pitch^2 / 12 (uniform quantisation)."""
        pitch = TWO_PI / teeth
        return cls(rate_hz, q, pitch * pitch / 12.0, **kwargs)

    def initialise(self, x0) -> None:
        """Set the state [theta, omega, a] (rad, rad/s, rad/s^2)."""
        self.x = np.array(x0, dtype=float).reshape(3)
        self._init = True

    def step(self, y: float) -> np.ndarray:
        """One sample: predict one period, update with the quantised angle y (rad).

        The first sample initialises ``x = [y, 0, 0]``. A non-finite y is
        counted and only predicted. Returns a copy of the a-posteriori x.
        """
        self.counters['steps'] += 1
        try:
            y = float(y)
            finite = math.isfinite(y)
        except (TypeError, ValueError):
            finite = False
        if not finite:
            self.counters['non_finite'] += 1
            if self._init:
                self.x = self.F @ self.x
            return self.x.copy()
        if not self._init:
            self.initialise([y, 0.0, 0.0])
            return self.x.copy()
        x = self.F @ self.x                     # predict: x <- F x (eq. 16 discretised)
        self.x = x + self.K * (y - x[0])        # update: x <- x + K (y - C x), stationary K
        return self.x.copy()

    def run(self, y: np.ndarray) -> np.ndarray:
        """:meth:`step` over a sequence; returns the estimates, shape (len(y), 3)."""
        return np.array([self.step(float(v)) for v in y]).reshape(-1, 3)
