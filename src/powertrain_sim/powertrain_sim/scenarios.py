"""Driving scenarios (SPEC.md section 6) as driver profiles.

A profile is a piecewise-constant chassis acceleration request a_ref(t)
with a start speed. The open-loop driver turns it into a torque request by
feed-forward through the rigid-body model (no feedback): the way the
thesis's Fig. 3.1 applies a step in requested torque.

- ``tip_in``: steady engine braking in negative contact (-0.5 m/s^2 at
  5 m/s), then at t0 a request of +1.5 m/s^2.
- ``tip_out``: the mirror image, from +1.5 m/s^2 to engine braking.
- ``estimation_drive``: a seeded sequence of tip-ins and tip-outs (the
  stepwise acceleration reference of Paper V) keeping the planned speed
  between v_min + 1 and v_max - 1 m/s, with a backlash traverse at every
  change of sign.

:func:`check_drivable` refuses a profile whose planned speed takes the
engine out of :data:`ENGINE_RPM_RANGE` in the vehicle's gear (a tip-in held
for a minute is no drive: 32 000 rpm in first gear; a tip-out held past
14 s runs the car backwards on engine braking).
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from typing import Optional

import numpy as np

from backlash_common.feedforward import feedforward_torque
from backlash_common.road import RoadLoad, RoadParams
from backlash_common.vehicle import Vehicle

__all__ = ['DriverProfile', 'Manoeuvre', 'tip_in', 'tip_out', 'estimation_drive',
           'make_profile', 'SCENARIOS', 'OpenLoopTorque', 'feedforward_torque', 'check_drivable',
           'ENGINE_RPM_RANGE']

SCENARIOS = ('tip_in', 'tip_out', 'estimation_drive')
#: engine speed (rpm) a profile's planned drive must keep in the vehicle's gear: the plant has no clutch,
#: no stall and no rev limiter, so below the range the car would stand or roll backwards in gear and
#: above it no engine turns (this project's choice; the estimation drive keeps 1040-3470 rpm in the
#: reference car's first gear)
ENGINE_RPM_RANGE = (300.0, 7000.0)


@dataclasses.dataclass(frozen=True)
class Manoeuvre:
    """A change of the acceleration request that crosses zero torque.

    Attributes
    ----------
    t0 : float
        Instant of the step in the driver's request (s).
    kind : str
        'tip_in' (to positive torque) or 'tip_out'.
    a_before, a_after : float
        Requested acceleration before and after (m/s^2).
    t_end : float
        End of the manoeuvre: the next change of request or the end (s).
    """

    t0: float
    kind: str
    a_before: float
    a_after: float
    t_end: float


@dataclasses.dataclass(frozen=True)
class DriverProfile:
    """Piecewise-constant acceleration request.

    Attributes
    ----------
    name : str
        Scenario name.
    times : tuple of float
        Start time of each segment (s); the first is 0.
    accels : tuple of float
        Requested chassis acceleration of each segment (m/s^2).
    v0 : float
        Speed at t = 0 (m/s).
    duration : float
        Length of the scenario (s).
    """

    name: str
    times: tuple
    accels: tuple
    v0: float
    duration: float

    def __post_init__(self):
        if len(self.times) != len(self.accels) or not self.times or self.times[0] != 0:
            raise ValueError('profile: times and accels must be equally long and start at t = 0')
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise ValueError('profile: segment times must increase')
        if not all(math.isfinite(a) for a in self.accels):
            raise ValueError('profile: accelerations must be finite')
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f'profile: duration must be > 0, got {self.duration!r}')

    def a_ref(self, t: float) -> float:
        """Requested acceleration at time t (m/s^2)."""
        return self.accels[max(bisect.bisect_right(self.times, t) - 1, 0)]

    def v_plan(self, t: float) -> float:
        """Speed the profile plans at time t (integral of a_ref) (m/s)."""
        v = self.v0
        for k, t_start in enumerate(self.times):
            t_stop = self.times[k + 1] if k + 1 < len(self.times) else math.inf
            if t <= t_start:
                break
            v += self.accels[k] * (min(t, t_stop) - t_start)
        return v

    @property
    def manoeuvres(self) -> list[Manoeuvre]:
        """The tip-ins and tip-outs of the profile (changes of sign of a_ref)."""
        out = []
        for k in range(1, len(self.times)):
            a0, a1 = self.accels[k - 1], self.accels[k]
            if (a0 < 0 <= a1) or (a0 >= 0 > a1):
                t_end = self.times[k + 1] if k + 1 < len(self.times) else self.duration
                out.append(Manoeuvre(self.times[k], 'tip_in' if a1 >= 0 else 'tip_out', a0, a1, t_end))
        return out


def tip_in(t0: float = 1.0, duration: Optional[float] = None, v0: float = 5.0,
           a_before: float = -0.5, a_after: float = 1.5) -> DriverProfile:
    """Tip-in: engine braking, then a step to a_after at t0 (SPEC section 6)."""
    duration = t0 + 3.0 if duration is None else duration
    return DriverProfile('tip_in', (0.0, t0), (a_before, a_after), v0, duration)


def tip_out(t0: float = 1.0, duration: Optional[float] = None, v0: float = 5.0,
            a_before: float = 1.5, a_after: float = -0.5) -> DriverProfile:
    """Tip-out: acceleration, then a step to engine braking at t0."""
    duration = t0 + 3.0 if duration is None else duration
    return DriverProfile('tip_out', (0.0, t0), (a_before, a_after), v0, duration)


def estimation_drive(seconds: float = 60.0, seed: int = 0, v0: float = 5.0,
                     v_min: float = 3.0, v_max: float = 10.0) -> DriverProfile:
    """Seeded sequence of tip-ins and tip-outs for estimation (SPEC section 6).

    Segments of 0.8-3 s alternate between accelerating (+0.4..+1.5 m/s^2)
    and engine braking (-0.3..-0.9 m/s^2); the planned speed stays within
    [v_min + 1, v_max - 1] (each segment ends at least 0.5 m/s inside that
    band, so the next one has room), and the true one within [v_min, v_max].
    Every change of sign traverses the backlash.
    """
    if not (seconds > 0 and v_min < v0 < v_max and v_max - v_min > 3):
        raise ValueError('estimation_drive: need seconds > 0, v_min < v0 < v_max and '
                         'v_max - v_min > 3 m/s')
    rng = np.random.default_rng(seed)
    lo, hi = v_min + 1.0, v_max - 1.0
    margin = 0.5  # every segment ends this far inside the band: the next one has room
    times = [0.0]
    accels = [-0.4]
    t, v = 1.0, v0 - 0.4  # settle for 1 s in engine braking
    sign = 1
    while t < seconds:
        dur = float(rng.uniform(1.5, 3.0))
        mag = float(rng.uniform(0.4, 1.5)) if sign > 0 else float(rng.uniform(0.3, 0.9))
        room = (hi - v) if sign > 0 else (v - lo)          # distance to the far limit
        need = (lo + margin - v) if sign > 0 else (v - hi + margin)  # to end inside
        dur = min(max(dur, need / mag), room / mag)
        if dur < 0.8:  # little room: a shorter, gentler segment that still traverses
            dur = 0.8
            mag = room / dur  # >= margin / 0.8 = 0.625 m/s^2 and within the ranges above
        a = sign * mag
        times.append(t)
        accels.append(a)
        v += a * dur
        t += dur
        sign = -sign
    return DriverProfile('estimation_drive', tuple(times), tuple(accels), v0, float(seconds))


def make_profile(name: str, seconds: Optional[float] = None, seed: int = 0,
                 t0: float = 1.0) -> DriverProfile:
    """Profile by scenario name ('tip_in', 'tip_out', 'estimation_drive')."""
    if name == 'tip_in':
        return tip_in(t0=t0, duration=seconds)
    if name == 'tip_out':
        return tip_out(t0=t0, duration=seconds)
    if name == 'estimation_drive':
        return estimation_drive(seconds=60.0 if seconds is None else seconds, seed=seed)
    raise ValueError(f'unknown scenario {name!r} (choose from {", ".join(SCENARIOS)})')


def check_drivable(profile: DriverProfile, vehicle: Vehicle,
                   rpm_range: tuple = ENGINE_RPM_RANGE) -> None:
    """Refuse a profile whose planned speed (:meth:`DriverProfile.v_plan`, piecewise linear) takes the
    engine out of ``rpm_range`` (rpm) in the vehicle's gear (``i``, ``r_wheel``) before its end.

    Raises
    ------
    ValueError
        Naming the scenario, its length, the instant and speed where it leaves the range, and the
        longest length that keeps it.
    """
    rpm_per_ms = vehicle.i / vehicle.r_wheel * 60.0 / (2.0 * math.pi)      # engine rpm per m/s
    lo, hi = rpm_range[0] / rpm_per_ms, rpm_range[1] / rpm_per_ms          # m/s
    # v_plan is piecewise linear: its extremes are at the segment starts within the profile and its end
    starts = np.asarray(profile.times, dtype=float)
    t = np.append(starts[starts < profile.duration], profile.duration)
    a = np.asarray(profile.accels[:len(t) - 1], dtype=float)
    v = profile.v0 + np.concatenate(([0.0], np.cumsum(a * np.diff(t))))
    outside = np.flatnonzero((v < lo) | (v > hi))
    if not len(outside):
        return
    k = int(outside[0])
    edge = hi if v[k] > hi else lo
    if k == 0:
        where, hint = f'starts at {profile.v0:g} m/s', 'give a start speed inside the range'
    else:
        t_out = t[k - 1] + (edge - v[k - 1]) / a[k - 1]
        where = f'{"exceeds" if edge == hi else "falls below"} {edge:.1f} m/s at {t_out:.1f} s'
        hint = f'at most {math.floor(t_out * 10) / 10:.1f} s of it'
    if profile.name in ('tip_in', 'tip_out'):
        hint += ('; a tip-in or tip-out is a manoeuvre of a few seconds, the estimation_drive scenario keeps '
                 '3-10 m/s for any length')
    raise ValueError(f'scenario {profile.name} for {profile.duration:g} s: its planned speed {where}, the '
                     f'engine outside {rpm_range[0]:.0f}-{rpm_range[1]:.0f} rpm ({lo:.1f}-{hi:.1f} m/s in this '
                     f'vehicle\'s gear: i {vehicle.i:g}, wheel radius {vehicle.r_wheel:g} m; the plant has no '
                     f'clutch, stall or rev limiter): {hint}')


class OpenLoopTorque:
    """Open-loop driver: feed-forward torque request for a profile.

    Parameters
    ----------
    vehicle : Vehicle
        Vehicle parameters (the driver's model of the car).
    road : RoadParams
        Road load the driver expects.
    profile : DriverProfile
        The acceleration request.
    rate_limit : float
        Largest change of the request (Nm/s); ``inf`` gives steps as in
        thesis Fig. 3.1.
    """

    def __init__(self, vehicle: Vehicle, road: RoadParams, profile: DriverProfile,
                 rate_limit: float = math.inf):
        if not rate_limit > 0:
            raise ValueError(f'open-loop driver: rate_limit must be > 0, got {rate_limit!r}')
        self.vehicle = vehicle
        self.road = RoadLoad(road, vehicle.r_wheel, vehicle.J_l)
        self.profile = profile
        self.rate_limit = rate_limit
        self._last: Optional[tuple[float, float]] = None

    def target(self, t: float) -> float:
        """Unlimited feed-forward torque at time t (Nm)."""
        return feedforward_torque(self.vehicle, self.road, self.profile.a_ref(t),
                                  self.profile.v_plan(t))

    def __call__(self, t: float) -> float:
        """Torque request at time t (Nm), rate limited."""
        u = self.target(t)
        if self._last is not None and math.isfinite(self.rate_limit):
            t_prev, u_prev = self._last
            du = self.rate_limit * max(t - t_prev, 0.0)
            u = min(max(u, u_prev - du), u_prev + du)
        self._last = (t, u)
        return u
