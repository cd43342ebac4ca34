"""Simulated powertrain plant with exact per-mode propagation.

The plant of thesis section 2.3.1 is piecewise linear (see :mod:`.model`).
Between events it is propagated exactly with the matrix exponential of the
active mode, the inputs (delayed torque request, road load) held over the
step. Events -- a contact opening, the gap closing at +-alpha, the engine
torque reaching a limit -- are located inside the step: a cubic Hermite
interpolant of the event function (value and exact derivative at both ends)
gives a first estimate, then Newton iterations on the exact solution refine
it to |g| below the tolerance, and the state is propagated exactly to that
instant. Contact cannot chatter: a contact is entered only while the gap
closes (d theta_b/dt > 0 at +alpha) and released only when the shaft torque
changes sign (eq. 2.4), and the instant is placed just past the crossing so
that the new mode's entry condition holds.

The per-mode matrices, propagators and the event location are in
:mod:`.plant_modes`; this module holds the plant's inputs (the delayed
request), its modes and its stepping. Time is kept as integer nanoseconds so
that control periods, the engine delay and edge stamps do not drift.
"""
from __future__ import annotations

import collections
import dataclasses
import math
from typing import Callable, NamedTuple, Optional

import numpy as np

from .model import BacklashModel, EngineMode, Mech, N_STATE, release_row, shaft_torque_row
from .plant_modes import NS, Event, ModeTable
from backlash_common.road import RoadLoad, RoadParams
from backlash_common.vehicle import Vehicle

__all__ = ['Plant', 'PlantConfig', 'RequestStatus', 'Segment', 'TruthSample',
           'steady_state', 'TRUTH_FIELDS']


@dataclasses.dataclass(frozen=True)
class PlantConfig:
    """Simulation settings of the plant.

    Attributes
    ----------
    step : float
        Integration and truth-sampling step (s). Events are located inside it.
    backlash_model : str
        'physical' (eqs. 2.3-2.4), 'deadzone' (2.1) or 'deadzone_damped' (2.2).
    road : RoadParams
        Road load parameters.
    event_tolerance : float
        Tolerance on an event function at the located instant (rad or Nm,
        scaled per function).
    """

    step: float = 0.001
    backlash_model: str = 'physical'
    road: RoadParams = RoadParams()
    event_tolerance: float = 1e-10

    def __post_init__(self):
        if not (math.isfinite(self.step) and 1e-6 <= self.step <= 0.1):
            raise ValueError(f"plant: key 'step': must be within [1e-6, 0.1] s, got {self.step!r}")
        try:
            BacklashModel(self.backlash_model)
        except ValueError:
            raise ValueError(f"plant: key 'backlash_model': must be one of "
                             f"{[m.value for m in BacklashModel]}, got {self.backlash_model!r}") from None


class RequestStatus(str):
    """Outcome of a torque request: 'ok', 'saturated' or 'rejected'."""


TRUTH_FIELDS = ('t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 't_m', 't_l', 't_s',
                'theta_b', 'theta_d', 'accel', 'u_delayed')


class TruthSample(NamedTuple):
    """True plant state at one instant (SI units, see PlantTruth.msg)."""

    t: float
    theta_m: float
    omega_m: float
    theta_l: float
    omega_l: float
    t_m: float
    t_l: float
    t_s: float
    theta_b: float
    theta_d: float
    accel: float
    u_delayed: float


class Segment(NamedTuple):
    """A piece of trajectory without events, for the sensors.

    Start time (ns), duration (s), and the exact state at both ends as lists
    (angles in rad, speeds in rad/s).
    """

    t0_ns: int
    dt: float
    x0: list
    x1: list


def steady_state(vehicle: Vehicle, road: RoadLoad, v0: float, a0: float,
                 model: BacklashModel | str = BacklashModel.PHYSICAL) -> tuple[np.ndarray, float]:
    """State of steady acceleration ``a0`` (m/s^2) at speed ``v0`` (m/s).

    Both inertias accelerate alike (no shuffle), the shaft is in contact on the
    side of the shaft torque, and the engine delivers what that needs.

    Returns
    -------
    x0 : ndarray
        Plant state [theta_m, omega_m, theta_l, omega_l, T_m, theta_b].
    u0 : float
        Torque request that holds it (Nm).
    """
    v = vehicle
    omega_l = v0 / v.r_wheel
    dw = a0 / v.r_wheel
    t_l = road.torque(omega_l)
    t_s = v.J_l * dw + v.b_l * omega_l + t_l
    t_m = v.J_m * v.i * dw + v.b_m * v.i * omega_l + t_s / v.i
    if v.alpha == 0 or model == BacklashModel.PHYSICAL or t_s != 0:
        theta_b = math.copysign(v.alpha, t_s) if t_s != 0 else -v.alpha
    else:
        theta_b = 0.0
    k = v.k
    # T_s = k (theta_d - theta_b) + c omega_d with omega_d = 0
    theta_d = theta_b + t_s / k
    x0 = np.array([v.i * theta_d, v.i * omega_l, 0.0, omega_l, t_m, theta_b])
    return x0, t_m


