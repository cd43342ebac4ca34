"""Offline simulation loop: plant, pulse sensors, ECS and a controller.

The same loop runs the ``plant`` node (one control period per lockstep
tick), the data-set generator, the demo and the benchmarks. At every
control-period boundary t_k the ECS is sampled, then the controller is asked
for u_k, which applies over [t_k, t_k+1) (the engine delay L_e comes on top,
in the plant). The recorded ECS log holds u_k with the sample at t_k: the
control signal in force from that instant (SPEC section 3). (The plant
node's EngineTorque message goes out before u_k exists, so its
torque_request is the previous command; the estimator nodes take u from
powertrain/torque_request.)
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Optional

import numpy as np

from .plant import NS, Plant, PlantConfig, TRUTH_FIELDS, steady_state
from backlash_common.road import RoadLoad
from .sensors import Ecs, EcsConfig, EcsSample, ToothWheelConfig, abs_wheel, engine_wheel
from backlash_common.vehicle import Vehicle

__all__ = ['Simulator', 'SimRecord', 'simulate']

#: controller(t, ecs_sample) -> torque request (Nm)
Controller = Callable[[float, EcsSample], float]


@dataclasses.dataclass
class SimRecord:
    """Everything a simulation produced.

    Attributes
    ----------
    truth : dict of ndarray
        Truth at every plant step, keys :data:`TRUTH_FIELDS` plus 'alpha'.
    engine_edges_ns, wheel_edges_ns : ndarray of int64
        Edge stamps of the two sensors (ns).
    ecs : dict of ndarray
        ECS samples: 't', 'counter', 'torque_request', 'engine_torque',
        'engine_speed'.
    events : list of (float, str)
        Plant mode events (time s, kind).
    """

    truth: dict
    engine_edges_ns: np.ndarray
    wheel_edges_ns: np.ndarray
    ecs: dict
    events: list


class Simulator:
    """Plant with its sensors, advanced one control period at a time.

    Parameters
    ----------
    vehicle : Vehicle
        The true vehicle.
    plant_config : PlantConfig
        Plant settings (step, backlash model, road).
    engine_sensor, wheel_sensor : ToothWheelConfig
        Sensor imperfections.
    ecs : EcsConfig
        ECS signal settings (its period is the control period).
    v0, a0 : float
        Initial steady state: speed (m/s) and acceleration (m/s^2).
    seed : int
        Seed of the road-load random walk.
    record : bool
        Keep the truth and edges in memory (off for long node runs).
    """

    def __init__(self, vehicle: Vehicle, plant_config: PlantConfig = PlantConfig(),
                 engine_sensor: ToothWheelConfig = ToothWheelConfig(),
                 wheel_sensor: ToothWheelConfig = ToothWheelConfig(),
                 ecs: EcsConfig = EcsConfig(), v0: float = 5.0, a0: float = -0.5,
                 seed: int = 0, record: bool = True):
        self.vehicle = vehicle
        road = RoadLoad(plant_config.road, vehicle.r_wheel, vehicle.J_l)
        x0, u0 = steady_state(vehicle, road, v0, a0, plant_config.backlash_model)
        self.engine = engine_wheel(vehicle, engine_sensor)
        self.wheel = abs_wheel(vehicle, wheel_sensor)
        self.plant = Plant(vehicle, plant_config, x0=x0, u0=u0, seed=seed,
                           segment_callback=self._on_segment)
        self.ecs = Ecs(ecs)
        period_ns = int(round(ecs.period * NS))
        if period_ns % self.plant.step_ns:
            raise ValueError(f'ecs period {ecs.period} s must be a multiple of the plant step '
                             f'{plant_config.step} s')
        self.steps_per_period = period_ns // self.plant.step_ns
        self.record = record
        self._truth: list = []
        self._engine_edges: list = []
        self._wheel_edges: list = []
        self._ecs: list = []
        self.last_ecs: Optional[EcsSample] = None
        self._ecs_prev: Optional[tuple] = None

    def _on_segment(self, seg) -> None:
        self.engine.on_segment(seg)
        self.wheel.on_segment(seg)

    @property
    def t(self) -> float:
        """Plant time (s)."""
        return self.plant.t

    def sample_ecs(self) -> EcsSample:
        """Take the ECS sample at the current control-period boundary."""
        p = self.plant
        theta_m, t = float(p.x[0]), p.t
        if self._ecs_prev is not None and t > self._ecs_prev[0]:
            speed = (theta_m - self._ecs_prev[1]) / (t - self._ecs_prev[0])  # mean over the period
        else:
            speed = float(p.x[1])
        self._ecs_prev = (t, theta_m)
        s = self.ecs.sample(t, p.u_request, float(p.x[4]), speed)
        self.last_ecs = s
        if self.record:
            self._ecs.append((s.t, s.counter, s.torque_request, s.engine_torque, s.engine_speed))
        return s

    def step(self):
        """Advance one plant step; returns (truth, engine stamps, wheel stamps)."""
        truth = self.plant.step()
        e = self.engine.drain()
        w = self.wheel.drain()
        if self.record:
            self._truth.append(truth)
            self._engine_edges.extend(e)
            self._wheel_edges.extend(w)
        return truth, e, w

    def run_period(self, u: float):
        """Apply request u and advance one control period.

        Returns the list of per-step (truth, engine stamps, wheel stamps) and
        the request status.
        """
        status = self.plant.request_torque(u)
        if self.record and self._ecs and self.last_ecs is not None:
            # the log's torque_request is the control signal from the sample on
            # (SPEC section 3): the command this period applies
            t, c, _, tq, sp = self._ecs[-1]
            self._ecs[-1] = (t, c, self.plant.u_request, tq, sp)
        return [self.step() for _ in range(self.steps_per_period)], status

    def take(self) -> SimRecord:
        """The data recorded since the last :meth:`take` (or the start), then dropped: a long drive in
        chunks of bounded memory. Call it between control periods (after :meth:`run_period`), where
        the last ECS row already holds the request in force."""
        rec = self.result()
        self._truth, self._engine_edges, self._wheel_edges, self._ecs = [], [], [], []
        return rec

    def result(self) -> SimRecord:
        """The recorded data so far."""
        truth = np.array(self._truth, dtype=float).reshape(-1, len(TRUTH_FIELDS))
        td = {name: truth[:, k].copy() for k, name in enumerate(TRUTH_FIELDS)}
        td['alpha'] = np.full(len(truth), self.vehicle.alpha)
        ecs = np.array(self._ecs, dtype=float).reshape(-1, 5)
        ed = {name: ecs[:, k].copy() for k, name in
              enumerate(('t', 'counter', 'torque_request', 'engine_torque', 'engine_speed'))}
        return SimRecord(td, np.array(self._engine_edges, dtype=np.int64),
                         np.array(self._wheel_edges, dtype=np.int64), ed, list(self.plant.events))


def simulate(vehicle: Vehicle, controller: Controller, seconds: float,
             progress: Optional[Callable[[float], None]] = None,
             sink: Optional[Callable[[SimRecord], None]] = None, chunk_seconds: float = 10.0,
             **kwargs) -> SimRecord:
    """Run a closed or open loop for ``seconds`` and return the record.

    Parameters
    ----------
    vehicle : Vehicle
        True vehicle.
    controller : callable
        ``controller(t, ecs_sample) -> u`` (Nm), called at each ECS sample.
    seconds : float
        Simulated time (s).
    progress : callable, optional
        Called with the simulated time about once per simulated second.
    sink : callable, optional
        ``sink(record)`` every ``chunk_seconds`` of simulated time and at the end, with what was
        recorded since the previous call (:meth:`Simulator.take`), which is then dropped: memory
        independent of the drive's length. The returned record then holds only the plant's events.
    chunk_seconds : float
        Simulated seconds per chunk given to ``sink`` (s, > 0).
    **kwargs
        Passed to :class:`Simulator`.
    """
    if not (math.isfinite(seconds) and seconds > 0):
        raise ValueError(f'seconds must be > 0, got {seconds!r}')
    if not (math.isfinite(chunk_seconds) and chunk_seconds > 0):
        raise ValueError(f'chunk_seconds must be > 0, got {chunk_seconds!r}')
    sim = Simulator(vehicle, **kwargs)
    period = sim.steps_per_period * sim.plant.step_ns
    n = int(math.ceil(seconds * NS / period - 1e-9))
    next_report = 1.0
    chunk_ns = round(chunk_seconds * NS)
    next_chunk = chunk_ns
    for _ in range(n):
        s = sim.sample_ecs()
        sim.run_period(controller(sim.t, s))
        if progress is not None and sim.t >= next_report:
            progress(sim.t)
            next_report += 1.0
        if sink is not None and sim.plant.t_ns >= next_chunk:
            sink(sim.take())
            next_chunk += chunk_ns
    if sink is None:
        return sim.result()
    sink(sim.take())
    return sim.take()
