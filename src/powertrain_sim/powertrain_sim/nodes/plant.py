"""``plant`` node: the simulated powertrain with its sensors.

Publishes (relative names, QoS in :mod:`.common`):

- ``powertrain/engine/pulses``, ``powertrain/wheel/pulses``
  (backlash_msgs/PulseEvents): edges batched per ``pulse_batch_period``;
  a batch with no edge is published too, so a consumer knows that no edge
  happened up to its stamp.
- ``powertrain/engine/torque`` (backlash_msgs/EngineTorque): the ECS sample
  at every control-period boundary; its ``counter`` ticks the loop.
- ``sim/truth`` (backlash_msgs/PlantTruth): every truth sample of a period.
- ``/clock`` (rosgraph_msgs/Clock) at every pulse batch, and ``/diagnostics``.

Subscribes ``powertrain/torque_request`` (backlash_msgs/TorqueRequest).

Modes (parameter ``mode``):

- ``lockstep``: after publishing the ECS sample with counter k, the plant
  waits until a request with ``counter == k`` arrives (or ``lockstep_timeout``
  wall seconds pass: the last request is held and the timeout counted), then
  simulates period k. Runs as fast as the slowest node; runs across
  processes are reproducible.
- ``realtime``: a wall-clock timer advances one period every
  ``control_period / realtime_factor`` seconds with the latest request.

Bad input: a non-finite request is ignored (the last valid one is held) and
counted; a request outside [u_min, T_m_max] is saturated and counted;
requests answering another counter are counted as late/unexpected.
"""
from __future__ import annotations

import math
import time

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import EngineTorque, PlantTruth, PulseEvents, TorqueRequest  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402

from ..plant import NS, PlantConfig  # noqa: E402
from backlash_common.road import RoadParams  # noqa: E402
from ..sensors import EcsConfig, ToothWheelConfig  # noqa: E402
from ..simulate import Simulator  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402
from backlash_common.ros import (CLOCK_QOS, COMMAND_QOS, DIAG_QOS, SENSOR_QOS, declare, diag_array,  # noqa: E402
                     diag_status, ns_to_time, run_node)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

_POS = (lambda v: v > 0, 'must be > 0')
_NONNEG = (lambda v: v >= 0, 'must be >= 0')


