"""Event-based Kalman prefilter of a tooth-wheel angle, and its fixed-rate baseline.

Both filters use the triple-integrator shaft model of thesis Paper IV §3.1,

    d theta/dt = omega,  d omega/dt = a (+ v_omega),  da/dt = v_a     (Paper IV eqs. 9-11)
    x = [theta, omega, a]^T,  A = [[0,1,0],[0,0,1],[0,0,0]],  H = C = [1,0,0]  (eqs. 13-15)

with white jerk v_a of intensity ``q_jerk`` (rad^2/s^5) and optionally white
angular acceleration noise v_omega of intensity ``q_omega`` (rad^2/s^3).

:class:`EventPrefilter` is the continuous-discrete Kalman filter of Paper IV
§3.2: between edges x and P follow eqs. 21-22 exactly, and each tooth edge is
a measurement update (eqs. 18-20) of theta with the angle of that tooth
(Paper VI eq. 8, from :class:`~backlash_estimator.pulses.PulseDecoder`).
Over an interval dt, eqs. 21-22 integrate to the transition and the process
noise covariance

    F(dt) = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
    Q(dt) = q_jerk [[dt^5/20, dt^4/8, dt^3/6],
                    [dt^4/8,  dt^3/3, dt^2/2],
                    [dt^3/6,  dt^2/2, dt    ]]
          + q_omega [[dt^3/3, dt^2/2, 0], [dt^2/2, dt, 0], [0, 0, 0]]

(Q = integral_0^dt F(s) G Qc G^T F(s)^T ds, which is also what Van Loan's
method gives: :func:`van_loan`).

:class:`QuantizedAngleKF` is the baseline of Paper IV §3.1 (eq. 16): a
stationary Kalman filter at a fixed rate on the same model, fed with the
count-based quantised angle (:func:`~backlash_estimator.pulses.quantised_angle`),
"the quantization error (wrongly) treated as a white noise disturbance".

Time axis: the filters run on true time. A stamp is the timer value latched
at the edge, i.e. the edge instant floored to the timer resolution, so
:meth:`EventPrefilter.edge` uses ``stamp + timer_resolution / 2`` as the
edge instant (the floor has a mean error of -res/2, which at 300 rad/s and
2 us would bias the angle by 3e-4 rad) and the remaining uniform error of
variance res^2/12 enters R as ``(omega res)^2 / 12``.

Tuning (see :data:`DEFAULTS` and :func:`make_prefilter`)
---------------------------------------------------------
R per edge is ``tooth_error_std**2 + (omega res)**2/12 + (omega jitter)**2``,
omega the mean speed over the interval since the previous edge (reliable
from the second edge on, when the filter's omega is not yet). The fixed
per-tooth flank error pattern is treated as white (it repeats every
revolution; a filter of bandwidth well below the tooth rate averages it
like white noise). ``q_jerk`` is the only tuning knob. Its meaning: over
a time T the modelled acceleration drifts by a random walk of standard
deviation sqrt(q T), so q ~ (acceleration swing)^2 / (time it takes). On the
reference car a tip-in swings the engine flywheel acceleration by ~150-300
rad/s^2 (the delivered torque follows the request with tau_eng = 0.1 s; in
the gap the engine runs free) and the wheel acceleration by ~5-10 rad/s^2
(shaft torque through J_l = 140 kg m^2, the 2.8 Hz shuffle) within ~0.1 s:
q ~ 200^2 / 0.1 = 4e5 (engine) and 6^2 / 0.1 = 4e2 (wheel). A sweep on
simulated drives (open-loop tip-ins of 1.5 and 3 m/s^2 and an estimation
drive; tooth errors 3e-4/1e-3 rad, 2 us timer; RMS angle error at 1 kHz)
puts the optimum at q ~ 1e5 (engine) and ~1e2 (wheel), flat within ~30 %
over a decade; the harsher tip-in shifts it up. The defaults, 3e5 and
3e2, sit half a decade above that optimum, matching the physical estimate
and keeping the lag small for the faster closed-loop traverses to come, for
~10-20 % more RMS error on gentle driving. The filter bandwidth
(q / (R / f_edge))^(1/6) is then ~45 Hz (engine, 1e-3 rad tooth error, 1.8
kHz edges at 5 m/s) and ~9 Hz (wheel, 1e-3 rad, 115 Hz edges): above the
2.8 Hz shuffle, below the edge rates. ``omega_std0`` and ``accel_std0`` are the
priors at (re-)initialisation, wide enough for any speed and acceleration
of the car (the first 2-3 edges then fix omega and a).
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.linalg import expm, solve_discrete_are

__all__ = ['EventPrefilter', 'QuantizedAngleKF', 'make_prefilter', 'triple_integrator',
           'van_loan', 'DEFAULTS']

TWO_PI = 2.0 * math.pi

#: Tuning defaults per sensor type (see the module notes): jerk intensity
#: q_jerk (rad^2/s^5), initial standard deviations of omega (rad/s) and a
#: (rad/s^2) at (re-)initialisation.
DEFAULTS = {
    'engine': {'q_jerk': 3e5, 'omega_std0': 500.0, 'accel_std0': 1000.0},
    'wheel': {'q_jerk': 3e2, 'omega_std0': 50.0, 'accel_std0': 30.0},
}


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


class EventPrefilter:
    """Continuous-discrete (event-based) Kalman filter of one shaft angle.

    Paper IV §3.2: the state ``x = [theta, omega, a]`` (rad, rad/s, rad/s^2)
    is predicted between tooth edges with the exact ``F(dt)``, ``Q(dt)`` of
    eqs. 21-22 and updated at each edge (eqs. 18-20) with ``H = [1, 0, 0]``
    and ``z`` the edge's tooth angle, ``R = r_angle + omega^2 (res^2/12 +
    jitter^2)`` (omega: the mean speed since the previous edge). filterpy
    vocabulary: :attr:`x`, :attr:`P`, :meth:`predict`, :meth:`update`;
    :meth:`edge` does both for one edge, :meth:`estimate_at` predicts to an
    output instant without changing the filter.

    For speed (>= 100 000 edges/s) the state is kept as plain floats: the
    three entries of x and the six unique entries of the symmetric P; no
    numpy call per edge. :attr:`x` and :attr:`P` build arrays on demand.

    Initialisation: the first edge sets ``theta = z``, ``omega = omega0``,
    ``a = 0`` with the large prior ``P0 = diag(R, omega_std0^2,
    accel_std0^2)`` (R at the speed ``|omega0| + omega_std0``); the updates
    at the 2nd and 3rd edges then give omega (two-point slope) and a, as the
    thesis starts its filter (Paper IV Fig. 5). :meth:`initialise` sets a
    state explicitly.

    Missing edges (standing still, cable cut)
    -----------------------------------------
    With no edge for longer than ``stale_time`` (default
    ``max(0.2 s, 8 x`` the last edge interval``)``) :meth:`stale` is True. The
    outputs of :meth:`estimate_at` never diverge:

    - the acceleration is extrapolated only up to the stale instant; from
      then on a is held at 0 and the angle continues at the speed reached;
    - the angle is held below the next real tooth: the shaft cannot have
      passed it without an edge. D is the distance from the last edge's
      tooth to the next real tooth: one pitch, or ``missing + 1`` pitches
      when the last edge is the tooth before the gap (the filter learns the
      gap's place from the ``missing + 1``-pitch steps of the angles it
      gets; :meth:`set_next_angle` or ``edge(..., next_angle)`` overrides it
      with the decoder's knowledge). While stale the bound is
      ``last + D (1 - 1e-6)``; before, D is at least the largest step seen
      so far (a gap the filter was not told of, lost edges) and the bound
      ``2 sqrt(r_angle)`` higher (the next flank may lie that much late:
      per-tooth error);
    - while stale, ``|omega| <= D / (t - t_edge)``: the mean speed since the
      last edge was below that, so omega -> 0 as t grows;
    - at all times the angle is bounded below by the last edge's (angles
      never decrease, the sensor being direction-blind; omega is then
      clipped at >= 0);
    - the covariance is propagated by the model and then capped (by
      symmetric scaling, which keeps it positive semi-definite) at D^2 for
      theta, ``(D / (t - t_edge))^2`` for omega (while stale) and
      ``accel_std0^2`` for a.

    The bounds act only on the outputs of :meth:`estimate_at`, never on the
    filter state.

    When edges come back after more than ``reinit_time`` (default: the
    stale time) the filter re-initialises at the first new edge (omega0 =
    the mean speed over the pause), counted in ``counters['reinits']``;
    after a shorter pause the normal prediction (large Q) and update recover.

    Robustness: a non-finite edge time or angle, an edge time not after the
    previous one, or an angle not above the previous edge's, is ignored and
    counted; the filter never raises on data.

    Parameters
    ----------
    pitch : float
        Tooth pitch 2 pi / teeth (rad).
    q_jerk : float
        Intensity of the white jerk (rad^2/s^5).
    r_angle : float
        Variance of the per-tooth flank position error (rad^2).
    timer_resolution : float
        Stamp resolution (s); 0 if the stamps are exact.
    jitter_std : float
        Standard deviation of a white time jitter of the edges (s).
    q_omega : float
        Intensity of a white angular acceleration noise on omega (rad^2/s^3).
    stale_time : float, optional
        Time without edges after which the sensor is stale (s).
    reinit_time : float, optional
        Pause after which the filter re-initialises (s); default stale_time.
    omega0 : float
        Speed at the first initialisation (rad/s).
    omega_std0, accel_std0 : float
        Prior standard deviations of omega (rad/s) and a (rad/s^2).
    missing : int
        Missing teeth of the wheel (-), 2 on a 60-2 engine wheel; used only
        for the bound of the prediction across the gap (see above).
    name : str
        Sensor name, for diagnostics.

    Attributes
    ----------
    counters : dict
        ``edges`` used, ``non_finite`` (or not a number), ``non_increasing``
        (edge time not after the previous), ``angle_backwards`` (angle not above the
        previous edge's), ``reinits``.
    innovation : float
        Innovation z - H x of the last update (rad).
    """

    __slots__ = ('pitch', 'missing', 'teeth', '_phase', '_maxstep', 'q_jerk', 'q_omega',
                 'r_angle', 'timer_resolution', 'jitter_std',
                 'stale_time', 'reinit_time', 'omega0', 'omega_std0', 'accel_std0', 'name',
                 'counters', 'innovation', '_half', '_rq', '_init', '_t', '_te', '_ze', '_the',
                 '_next', '_interval', '_th', '_w', '_a', '_p00', '_p01', '_p02', '_p11', '_p12',
                 '_p22', '_late')

    def __init__(self, pitch: float, q_jerk: float, r_angle: float = 0.0,
                 timer_resolution: float = 0.0, jitter_std: float = 0.0, q_omega: float = 0.0,
                 stale_time: Optional[float] = None, reinit_time: Optional[float] = None,
                 omega0: float = 0.0, omega_std0: float = 500.0, accel_std0: float = 1000.0,
                 missing: int = 0, name: str = ''):
        for key, val in (('pitch', pitch), ('q_jerk', q_jerk)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f'prefilter: {key} must be a finite number > 0, got {val!r}')
        for key, val in (('r_angle', r_angle), ('timer_resolution', timer_resolution),
                         ('jitter_std', jitter_std), ('q_omega', q_omega)):
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f'prefilter: {key} must be a finite number >= 0, got {val!r}')
        for key, val in (('stale_time', stale_time), ('reinit_time', reinit_time)):
            if val is not None and not (math.isfinite(val) and val > 0):
                raise ValueError(f'prefilter: {key} must be > 0 or None, got {val!r}')
        for key, val in (('omega_std0', omega_std0), ('accel_std0', accel_std0)):
            if not (math.isfinite(val) and val > 0):
                raise ValueError(f'prefilter: {key} must be a finite number > 0, got {val!r}')
        self.pitch = float(pitch)
        self.missing = int(missing)
        self.teeth = int(round(TWO_PI / self.pitch))
        if self.missing:
            if (abs(self.teeth * self.pitch - TWO_PI) > 1e-9
                    or not 0 < self.missing < self.teeth - 2):
                raise ValueError(f'prefilter: missing={missing!r} needs pitch = 2 pi / teeth with '
                                 f'missing < teeth - 2, got pitch {pitch!r}')
        elif self.missing < 0:
            raise ValueError(f'prefilter: missing must be >= 0, got {missing!r}')
        self._phase = None   # tooth index (mod teeth) of the tooth after the gap, once seen
        self._maxstep = 0.0  # largest angle step between edges seen (rad)
        self.q_jerk = float(q_jerk)
        self.q_omega = float(q_omega)
        self.r_angle = float(r_angle)
        self._late = 2.0 * math.sqrt(self.r_angle)  # a flank may come this much late (rad)
        self.timer_resolution = float(timer_resolution)
        self.jitter_std = float(jitter_std)
        self.stale_time = stale_time
        self.reinit_time = reinit_time
        self.omega0 = float(omega0)
        self.omega_std0 = float(omega_std0)
        self.accel_std0 = float(accel_std0)
        self.name = name
        self.counters = {'edges': 0, 'non_finite': 0, 'non_increasing': 0,
                         'angle_backwards': 0, 'reinits': 0}
        self.innovation = 0.0
        self._half = 0.5 * self.timer_resolution
        # R = r_angle + omega^2 * (res^2/12 + jitter^2)
        self._rq = self.timer_resolution ** 2 / 12.0 + self.jitter_std ** 2
        self._init = False
        self._t = self._te = -math.inf
        self._ze = self._the = 0.0
        self._next = self.pitch
        self._interval = None
        self._th = self._w = self._a = 0.0
        self._p00 = self.pitch ** 2
        self._p11 = self.omega_std0 ** 2
        self._p22 = self.accel_std0 ** 2
        self._p01 = self._p02 = self._p12 = 0.0

    # ------------------------------------------------------------------ state
    @property
    def x(self) -> np.ndarray:
        """State estimate [theta, omega, a] (rad, rad/s, rad/s^2), a new array."""
        return np.array([self._th, self._w, self._a])

    @property
    def P(self) -> np.ndarray:
        """Covariance of x (rad^2, rad^2/s, ...), a new 3x3 array."""
        return _sym(self._p00, self._p01, self._p02, self._p11, self._p12, self._p22)

    @property
    def initialised(self) -> bool:
        """True once the first edge (or :meth:`initialise`) set the state."""
        return self._init

    @property
    def t(self) -> float:
        """Time of the state x (s, true-time axis); -inf before initialisation."""
        return self._t

    @property
    def last_edge_time(self) -> float:
        """Instant of the last edge used, stamp + res/2 (s); -inf before any."""
        return self._te

    @property
    def last_edge_angle(self) -> float:
        """Tooth angle of the last edge used (rad)."""
        return self._ze

    def measurement_variance(self, omega: Optional[float] = None) -> float:
        """R of an edge at speed omega (rad^2): r_angle + omega^2 (res^2/12 + jitter^2)."""
        w = self._w if omega is None else omega
        return self.r_angle + w * w * self._rq

    def stale_time_at(self) -> float:
        """Effective stale time (s): stale_time, or max(0.2 s, 8 x last edge interval)."""
        if self.stale_time is not None:
            return self.stale_time
        iv = self._interval
        return 0.2 if iv is None else max(0.2, 8.0 * iv)

    def time_since_edge(self, t_s: float) -> float:
        """Time since the last edge instant (s); inf before any edge."""
        if not self._init:
            return math.inf
        return t_s - self._te

    def stale(self, t_s: float) -> bool:
        """True if no edge came for longer than the stale time at ``t_s`` (s), or none yet."""
        if not self._init:
            return True
        return t_s - self._te > self.stale_time_at()

    # ------------------------------------------------------------------ filter
    def initialise(self, t_s: float, angle: float, omega: Optional[float] = None,
                   accel: float = 0.0, P: Optional[np.ndarray] = None) -> None:
        """Set the state at time ``t_s`` (s, true-time axis: a stamp + res/2).

        Parameters
        ----------
        t_s : float
            Time of the state (s).
        angle : float
            theta (rad); taken as the angle of an edge at t_s.
        omega, accel : float
            Speed (rad/s; default omega0) and acceleration (rad/s^2).
        P : array_like, optional
            3x3 covariance; default ``diag(R, omega_std0^2, accel_std0^2)``,
            R the measurement variance at ``|omega| + omega_std0``.
        """
        w = self.omega0 if omega is None else float(omega)
        self._th, self._w, self._a = float(angle), w, float(accel)
        if P is None:
            # the edge's R at an unknown speed: |omega| + omega_std0 (conservative)
            self._p00 = self.measurement_variance(abs(w) + self.omega_std0) + 1e-18
            self._p01 = self._p02 = self._p12 = 0.0
            self._p11 = self.omega_std0 ** 2
            self._p22 = self.accel_std0 ** 2
        else:
            P = np.asarray(P, dtype=float)
            self._p00, self._p01, self._p02 = float(P[0, 0]), float(P[0, 1]), float(P[0, 2])
            self._p11, self._p12, self._p22 = float(P[1, 1]), float(P[1, 2]), float(P[2, 2])
        self._t = self._te = float(t_s)
        self._ze = self._the = float(angle)
        self._next = float(angle) + self.pitch
        self._interval = None
        self._init = True

    def predict(self, dt: float) -> None:
        """Propagate x and P over dt (s) with F(dt), Q(dt) (Paper IV eqs. 21-22 solved).

        A negative dt predicts backwards (x exactly, P with Q(|dt|): conservative).
        """
        d = float(dt)
        h = 0.5 * d * d
        # x <- F x                                          (eq. 21)
        self._th += self._w * d + self._a * h
        self._w += self._a * d
        # P <- F P F^T + Q(dt)                               (eq. 22)
        self._p00, self._p01, self._p02, self._p11, self._p12, self._p22 = _propagate(
            self._p00, self._p01, self._p02, self._p11, self._p12, self._p22, d,
            self.q_jerk, self.q_omega)
        self._t += d

    def update(self, z: float, R: Optional[float] = None) -> None:
        """Measurement update with theta measured as z (rad) (Paper IV eqs. 18-20).

        R (rad^2) defaults to :meth:`measurement_variance` at the current omega.
        """
        if R is None:
            R = self.r_angle + self._w * self._w * self._rq
        p00, p01, p02 = self._p00, self._p01, self._p02
        inv = 1.0 / (p00 + R)
        # K = P H^T (H P H^T + R)^-1                         (eq. 20)
        k0, k1, k2 = p00 * inv, p01 * inv, p02 * inv
        y = z - self._th
        self.innovation = y
        # x <- x + K (z - H x)                               (eq. 18)
        self._th += k0 * y
        self._w += k1 * y
        self._a += k2 * y
        # P <- P - K H P                                     (eq. 19)
        # (row 0 as (1 - k0) P0j = R / S P0j: no cancellation when R << P00)
        f = R * inv
        self._p00 = p00 * f
        self._p01 = p01 * f
        self._p02 = p02 * f
        self._p11 -= k1 * p01
        self._p12 -= k1 * p02
        self._p22 -= k2 * p02

    def edge_ns(self, stamp_ns: int, angle: float, next_angle: Optional[float] = None) -> bool:
        """:meth:`edge` with the stamp in integer ns."""
        return self.edge(stamp_ns * 1e-9, angle, next_angle)

    def edge(self, t_s: float, angle: float, next_angle: Optional[float] = None) -> bool:
        """Process one tooth edge: predict to its instant, then update (eqs. 18-22).

        Parameters
        ----------
        t_s : float
            The edge's STAMP (s), floored to the timer resolution; the filter
            uses ``t_s + timer_resolution / 2`` as the edge instant.
        angle : float
            The tooth angle of the edge (rad), from the decoder (eq. 8).
        next_angle : float, optional
            Angle of the next real tooth (rad), e.g.
            ``PulseDecoder.next_angle``; default ``angle + pitch``. Only used
            to bound predictions while no edge comes.

        Returns
        -------
        bool
            False if the edge was ignored (non-finite, not after the last
            edge, angle not increasing), counted in :attr:`counters`.
        """
        try:
            t = t_s + self._half
            ok = t - t == 0.0 and angle - angle == 0.0
        except TypeError:
            ok = False
        if not ok:
            self.counters['non_finite'] += 1
            return False
        if not self._init:
            self.initialise(t, angle)
            self._set_next(angle, next_angle)
            self.counters['edges'] += 1
            return True
        te = self._te
        if not t > te:
            self.counters['non_increasing'] += 1
            return False
        if not angle > self._ze:
            self.counters['angle_backwards'] += 1
            return False
        gap = t - te
        reinit = self.reinit_time
        if reinit is None:                      # = stale_time_at(), inlined
            reinit = self.stale_time
            if reinit is None:
                iv = self._interval
                reinit = 0.2 if iv is None or iv < 0.025 else 8.0 * iv
        if gap > reinit:
            self.counters['reinits'] += 1
            self.initialise(t, angle, omega=(angle - self._ze) / gap)
            self._set_next(angle, next_angle)
            self.counters['edges'] += 1
            return True
        # ---- predict to the edge: x <- F x (eq. 21), P <- F P F^T + Q (eq. 22)
        d = t - self._t
        h = 0.5 * d * d
        w = self._w
        a = self._a
        th = self._th + w * d + a * h
        w += a * d
        p01, p02, p11, p12, p22 = self._p01, self._p02, self._p11, self._p12, self._p22
        a00 = self._p00 + d * p01 + h * p02
        a01 = p01 + d * p11 + h * p12
        a02 = p02 + d * p12 + h * p22
        a12 = p12 + d * p22
        q = self.q_jerk
        d2 = d * d
        qd = q * d
        qd2 = qd * d
        qd3 = qd2 * d
        n00 = a00 + d * a01 + h * a02 + qd3 * d2 * 0.05
        n01 = a01 + d * a02 + qd3 * d * 0.125
        n02 = a02 + qd3 * (1.0 / 6.0)
        n11 = p11 + d * p12 + d * a12 + qd3 * (1.0 / 3.0)
        n12 = a12 + 0.5 * qd2
        n22 = p22 + qd
        qw = self.q_omega
        if qw:
            n00 += qw * d2 * d * (1.0 / 3.0)
            n01 += 0.5 * qw * d2
            n11 += qw * d
        # ---- update with z = angle (eqs. 18-20), R = r + (omega res)^2/12 (+ jitter),
        # omega there the mean speed over the interval (robust also before omega converged)
        wr = (angle - self._ze) / gap
        rr = self.r_angle + wr * wr * self._rq + 1e-30
        inv = 1.0 / (n00 + rr)
        k0 = n00 * inv                          # K = P H^T / (H P H^T + R)   (eq. 20)
        k1 = n01 * inv
        k2 = n02 * inv
        y = angle - th
        self.innovation = y
        self._th = th + k0 * y                  # x + K (z - H x)             (eq. 18)
        self._w = w + k1 * y
        self._a = a + k2 * y
        f = rr * inv                            # P - K H P                   (eq. 19)
        self._p00 = n00 * f                     # (row 0: (1 - k0) P0j = R/(S) P0j, no
        self._p01 = n01 * f                     #  cancellation when R << P00)
        self._p02 = n02 * f
        self._p11 = n11 - k1 * n01
        self._p12 = n12 - k1 * n02
        self._p22 = n22 - k2 * n02
        # ---- bookkeeping
        self._t = t
        self._te = t
        self._interval = gap
        if angle - self._ze > self._maxstep:
            self._maxstep = angle - self._ze
        if self.missing:
            self._gap_step(angle, self._ze)
        self._ze = angle
        self._the = self._th
        if next_angle is None and not self.missing:
            self._next = angle + self.pitch
        else:
            self._set_next(angle, next_angle)
        self.counters['edges'] += 1
        return True

    def _gap_step(self, angle: float, prev: float) -> None:
        """Learn where the gap is from a step of missing + 1 pitches."""
        step = (angle - prev) / self.pitch
        if abs(step - (self.missing + 1)) < 0.25:
            self._phase = int(round(angle / self.pitch)) % self.teeth

    def set_next_angle(self, next_angle: Optional[float]) -> None:
        """Angle of the next real tooth after the last edge (rad), for the stale bound.

        E.g. ``PulseDecoder.next_angle`` after a batch: ``missing + 1``
        pitches on when the last edge was the tooth before the gap. None or
        a value not above the last edge's angle restores one pitch.
        """
        if self._init:
            self._set_next(self._ze, next_angle)

    def _set_next(self, angle: float, next_angle: Optional[float]) -> None:
        if next_angle is not None and next_angle - next_angle == 0.0 and next_angle > angle:
            self._next = float(next_angle)
            return
        k = 1
        if self.missing and self._phase is not None:
            n = int(round(angle / self.pitch))
            if (n - self._phase) % self.teeth == self.teeth - self.missing - 1:
                k = self.missing + 1
        self._next = angle + k * self.pitch

    # ------------------------------------------------------------------ outputs
    def estimate_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Prediction of x and P to the output instant ``t_s`` (s); the filter is unchanged.

        ``t_s`` is on the true-time axis (a clock instant, no stamp
        correction). After the last edge: eqs. 21-22 with the stale-sensor
        bounds of the class notes; before it (an output instant older than
        the last edge): backward prediction (x exact, P with Q(|dt|)).
        Before the first edge (or for a non-finite t_s): x = 0 with the prior
        covariance.

        Returns
        -------
        x : ndarray, shape (3,)
            [theta, omega, a] (rad, rad/s, rad/s^2).
        P : ndarray, shape (3, 3)
            Its covariance.
        """
        try:
            ok = self._init and t_s - t_s == 0.0
        except TypeError:
            ok = False
        if not ok:
            return (np.zeros(3),
                    np.diag([self.pitch ** 2, self.omega_std0 ** 2, self.accel_std0 ** 2]))
        return self._estimate(float(t_s))

    def theta_omega_at(self, t_s: float) -> tuple[float, float]:
        """(theta, omega) of :meth:`estimate_at` without the covariance (fast path).

        Same prediction and stale-sensor bounds; for the estimators that
        sample the angle at their rate (twice per millisecond in the chain).
        """
        if not self._init or not t_s - t_s == 0.0:
            return 0.0, 0.0
        d = t_s - self._t
        th, w, a = self._th, self._w, self._a
        if d <= 0.0:
            return th + w * d + 0.5 * a * d * d, w + a * d
        since = t_s - self._te
        st = self.stale_time                    # = stale_time_at(), inlined (hot path)
        if st is None:
            iv = self._interval
            st = 0.2 if iv is None or iv < 0.025 else 8.0 * iv
        d_a = st - (self._t - self._te)
        if d_a > d:
            d_a = d
        elif d_a < 0.0:
            d_a = 0.0
        th += w * d_a + 0.5 * a * d_a * d_a
        w += a * d_a
        rest = d - d_a
        dist = self._next - self._ze
        if rest > 0.0:
            th += w * rest
            hi = self._ze + dist * (1.0 - 1e-6)
        else:
            hi = (self._ze + (dist if dist > self._maxstep else self._maxstep) * (1.0 - 1e-6)
                  + self._late)
        if th > hi:
            th = hi
        lo = self._the if self._the < self._ze else self._ze
        if th < lo:
            th = lo
            if w < 0.0:
                w = 0.0
        if rest > 0.0:
            cap = dist / since
            w = min(max(w, -cap), cap)
        return th, w

    def _estimate(self, t: float):
        d = t - self._t
        th, w, a = self._th, self._w, self._a
        P = (self._p00, self._p01, self._p02, self._p11, self._p12, self._p22)
        if d <= 0.0:
            h = 0.5 * d * d
            x = np.array([th + w * d + a * h, w + a * d, a])
            return x, _sym(*_propagate(*P, d, self.q_jerk, self.q_omega))
        since = t - self._te
        t_stale = self.stale_time_at()
        # part of the interval predicted with the acceleration, the rest with a = 0
        d_a = min(d, max(0.0, t_stale - (self._t - self._te)))
        h = 0.5 * d_a * d_a
        th += w * d_a + a * h
        w += a * d_a
        P = _propagate(*P, d_a, self.q_jerk, self.q_omega)
        rest = d - d_a
        if rest > 0.0:
            a = 0.0
            th += w * rest
            P = _propagate(*P, rest, self.q_jerk, self.q_omega)
        p00, p01, p02, p11, p12, p22 = P
        dist = self._next - self._ze
        hi = self._ze + dist * (1.0 - 1e-6)
        lo = min(self._the, self._ze)
        cap_w = None
        if rest > 0.0:                           # stale
            cap_w = dist / since                 # mean speed since the edge was below
        else:
            # before stale: the next flank may be late by the tooth error, and a gap the
            # filter was not told of (or lost edges) spans the largest step seen
            hi = (self._ze + max(dist, self._maxstep) * (1.0 - 1e-6)
                  + 2.0 * math.sqrt(self.r_angle))
        if th > hi:
            th = hi                              # cannot have passed the next tooth
        if th < lo:
            th = lo                              # angles never decrease
            if w < 0.0:
                w = 0.0
        if cap_w is not None:
            if w > cap_w:
                w = cap_w
            elif w < -cap_w:
                w = -cap_w
        # cap the covariance by symmetric scaling S P S (keeps it PSD)
        s0 = math.sqrt(dist * dist / p00) if p00 > dist * dist else 1.0
        s1 = 1.0
        if cap_w is not None and p11 > cap_w * cap_w:
            s1 = cap_w / math.sqrt(p11)
        s2 = self.accel_std0 / math.sqrt(p22) if p22 > self.accel_std0 ** 2 else 1.0
        Pm = _sym(p00 * s0 * s0, p01 * s0 * s1, p02 * s0 * s2, p11 * s1 * s1, p12 * s1 * s2,
                  p22 * s2 * s2)
        return np.array([th, w, a]), Pm


def _propagate(p00, p01, p02, p11, p12, p22, d, q, qw):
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


def _sym(p00, p01, p02, p11, p12, p22) -> np.ndarray:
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


def make_prefilter(teeth: int, missing: int = 0, timer_resolution: float = 0.0,
                   tooth_error_std: float = 0.0, sensor: str = 'engine',
                   **overrides) -> EventPrefilter:
    """An :class:`EventPrefilter` with the tuning defaults of a sensor type.

    Parameters
    ----------
    teeth : int
        Teeth per revolution including the missing ones (-).
    missing : int
        Missing teeth (-): the decoder handles the gap; the prefilter uses
        it only to bound its prediction across the gap.
    timer_resolution : float
        Stamp resolution (s).
    tooth_error_std : float
        Standard deviation of the per-tooth flank position error (rad):
        ``r_angle = tooth_error_std**2``.
    sensor : str
        'engine' (60-2 flywheel, ~150-300 rad/s) or 'wheel' (ABS, 10-30
        rad/s): selects :data:`DEFAULTS`.
    **overrides
        Any :class:`EventPrefilter` parameter.
    """
    if sensor not in DEFAULTS:
        raise ValueError(f'make_prefilter: sensor must be one of {sorted(DEFAULTS)}, '
                         f'got {sensor!r}')
    if int(teeth) < 3 or not 0 <= int(missing) < int(teeth) - 2:
        raise ValueError(f'make_prefilter: invalid tooth count {teeth}-{missing}')
    if not (math.isfinite(tooth_error_std) and tooth_error_std >= 0):
        raise ValueError(f'make_prefilter: tooth_error_std must be >= 0, got {tooth_error_std!r}')
    kw = dict(DEFAULTS[sensor])
    kw.update(r_angle=float(tooth_error_std) ** 2, timer_resolution=float(timer_resolution),
              missing=int(missing), name=sensor)
    kw.update(overrides)
    return EventPrefilter(TWO_PI / int(teeth), **kw)
