"""Tooth-wheel speed sensors and the engine control system (ECS) signal.

A tooth wheel with N teeth (some possibly missing, as on a 60-2 engine
wheel) gives one edge each time a tooth flank passes the pick-up. Edge
instants are located exactly inside each event-free trajectory segment of
the plant: the angle is the cubic Hermite interpolant of the exact angle and
speed at both ends of the segment (error below 1e-9 rad over a 1 ms
segment of the reference car, i.e. picoseconds in time), solved by Newton
iterations for each flank angle. The sensor is direction-blind, as Hall and
variable-reluctance pick-ups are: edges are produced when the wheel turns
backwards too. Stamps are quantised down to the timer resolution (the
counter value latched at the edge), optionally after a seeded Gaussian time
jitter (a jittered stamp never precedes the previous one nor t = 0); a fixed
per-tooth position error pattern (seeded) shifts each flank.

The edge search is bounded: a segment whose state is not finite, or in
which the wheel would turn faster than :data:`MAX_SENSOR_SPEED` (the plant
has diverged, e.g. on absurd vehicle parameters), raises
:class:`SensorError` instead of looping over billions of flanks; each
flank's root is found in at most :data:`MAX_ROOT_ITERATIONS` steps.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from .plant import NS, Segment
from backlash_common.vehicle import Vehicle

__all__ = ['ToothWheel', 'ToothWheelConfig', 'Ecs', 'EcsConfig', 'EcsSample',
           'engine_wheel', 'abs_wheel', 'SensorError', 'MAX_SENSOR_SPEED', 'MAX_ROOT_ITERATIONS']

TWO_PI = 2.0 * math.pi
#: fastest a tooth wheel may turn (rad/s): 10x an engine at 19 000 rpm. A plant state
#: beyond it has diverged; the edge search refuses it (SensorError) instead of looping
#: over every flank passed.
MAX_SENSOR_SPEED = 2.0e4
#: iterations of the Newton-bisection search of one flank instant (converges in < 10)
MAX_ROOT_ITERATIONS = 30


class SensorError(ValueError):
    """The plant trajectory a sensor is given is not physical (non-finite or far too fast).

    The message names the sensor, the instant and what went wrong.
    """


@dataclasses.dataclass(frozen=True)
class ToothWheelConfig:
    """Imperfections of a tooth-wheel sensor.

    Attributes
    ----------
    position_error_std : float
        Standard deviation of the fixed per-tooth flank position error (rad).
    jitter_std : float
        Standard deviation of the time jitter of each edge (s).
    seed : int
        Seed of the error pattern and jitter.
    """

    position_error_std: float = 0.0
    jitter_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        for key in ('position_error_std', 'jitter_std'):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'sensor: key {key!r}: must be a finite number >= 0, got {value!r}')


class ToothWheel:
    """Edge generator of one tooth wheel.

    Parameters
    ----------
    name : str
        'engine' or 'wheel' (also the message frame id).
    teeth : int
        Teeth per revolution including the missing ones.
    missing : int
        Missing teeth; they are the last ``missing`` of the revolution.
    timer_resolution : float
        Stamp quantisation (s); 0 keeps nanoseconds.
    state_index : int
        Index of the wheel's angle in the plant state (0 engine, 2 wheel);
        the speed is the next index.
    config : ToothWheelConfig
        Position error pattern and jitter.
    """

    def __init__(self, name: str, teeth: int, missing: int, timer_resolution: float,
                 state_index: int, config: ToothWheelConfig = ToothWheelConfig()):
        if teeth < 3 or not 0 <= missing < teeth - 2:
            raise ValueError(f'{name} sensor: invalid tooth count {teeth}-{missing}')
        self.name = name
        self.teeth = int(teeth)
        self.missing = int(missing)
        self.timer_resolution = float(timer_resolution)
        self.res_ns = int(round(timer_resolution * NS))
        self.index = state_index
        self.config = config
        rng = np.random.default_rng(config.seed)
        # flank position of tooth n, in tooth units: n + error
        err = rng.standard_normal(self.teeth) * config.position_error_std * self.teeth / TWO_PI
        self._present = [n for n in range(self.teeth - self.missing)]
        self._offset = [float(e) for e in err]
        self._emax = float(np.max(np.abs(err))) if self.teeth else 0.0
        self._jitter_rng = np.random.default_rng(config.seed + 7919)
        self._scale = self.teeth / TWO_PI
        self.edge_count = 0
        self._pending: list[int] = []
        self._last_stamp = 0

    @property
    def flank_angles(self) -> np.ndarray:
        """Flank angles within one revolution (rad), present teeth only."""
        return np.array([(n + self._offset[n]) / self._scale for n in self._present])

    def on_segment(self, seg: Segment) -> None:
        """Add the edges inside one plant trajectory segment."""
        i = self.index
        sc = self._scale
        x0, x1 = seg.x0, seg.x1
        z0 = x0[i] * sc
        z1 = x1[i] * sc
        emax = self._emax
        m0 = x0[i + 1] * sc * seg.dt  # dz/dtau at the ends, tau in [0, 1]
        m1 = x1[i + 1] * sc * seg.dt
        if not (math.isfinite(z0) and math.isfinite(z1) and math.isfinite(m0) and math.isfinite(m1)):
            raise SensorError(f'{self.name} sensor: the plant state is not finite at t = '
                              f'{seg.t0_ns / NS:.6g} s (angle {x0[i]!r} -> {x1[i]!r} rad, speed '
                              f'{x0[i + 1]!r} -> {x1[i + 1]!r} rad/s): the simulation has diverged '
                              '(non-physical vehicle or plant parameters?)')
        if m0 > 0 and m1 > 0 and math.floor(z1 + emax) < math.ceil(z0 - emax):
            return  # turning forward and no flank in reach (common on the wheel)
        # cubic z(tau) = c0 + c1 tau + c2 tau^2 + c3 tau^3
        c0, c1 = z0, m0
        c2 = 3 * (z1 - z0) - 2 * m0 - m1
        c3 = 2 * (z0 - z1) + m0 + m1
        # split into monotone pieces at the turning points of the cubic
        qa, qb, qc = 3 * c3, 2 * c2, c1
        cuts = [0.0, 1.0]
        if not (m0 > 0 and m1 > 0) or (qa > 0 and 0 < -qb / (2 * qa) < 1
                                        and qc - qb * qb / (4 * qa) <= 0):
            inner = []
            if abs(qa) > 1e-300:
                disc = qb * qb - 4 * qa * qc
                if disc > 0:
                    sq = math.sqrt(disc)
                    inner = [r for r in ((-qb - sq) / (2 * qa), (-qb + sq) / (2 * qa)) if 0 < r < 1]
            elif abs(qb) > 1e-300 and 0 < -qc / qb < 1:
                inner = [-qc / qb]
            cuts = [0.0] + sorted(inner) + [1.0]
        found = []
        teeth = self.teeth
        present = teeth - self.missing
        offset = self._offset
        pieces = []
        span = 0.0  # flanks (in teeth) the monotone pieces pass
        for a, b in zip(cuts[:-1], cuts[1:]):
            za = ((c3 * a + c2) * a + c1) * a + c0
            zb = ((c3 * b + c2) * b + c1) * b + c0
            pieces.append((a, b, za, zb))
            span += abs(zb - za)
        if not span <= MAX_SENSOR_SPEED * seg.dt * sc + 4.0:
            raise SensorError(f'{self.name} sensor: the wheel turns {span / sc:.3g} rad in {seg.dt:g} s '
                              f'at t = {seg.t0_ns / NS:.6g} s (speed {x0[i + 1]:.3g} -> {x1[i + 1]:.3g} '
                              f'rad/s), faster than {MAX_SENSOR_SPEED:g} rad/s: the simulation has '
                              'diverged (non-physical vehicle or plant parameters?)')
        for a, b, za, zb in pieces:
            rising = za <= zb
            plo, phi_ = (za, zb) if rising else (zb, za)
            for m in range(math.ceil(plo - emax), math.floor(phi_ + emax) + 1):
                n = m % teeth
                if n >= present:
                    continue  # a missing tooth
                target = m + offset[n]
                # half-open in time, (a, b]: an edge exactly at a segment start
                # belongs to the previous segment
                if rising:
                    if not plo < target <= phi_:
                        continue
                elif not plo <= target < phi_:
                    continue
                found.append(_solve_cubic(c0, c1, c2, c3, target, a, b, za, zb))
        if not found:
            return
        if len(found) > 1:
            found.sort()
        t0 = seg.t0_ns
        dt_ns = seg.dt * NS
        jit = self.config.jitter_std
        res = self.res_ns
        for tau in found:
            t = t0 + tau * dt_ns
            if jit > 0:
                t += float(self._jitter_rng.standard_normal()) * jit * NS
            stamp = int(math.floor(t))
            if res > 1:
                stamp -= stamp % res
            if stamp < self._last_stamp:  # jitter may not reorder edges,
                stamp = self._last_stamp  # nor stamp one before the timer started
            self._last_stamp = stamp
            self._pending.append(stamp)
        self.edge_count += len(found)

    def drain(self) -> list[int]:
        """Edge stamps (ns) since the last call, oldest first."""
        out = self._pending
        self._pending = []
        return out


def _solve_cubic(c0, c1, c2, c3, target, a, b, za, zb) -> float:
    """tau in [a, b] where the monotone cubic equals target (Newton + bisection).

    At most :data:`MAX_ROOT_ITERATIONS` steps; each keeps tau inside the
    bracket [lo, hi], so the result is in [a, b] even when it has not
    converged (non-finite coefficients give the bracket's midpoint).
    """
    lo, hi = a, b
    tau = a + (b - a) * ((target - za) / (zb - za)) if zb != za else 0.5 * (a + b)
    if tau != tau:  # nan (non-finite coefficients)
        tau = 0.5 * (a + b)
    increasing = zb >= za
    for _ in range(MAX_ROOT_ITERATIONS):
        f = ((c3 * tau + c2) * tau + c1) * tau + c0 - target
        if (f < 0) == increasing:
            lo = tau
        else:
            hi = tau
        d = (3 * c3 * tau + 2 * c2) * tau + c1
        nxt = tau - f / d if d != 0 else 0.5 * (lo + hi)
        if not lo <= nxt <= hi:
            nxt = 0.5 * (lo + hi)
        if abs(nxt - tau) < 1e-14:
            tau = nxt
            break
        tau = nxt
    return tau


def engine_wheel(vehicle: Vehicle, config: ToothWheelConfig = ToothWheelConfig()) -> ToothWheel:
    """The engine tooth wheel of a vehicle (60-2 on the reference car)."""
    return ToothWheel('engine', vehicle.engine_teeth, vehicle.engine_missing_teeth,
                      vehicle.pulse_timer_resolution, 0, config)


def abs_wheel(vehicle: Vehicle, config: ToothWheelConfig = ToothWheelConfig()) -> ToothWheel:
    """The ABS wheel tooth wheel of a vehicle (48 teeth on the reference car)."""
    return ToothWheel('wheel', vehicle.wheel_teeth, 0, vehicle.pulse_timer_resolution, 2, config)


@dataclasses.dataclass(frozen=True)
class EcsConfig:
    """The engine control system's torque signal.

    Attributes
    ----------
    period : float
        Sample period (s), 10 ms.
    torque_gain, torque_offset : float
        Calculated delivered torque = gain * T_m + offset (+ noise) (-, Nm).
    torque_noise_std : float
        White noise on the calculated torque (Nm).
    speed_resolution : float
        Quantisation of the ECS engine speed signal (rad/s); 0 for none.
        The speed signal is the mean engine speed over the last ECS period
        (the angle travelled divided by the period, as a tooth-period
        counter delivers it), not the instantaneous speed.
    clock_offset : float
        Offset of the ECS clock against the pulse timer (s) (data sets only).
    stamp_jitter_std : float
        Jitter of the ECS time stamps (s) (data sets only).
    seed : int
        Seed of the noise.
    """

    period: float = 0.01
    torque_gain: float = 1.0
    torque_offset: float = 0.0
    torque_noise_std: float = 0.0
    speed_resolution: float = 0.0
    clock_offset: float = 0.0
    stamp_jitter_std: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"ecs: key 'period': must be > 0, got {self.period!r}")
        for key in ('torque_gain', 'torque_offset', 'clock_offset'):
            if not math.isfinite(getattr(self, key)):
                raise ValueError(f'ecs: key {key!r}: must be finite')
        for key in ('torque_noise_std', 'speed_resolution', 'stamp_jitter_std'):
            value = getattr(self, key)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f'ecs: key {key!r}: must be a finite number >= 0, got {value!r}')


@dataclasses.dataclass
class EcsSample:
    """One ECS sample (SI units)."""

    t: float
    counter: int
    torque_request: float
    engine_torque: float
    engine_speed: float


class Ecs:
    """Samples the ECS signal from the plant."""

    def __init__(self, config: EcsConfig = EcsConfig()):
        self.config = config
        self.counter = 0
        self._rng = np.random.default_rng(config.seed + 104729)

    def sample(self, t: float, torque_request: float, t_m: float, omega_m: float,
               stamp: Optional[float] = None) -> EcsSample:
        """ECS sample at plant time ``t`` (s).

        ``omega_m`` is the engine speed the ECS reports (rad/s): the caller
        passes the mean over the last period (see :class:`EcsConfig`).
        """
        c = self.config
        tq = c.torque_gain * t_m + c.torque_offset
        if c.torque_noise_std > 0:
            tq += c.torque_noise_std * float(self._rng.standard_normal())
        speed = omega_m
        if c.speed_resolution > 0:
            speed = round(speed / c.speed_resolution) * c.speed_resolution
        if stamp is None:
            stamp = t + c.clock_offset
            if c.stamp_jitter_std > 0:
                stamp += c.stamp_jitter_std * float(self._rng.standard_normal())
        sample = EcsSample(stamp, self.counter, torque_request, tq, speed)
        self.counter = (self.counter + 1) & 0xFFFFFFFF
        return sample