class Plant:
    """Two-inertia powertrain with backlash, engine lag/delay and road load.

    Parameters
    ----------
    vehicle : Vehicle
        Vehicle parameters.
    config : PlantConfig
        Simulation settings.
    x0 : array_like, optional
        Initial state [theta_m, omega_m, theta_l, omega_l, T_m, theta_b];
        default: steady state at 5 m/s, -0.5 m/s^2 (engine braking).
    u0 : float, optional
        Torque request before t = 0 (fills the delay line); default the
        request that holds x0.
    seed : int
        Seed of the road-load random walk.
    segment_callback : callable, optional
        Called with each :class:`Segment` (for the pulse sensors).
    """

    def __init__(self, vehicle: Vehicle, config: PlantConfig = PlantConfig(),
                 x0=None, u0: Optional[float] = None, seed: int = 0,
                 segment_callback: Optional[Callable[[Segment], None]] = None):
        self.vehicle = vehicle
        self.config = config
        self.model = BacklashModel(config.backlash_model)
        self.road = RoadLoad(config.road, vehicle.r_wheel, vehicle.J_l, seed=seed)
        if x0 is None:
            x0, u_hold = steady_state(vehicle, self.road, 5.0, -0.5, self.model)
            if u0 is None:
                u0 = u_hold
        self.x = np.array(x0, dtype=float).reshape(-1)
        if self.x.shape != (N_STATE,) or not np.all(np.isfinite(self.x)):
            raise ValueError(f'plant: initial state must be {N_STATE} finite numbers, got {x0!r}')
        if u0 is None:
            u0 = float(self.x[4])
        self.t_ns = 0
        self.step_ns = int(round(config.step * NS))
        self.delay_ns = int(round(vehicle.L_e * NS))
        self.u_request = self._bound(u0)[0]
        # (t_active_ns, value): delayed requests, oldest first
        self._delay_line: collections.deque = collections.deque([(-self.delay_ns - 1, self.u_request)])
        self.segment_callback = segment_callback
        v = vehicle
        self._ts_row = shaft_torque_row(v, self.model)
        self._rel_row = release_row(v, self.model)
        self._ts_list = self._ts_row.tolist()
        self.modes = ModeTable(v, self.model, self._rel_row)
        self.mech = self._initial_mech()
        self.engine = EngineMode.FREE
        self.t_l = self.road.torque(self.x[3])
        # Counters, for diagnostics and tests.
        self.mode_changes = 0
        self.events: list[tuple[float, str]] = []
        self.requests_saturated = 0
        self.requests_rejected = 0

    # ------------------------------------------------------------------ inputs
    def _bound(self, u: float) -> tuple[float, bool]:
        lo, hi = self.vehicle.u_min, self.vehicle.T_m_max
        if u < lo:
            return lo, True
        if u > hi:
            return hi, True
        return u, False

    def request_torque(self, u: float) -> RequestStatus:
        """Set the torque request u (Nm) from the current time on.

        A non-finite request is ignored (the last valid value is held); a
        request outside [u_min, T_m_max] is saturated.

        Returns
        -------
        RequestStatus
            'ok', 'saturated' or 'rejected'.
        """
        try:
            u = float(u)
        except (TypeError, ValueError):
            self.requests_rejected += 1
            return RequestStatus('rejected')
        if not math.isfinite(u):
            self.requests_rejected += 1
            return RequestStatus('rejected')
        u, saturated = self._bound(u)
        self.requests_saturated += saturated
        if u != self.u_request:
            self.u_request = u
            self._delay_line.append((self.t_ns + self.delay_ns, u))
        return RequestStatus('saturated' if saturated else 'ok')

    def _delayed_at(self, t_ns: int) -> float:
        line = self._delay_line
        while len(line) > 1 and line[1][0] <= t_ns:
            line.popleft()
        return line[0][1]

    # ------------------------------------------------------------------ modes
    def _initial_mech(self) -> Mech:
        tb = self.x[5]
        a = self.vehicle.alpha
        r = float(self._rel_row @ self.x)
        if tb >= a and r >= 0:
            self.x[5] = a
            return Mech.CONTACT_POS
        if tb <= -a and r <= 0:
            self.x[5] = -a
            return Mech.CONTACT_NEG
        self.x[5] = min(max(tb, -a), a)
        if self.model != BacklashModel.PHYSICAL:
            # dead-zone models: in the gap theta_b tracks theta_d
            self.x[5] = min(max(self.x[0] / self.vehicle.i - self.x[2], -a), a)
        return Mech.GAP

    def _engine_mode(self, ud: float) -> EngineMode:
        v = self.vehicle
        tm = self.x[4]
        if tm >= v.T_m_max and ud >= v.T_m_max:
            self.x[4] = v.T_m_max
            return EngineMode.SAT_HIGH
        if tm <= v.T_m_min and ud <= v.T_m_min:
            self.x[4] = v.T_m_min
            return EngineMode.SAT_LOW
        return EngineMode.FREE

    # ------------------------------------------------------------------ stepping
    @property
    def t(self) -> float:
        """Plant time (s)."""
        return self.t_ns * 1e-9

    def step(self) -> TruthSample:
        """Advance one step (``config.step``) and return the truth at its end."""
        t_end = self.t_ns + self.step_ns
        self.t_l = self.road.torque(self.x[3])
        # split at the instants where the delayed request changes
        while self.t_ns < t_end:
            nxt = t_end
            if len(self._delay_line) > 1 and self._delay_line[1][0] < t_end:
                nxt = max(self._delay_line[1][0], self.t_ns + 1)
            self._advance(nxt - self.t_ns)
        self.road.advance(self.config.step)
        return self.truth()

    def _advance(self, dt_ns: int) -> None:
        """Propagate dt_ns with constant delayed request, handling events."""
        ud = self._delayed_at(self.t_ns)
        w = np.array([ud, self.t_l])
        remaining = dt_ns
        modes = self.modes
        guard = 0
        while remaining > 0:
            guard += 1
            if guard > 50:
                raise RuntimeError(f'plant: more than 50 events in one step at t={self.t:.6f} s '
                                   '(mode chatter); check the parameters')
            self.engine = self._engine_mode(ud)
            mech, eng = self.mech, self.engine
            dt = remaining * 1e-9
            x0 = self.x
            # fast path: no event function near or beyond its boundary
            r, n, far = modes.stacked(mech, eng, remaining)
            x0l = x0.tolist()
            y = (r @ np.array(x0l + [ud, self.t_l, 1.0])).tolist()
            if all(g <= 0.0 for g in y[N_STATE:N_STATE + n]) and \
                    all(g < f for g, f in zip(y[N_STATE + n:], far)):
                x1l = y[:N_STATE]
                if self.segment_callback is not None:
                    self.segment_callback(Segment(self.t_ns, dt, x0l, x1l))
                self.x = np.array(x1l)
                self.t_ns += remaining
                return
            phi, gam = modes.propagator(mech, eng, remaining)
            x1 = phi @ x0 + gam @ w
            hit = modes.first_event(mech, eng, w, x0, x1, dt)
            if hit is None:
                self._emit(self.t_ns, dt, x0, x1)
                self.x = x1
                self.t_ns += remaining
                return
            s_ns, x_ev, ev = hit
            self._emit(self.t_ns, s_ns * 1e-9, x0, x_ev)
            self.x = x_ev
            self.t_ns += s_ns
            remaining -= s_ns
            self._switch(ev)

    def _emit(self, t0_ns: int, dt: float, x0: np.ndarray, x1: np.ndarray) -> None:
        if self.segment_callback is not None and dt > 0:
            self.segment_callback(Segment(t0_ns, dt, x0.tolist(), x1.tolist()))

    def _switch(self, ev: Event) -> None:
        v = self.vehicle
        prev = self.mech
        t = self.t
        if ev.kind == 'release':
            self.mech = Mech.GAP
        elif ev.kind == 'contact+':
            self.mech = Mech.CONTACT_POS
            self.x[5] = v.alpha
        elif ev.kind == 'contact-':
            self.mech = Mech.CONTACT_NEG
            self.x[5] = -v.alpha
        elif ev.kind == 'sat+':
            self.x[4] = v.T_m_max
            self.engine = EngineMode.SAT_HIGH
        elif ev.kind == 'sat-':
            self.x[4] = v.T_m_min
            self.engine = EngineMode.SAT_LOW
        if self.mech != prev:
            self.mode_changes += 1
        self.events.append((t, ev.kind))

    # ------------------------------------------------------------------ outputs
    def shaft_torque(self) -> float:
        """Shaft torque T_s (Nm) now."""
        if self.mech == Mech.GAP:
            return 0.0
        return float(self._ts_row @ self.x)

    def truth(self) -> TruthSample:
        """True state now."""
        v = self.vehicle
        x = self.x.tolist()
        if self.mech == Mech.GAP:
            ts = 0.0
        else:
            s = self._ts_list
            ts = s[0] * x[0] + s[1] * x[1] + s[2] * x[2] + s[3] * x[3] + s[5] * x[5]
        dwl = (ts - v.b_l * x[3] - self.t_l) / v.J_l
        return TruthSample(self.t_ns * 1e-9, x[0], x[1], x[2], x[3], x[4], self.t_l, ts, x[5],
                           x[0] / v.i - x[2], v.r_wheel * dwl, self._delayed_at(self.t_ns))