class PlantNode(Node):
    """Simulated powertrain node (see the module docstring)."""

    def __init__(self):
        super().__init__('plant')
        d = lambda *a, **k: declare(self, *a, **k)  # noqa: E731
        vehicle_file = d('vehicle_file', '', 'vehicle parameter file (SPEC section 2); empty: reference car')
        self.mode = d('mode', 'lockstep', "'lockstep' (wait for each period's command) or 'realtime'",
                      lambda v: v in ('lockstep', 'realtime'), "must be 'lockstep' or 'realtime'")
        self.rt_factor = d('realtime_factor', 1.0, 'realtime mode: simulated seconds per wall second',
                           *_POS)
        self.timeout = d('lockstep_timeout', 2.0,
                         'lockstep: wall seconds to wait for a command before holding the last one', *_POS)
        self.start_timeout = d('start_timeout', 30.0,
                               'wall seconds to wait for the subscribers and the controller at start', *_POS)
        self.wait_topics = d('wait_topics', ['powertrain/engine/torque'],
                             "topics that must have subscribers before the simulation starts; "
                             "'topic:N' asks for N of them")
        self.start_delay = d('start_delay', 0.5, 'wall s between all subscribers seen and the start '
                             '(lets the other nodes finish matching each other)', *_NONNEG)
        self.duration = d('duration', 0.0, 'simulated seconds to run, then exit; 0 runs forever', *_NONNEG)
        step = d('step', 0.001, 'integration and truth sampling step (s)', *_POS)
        period = d('control_period', 0.01, 'ECS sample and control period (s), a multiple of step', *_POS)
        self.batch = d('pulse_batch_period', 0.001,
                       'pulse batch period (s), a multiple of step dividing control_period', *_POS)
        model = d('backlash_model', 'physical', "'physical' (eqs. 2.3-2.4), 'deadzone' (2.1) or "
                  "'deadzone_damped' (2.2)")
        true_alpha = d('true_alpha', -1.0, 'true half backlash gap (rad); < 0: the vehicle file\'s')
        v0 = d('initial_speed', 5.0, 'initial vehicle speed (m/s)')
        a0 = d('initial_accel', -0.5, 'initial steady acceleration (m/s^2)')
        e_err = d('engine_tooth_error', 0.0, 'std of the per-tooth position error, engine wheel (rad)',
                  *_NONNEG)
        w_err = d('wheel_tooth_error', 0.0, 'std of the per-tooth position error, ABS wheel (rad)',
                  *_NONNEG)
        jitter = d('edge_jitter', 0.0, 'std of the edge time jitter (s)', *_NONNEG)
        seed = d('seed', 0, 'seed of the sensor errors, ECS noise and road random walk')
        gain = d('ecs_torque_gain', 1.0, 'gain error of the ECS calculated torque (-)')
        offset = d('ecs_torque_offset', 0.0, 'offset of the ECS calculated torque (Nm)')
        noise = d('ecs_torque_noise', 0.0, 'noise std of the ECS calculated torque (Nm)', *_NONNEG)
        road = RoadParams(
            mass=d('road_mass', 0.0, 'vehicle mass for the road load (kg); 0: J_l / r_wheel^2', *_NONNEG),
            c_rr=d('road_c_rr', 0.010, 'rolling resistance coefficient (-)', *_NONNEG),
            cd_a=d('road_cd_a', 0.65, 'drag coefficient times frontal area (m^2)', *_NONNEG),
            grade=d('road_grade', 0.0, 'road grade (rad, uphill positive)'),
            random_walk_intensity=d('road_random_walk', 0.0,
                                    'intensity of the random-walk road torque (Nm^2/s)', *_NONNEG))
        self.publish_clock = d('publish_clock', True, 'publish /clock (simulated time)')
        self.exit_linger = d('exit_linger', 1.0, 'wall s to keep running after the duration so that '
                             'reliable messages in flight are delivered before the process exits',
                             *_NONNEG)
        self.diag_period = d('diagnostics_period', 1.0, 'wall seconds between /diagnostics messages', *_POS)

        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        if true_alpha >= 0:
            vehicle = vehicle.replace(alpha=true_alpha)
        self.vehicle = vehicle
        step_ns = int(round(step * NS))
        period_ns = int(round(period * NS))
        batch_ns = int(round(self.batch * NS))
        if period_ns % step_ns or batch_ns % step_ns or period_ns % batch_ns:
            raise ValueError("parameters 'control_period', 'pulse_batch_period' and 'step': the period "
                             'must be a multiple of the batch, and the batch of the step')
        self.sim = Simulator(
            vehicle, PlantConfig(step=step, backlash_model=model, road=road),
            engine_sensor=ToothWheelConfig(e_err, jitter, seed * 7 + 1),
            wheel_sensor=ToothWheelConfig(w_err, jitter, seed * 7 + 2),
            ecs=EcsConfig(period=period, torque_gain=gain, torque_offset=offset,
                          torque_noise_std=noise, seed=seed * 7 + 3),
            v0=v0, a0=a0, seed=seed * 7 + 4, record=False)
        self.steps_per_batch = batch_ns // step_ns

        self.pub_engine = self.create_publisher(PulseEvents, 'powertrain/engine/pulses', SENSOR_QOS)
        self.pub_wheel = self.create_publisher(PulseEvents, 'powertrain/wheel/pulses', SENSOR_QOS)
        self.pub_ecs = self.create_publisher(EngineTorque, 'powertrain/engine/torque', SENSOR_QOS)
        self.pub_truth = self.create_publisher(PlantTruth, 'sim/truth', SENSOR_QOS)
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.sub = self.create_subscription(TorqueRequest, 'powertrain/torque_request',
                                            self._on_request, COMMAND_QOS)
        self.done = Future()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        # counters for /diagnostics
        self.periods = 0
        self.timeouts = 0
        self.late = 0
        self.rejected = 0
        self.saturated = 0
        self.awaiting = None  # ECS counter whose command we wait for
        self.pending_u = None  # latest valid request
        self.wall_start = None
        self.wait_since = None
        self.started = False
        self.finished = False
        self.ready_since = None
        self.created = time.monotonic()
        self.timer = self.create_timer(0.002 if self.mode == 'lockstep' else period / self.rt_factor,
                                       self._on_timer, clock=self.steady)
        self.diag_timer = self.create_timer(self.diag_period, self._publish_diag, clock=self.steady)
        self.get_logger().info(
            f'plant ready: {vehicle.name or "vehicle"} alpha={vehicle.alpha} rad, mode={self.mode}, '
            f'period={period} s, duration={self.duration or "inf"} s')

    # ----------------------------------------------------------------- start
    def _ready(self) -> bool:
        for entry in self.wait_topics:
            topic, _, n = entry.partition(':')
            if self.count_subscribers(topic) < (int(n) if n.isdigit() else 1):
                self.ready_since = None
                return False
        if self.mode == 'lockstep' and self.count_publishers('powertrain/torque_request') < 1:
            self.ready_since = None
            return False
        if self.ready_since is None:
            self.ready_since = time.monotonic()
        return time.monotonic() - self.ready_since >= self.start_delay

    def _start(self) -> None:
        self.started = True
        self.wall_start = time.monotonic()
        self.get_logger().info('starting the simulation')
        self._publish_ecs()

    # ----------------------------------------------------------------- loop
    def _on_request(self, msg: TorqueRequest) -> None:
        if self.finished:
            return
        if self.mode == 'lockstep' and self.awaiting is not None and msg.counter != self.awaiting:
            self.late += 1
            return
        if not math.isfinite(msg.torque):
            self.rejected += 1
            if self.mode == 'lockstep':
                self._advance(None)
            return
        self.pending_u = msg.torque
        if self.mode == 'lockstep' and self.awaiting is not None:
            self._advance(msg.torque)

    def _on_timer(self) -> None:
        if self.done.done() or self.finished:
            return
        if not self.started:
            if self._ready():
                self._start()
            elif time.monotonic() - self.created > self.start_timeout:
                self.get_logger().error(
                    f'no subscriber on {self.wait_topics} or no controller on powertrain/torque_request '
                    f'after {self.start_timeout} s; starting anyway')
                self._start()
            return
        if self.mode == 'realtime':
            self._advance(self.pending_u)
        elif self.wait_since is not None and time.monotonic() - self.wait_since > self.timeout:
            self.timeouts += 1
            self.get_logger().warn(f'no command for ECS counter {self.awaiting} within '
                                   f'{self.timeout} s: holding the last request', throttle_duration_sec=5.0)
            self._advance(None)

    def _advance(self, u) -> None:
        sim = self.sim
        before = sim.plant.requests_saturated
        if u is not None:
            sim.plant.request_torque(u)
        self.saturated += sim.plant.requests_saturated - before
        steps = [sim.step() for _ in range(sim.steps_per_period)]
        self.periods += 1
        self._publish_period(steps)
        if self.duration > 0 and sim.t >= self.duration - 1e-12:
            self._publish_diag()
            self.get_logger().info(f'reached duration {self.duration} s: stopping')
            self.awaiting = None
            self.finished = True
            if self.exit_linger > 0:
                self._linger = self.create_timer(self.exit_linger, self._finish, clock=self.steady)
            else:
                self._finish()
            return
        self._publish_ecs()

    def _finish(self) -> None:
        if not self.done.done():
            self.done.set_result(0)

    def _publish_ecs(self) -> None:
        s = self.sim.sample_ecs()
        msg = EngineTorque(counter=s.counter, torque_request=float(s.torque_request),
                           engine_torque=float(s.engine_torque), engine_speed=float(s.engine_speed))
        msg.header.stamp = ns_to_time(self.sim.plant.t_ns)
        msg.header.frame_id = 'ecs'
        self.awaiting = s.counter
        self.wait_since = time.monotonic()
        self.pub_ecs.publish(msg)

    def _publish_period(self, steps) -> None:
        v = self.vehicle
        k = self.steps_per_batch
        for start in range(0, len(steps), k):
            chunk = steps[start:start + k]
            t_ns = int(round(chunk[-1][0].t * NS))
            stamp = ns_to_time(t_ns)
            for pub, sensor, idx, name in ((self.pub_engine, self.sim.engine, 1, 'engine'),
                                           (self.pub_wheel, self.sim.wheel, 2, 'wheel')):
                msg = PulseEvents(edge_count=sensor.edge_count & 0xFFFFFFFF, teeth=sensor.teeth,
                                  missing_teeth=sensor.missing, timer_resolution=sensor.timer_resolution)
                msg.header.stamp = stamp
                msg.header.frame_id = name
                edges = []
                for item in chunk:
                    edges.extend(item[idx])
                # edge_count must be the count at the end of this batch
                later = sum(len(item[idx]) for item in steps[start + k:])
                msg.edge_count = (sensor.edge_count - later) & 0xFFFFFFFF
                msg.edge_stamps_ns = edges
                pub.publish(msg)
            if self.publish_clock:
                self.pub_clock.publish(ClockMsg(clock=stamp))
        truth = PlantTruth(alpha=float(v.alpha))
        truth.header.stamp = ns_to_time(int(round(steps[-1][0].t * NS)))
        cols = list(zip(*[s[0] for s in steps]))
        (truth.t, truth.theta_m, truth.omega_m, truth.theta_l, truth.omega_l, truth.t_m, truth.t_l,
         truth.t_s, truth.theta_b, truth.theta_d, truth.accel, truth.u_delayed) = [list(c) for c in cols]
        self.pub_truth.publish(truth)

    def _publish_diag(self) -> None:
        sim = self.sim
        wall = time.monotonic() - self.wall_start if self.wall_start else 0.0
        values = {
            'sim_time': sim.t, 'periods': self.periods, 'mode': self.mode,
            'realtime_factor': sim.t / wall if wall > 0 else 0.0,
            'lockstep_timeouts': self.timeouts, 'late_requests': self.late,
            'requests_rejected_nonfinite': self.rejected, 'requests_saturated': self.saturated,
            'torque_request': sim.plant.u_request, 'engine_edges': sim.engine.edge_count,
            'wheel_edges': sim.wheel.edge_count, 'started': self.started,
        }
        bad = self.timeouts or self.rejected or self.saturated
        level = 1 if bad else 0
        message = 'ok' if not bad else 'inputs held, rejected or saturated (see values)'
        self.pub_diag.publish(diag_array(ns_to_time(sim.plant.t_ns),
                                         [diag_status(self.get_fully_qualified_name(), values, level,
                                                      message, 'powertrain_sim')]))


def main(args=None):
    """Console script ``plant``."""
    raise SystemExit(run_node(PlantNode, args))


if __name__ == '__main__':
    main()
