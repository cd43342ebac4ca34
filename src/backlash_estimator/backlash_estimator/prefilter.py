"""Event-based Kalman prefilter of a tooth-wheel angle (and, re-exported, its fixed-rate baseline).

:class:`EventPrefilter` is the continuous-discrete Kalman filter of Paper IV
§3.2 on the triple-integrator shaft model x = [theta, omega, a] of §3.1
(:mod:`.prefilter_model`: the model, its exact F(dt), Q(dt), and the
fixed-rate baseline :class:`QuantizedAngleKF` of eq. 16): between edges x
and P follow eqs. 21-22 exactly, and each tooth edge is a measurement update
(eqs. 18-20) of theta with the angle of that tooth (Paper VI eq. 8, from
:class:`~backlash_estimator.pulses.PulseDecoder`). It is built from three
parts, each a module: the state and its Kalman steps
(:class:`~.prefilter_core.PrefilterState`), the per-edge step
(:meth:`EventPrefilter.edge`, here, the hot path), and the outputs between
edges with the stale-sensor bounds (:class:`~.prefilter_outputs.StaleBounds`).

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

from .prefilter_core import PrefilterState
from .prefilter_model import TWO_PI, QuantizedAngleKF, triple_integrator, van_loan
from .prefilter_outputs import StaleBounds

__all__ = ['EventPrefilter', 'QuantizedAngleKF', 'make_prefilter', 'triple_integrator',
           'van_loan', 'DEFAULTS']

#: Tuning defaults per sensor type (see the module notes): jerk intensity
#: q_jerk (rad^2/s^5), initial standard deviations of omega (rad/s) and a
#: (rad/s^2) at (re-)initialisation.
DEFAULTS = {
    'engine': {'q_jerk': 3e5, 'omega_std0': 500.0, 'accel_std0': 1000.0},
    'wheel': {'q_jerk': 3e2, 'omega_std0': 50.0, 'accel_std0': 30.0},
}


class EventPrefilter(StaleBounds, PrefilterState):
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

    Missing edges (standing still, cable cut): after ``stale_time`` without
    an edge :meth:`stale` is True, and the outputs of :meth:`estimate_at` stay
    bounded (no acceleration extrapolated, never past the next real tooth,
    the speed capped by the mean speed since the last edge); the bounds are
    listed in :class:`~.prefilter_outputs.StaleBounds`.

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

    __slots__ = ()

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
