"""The state of the event-based prefilter and its Kalman steps, in filterpy's vocabulary.

:class:`PrefilterState` holds ``x = [theta, omega, a]`` and the symmetric
``P`` as plain floats (three and six of them: no numpy call per edge) with
:meth:`~PrefilterState.predict` (Paper IV eqs. 21-22 solved over dt) and
:meth:`~PrefilterState.update` (eqs. 18-20). The filter users work with is
:class:`~backlash_estimator.prefilter.EventPrefilter`, which adds the
per-edge step and, from :mod:`.prefilter_outputs`, the bounded outputs.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from .prefilter_model import TWO_PI, propagate_cov, sym_matrix

__all__ = ['PrefilterState']


class PrefilterState:
    """x, P and the tuning of one event prefilter; the parameters are documented on
    :class:`~backlash_estimator.prefilter.EventPrefilter`, which is the class to use."""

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
        return sym_matrix(self._p00, self._p01, self._p02, self._p11, self._p12, self._p22)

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
        self._p00, self._p01, self._p02, self._p11, self._p12, self._p22 = propagate_cov(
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
