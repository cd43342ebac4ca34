"""``plant`` node: the simulated powertrain with its sensors.

Publishes (relative names, QoS in :mod:`backlash_common.ros`):

- ``powertrain/engine/pulses``, ``powertrain/wheel/pulses``
  (backlash_msgs/PulseEvents): edges batched per ``pulse_batch_period``
  (10 ms); a batch with no edge is published too, so a consumer knows that
  no edge happened up to its stamp. ``wheel_stamp_offset``,
  ``pulse_stamp_jitter`` and ``pulse_drop_rate`` make the two streams look
  like two sensor ECUs' (:mod:`powertrain_sim.streams`).
- ``powertrain/engine/torque`` (backlash_msgs/EngineTorque): the ECS sample
  at every control-period boundary; its ``counter`` ticks the loop.
- ``sim/truth`` (backlash_msgs/PlantTruth): every truth sample of a period.
- ``/clock`` (rosgraph_msgs/Clock) once per period (``publish_clock``), and
  ``/diagnostics``.

Subscribes ``powertrain/torque_request`` (backlash_msgs/TorqueRequest).

Modes (parameter ``mode``):

- ``lockstep``: after publishing the ECS sample with counter k, the plant
  waits until a valid request with ``counter == k`` arrives (or
  ``lockstep_timeout`` wall seconds pass: the last request is held and the
  timeout counted), then simulates period k. Runs as fast as the slowest
  node; runs across processes are reproducible. Stamps are simulated time.
- ``realtime``: the wall clock paces the simulation: at wall time
  ``start + t_k`` the plant simulates the period ending at t_k (catching up
  if its timer fired late) and publishes its pulses and the ECS sample k.
  Period k applies the request answering sample k if it has arrived by then
  (else the last one is held, counted as late). With ``stamps: wall`` (the
  default in real time at factor 1) every stamp is ``epoch + t`` on the
  system clock, so nodes without ``use_sim_time`` check the stamps against
  their own clock, as they would on the car.

Actuation timing. Either way period k applies the request answering sample k
from t_k on: no delay in simulated time. A real ECS (and the CAN plant) applies
a request from its next ECS period on; ``request_delay_periods: 1`` does the same
here (the answer to sample k acts from t_{k+1}; the ECS samples' ``torque_request``
keep the request of the period before), with ``ecs_request_topic`` publishing the
request in force from each sample on (backlash_msgs/TorqueRequest, the ECS counter, the sample's
stamp) for estimators whose delay model needs the applied request, as the CAN
bridge's ``echo_ecs_request`` does. ``sim_closed_loop_ecs_hold.yaml`` is that
loop (the HIL's like-for-like reference).

Bad input: a non-finite request is ignored and counted (in lockstep the
plant keeps waiting for a valid reply of the period); a request outside
[u_min, T_m_max] is saturated and counted; requests answering another
counter are counted as late. ``/diagnostics`` is WARN while any of those,
or lockstep timeouts, have happened, and names them; in real time it also
reports the lag of the simulation behind the wall clock and the latency
from each ECS sample to its reply (p50, p99, max).
"""
from __future__ import annotations

import math
import time
from collections import deque

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import EngineTorque, PlantTruth, PulseEvents, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.task import Future  # noqa: E402
from rosgraph_msgs.msg import Clock as ClockMsg  # noqa: E402

from backlash_common.ros_wire import WireIO  # noqa: E402
from backlash_common.wire import set_header  # noqa: E402
from backlash_common.ros import (GC_WATCH, CLOCK_QOS, COMMAND_QOS, DIAG_QOS, NON_NEGATIVE, POSITIVE,  # noqa: E402
                                 SENSOR_QOS, declare, diag_array, diag_status, ns_to_time, run_node)
from backlash_common.timing import Budget, Stats, TimingLog  # noqa: E402

from .plant_io import ReplyTimes, pulse_message, truth_message  # noqa: E402
from .plant_setup import declare_simulation  # noqa: E402

#: most periods one realtime timer callback simulates to catch up with the wall clock
MAX_CATCH_UP = 20


class PlantNode(Node):
    """Simulated powertrain node (see the module docstring)."""

    def __init__(self, **node_kwargs):
        super().__init__('plant', **node_kwargs)
        d = lambda *a, **k: declare(self, *a, **k)  # noqa: E731
        self.mode = d('mode', 'lockstep', "'lockstep' (wait for each period's command) or 'realtime'",
                      lambda v: v in ('lockstep', 'realtime'), "must be 'lockstep' or 'realtime'", read_only=True)
        self.rt_factor = d('realtime_factor', 1.0, 'realtime mode: simulated seconds per wall second',
                           *POSITIVE, lo=0.0, hi=1000.0, read_only=True)
        stamps = d('stamps', 'auto', "'sim' (simulated time), 'wall' (system clock: epoch + t; real time "
                   "at factor 1 only) or 'auto' (wall in real time at factor 1, else sim)",
                   lambda v: v in ('auto', 'sim', 'wall'), "must be 'auto', 'sim' or 'wall'", read_only=True)
        self.timeout = d('lockstep_timeout', 2.0,
                         'lockstep: wall seconds to wait for a command before holding the last one', *POSITIVE,
                         lo=0.0, hi=3600.0)
        self.start_timeout = d('start_timeout', 30.0,
                               'wall seconds to wait for the subscribers and the controller at start', *POSITIVE,
                               lo=0.0, hi=3600.0)
        self.wait_topics = d('wait_topics', ['powertrain/engine/torque'],
                             "topics that must have subscribers before the simulation starts (the plant's own "
                             "outputs: matched ones); 'topic:N' asks for N of them", read_only=True)
        self.start_delay = d('start_delay', 0.5, 'wall s between all subscribers seen and the start '
                             '(lets the other nodes finish matching each other)', *NON_NEGATIVE, lo=0.0, hi=600.0)
        self.duration = d('duration', 0.0, 'simulated seconds to run, then exit; 0 runs forever', *NON_NEGATIVE,
                          lo=0.0, hi=1e7, read_only=True)
        self.publish_clock = d('publish_clock', True, 'publish /clock (simulated time) once per period',
                               read_only=True)
        self.exit_linger = d('exit_linger', 1.0, 'wall s to keep running after the duration so that '
                             'reliable messages in flight are delivered before the process exits',
                             *NON_NEGATIVE, lo=0.0, hi=600.0)
        self.exit_ack_timeout = d('exit_ack_timeout', 10.0, 'after exit_linger, wall s to wait at most '
                                  'until every reader has acknowledged the reliable messages (a message '
                                  'lost in transport is repaired only while the publisher lives)',
                                  *NON_NEGATIVE, lo=0.0, hi=600.0)
        self._linger = None
        self.diag_period = d('diagnostics_period', 1.0, 'wall seconds between /diagnostics messages', *POSITIVE,
                             lo=0.0, hi=3600.0, read_only=True)
        self.request_delay = d('request_delay_periods', 0, 'control periods between the ECS sample a request '
                               'answers and the period it is applied from (0: from that sample; 1: as an ECS, '
                               'from the next one)', lo=0, hi=10, read_only=True)
        ecs_request_topic = d('ecs_request_topic', '', 'publish the request in force at each ECS sample '
                              '(backlash_msgs/TorqueRequest) on this topic; empty: not', read_only=True)
        timing_dir = d('timing_log', '', 'folder for plant_timing.npz (ECS sample, request and pulse '
                       'batch wall times, for the graph benchmark); empty: none', read_only=True)

        if stamps == 'wall' and (self.mode != 'realtime' or self.rt_factor != 1.0):
            raise ValueError("parameter 'stamps': 'wall' needs mode 'realtime' at realtime_factor 1")
        self.wall_stamps = stamps == 'wall' or (stamps == 'auto' and self.mode == 'realtime'
                                               and self.rt_factor == 1.0)
        setup = declare_simulation(d)
        self.vehicle, self.sim, self.batchers = setup.vehicle, setup.sim, setup.batchers
        self.batch, self.period_ns = setup.batch, setup.period_ns
        period = setup.period
        wire = self.wire = WireIO(self)     # the 100 Hz outputs and the requests as CDR bytes
        self.pub_engine = wire.publisher(PulseEvents, 'powertrain/engine/pulses', SENSOR_QOS)
        self.pub_wheel = wire.publisher(PulseEvents, 'powertrain/wheel/pulses', SENSOR_QOS)
        self.pub_ecs = wire.publisher(EngineTorque, 'powertrain/engine/torque', SENSOR_QOS)
        self.pub_truth = wire.publisher(PlantTruth, 'sim/truth', SENSOR_QOS)
        self.pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.sub = wire.subscribe(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.pub_ecs_request = (self.create_publisher(TorqueRequest, ecs_request_topic, COMMAND_QOS)
                                if ecs_request_topic else None)
        self._held = deque()     # requests waiting for their period (request_delay_periods)
        self.done = Future()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.timing = TimingLog(timing_dir, 'plant')
        self.replies = ReplyTimes(self.timing)
        self.lag = Stats()
        self.budget = Budget('period', 5.0)   # ms to simulate and publish one 10 ms period
        self.counters = {'periods': 0, 'lockstep_timeouts': 0, 'late_requests': 0,
                         'requests_rejected_nonfinite': 0, 'requests_saturated': 0}
        self.awaiting = None   # ECS counter of the period to simulate next
        self.pending = None    # (u, counter) of the latest valid request
        self.truth_seq = 0
        self.epoch_ns = 0      # node-clock time of simulated t = 0
        self.mono0 = None      # monotonic ns at simulated t = 0 (real time pacing)
        self.wait_since = None
        self.started = False
        self.finished = False
        self.ready_since = None
        self.created = time.monotonic()
        self.timer = self.create_timer(0.002 if self.mode == 'lockstep' else period / self.rt_factor,
                                       self._on_timer, clock=self.steady)
        self.diag_timer = self.create_timer(self.diag_period, self._publish_diag, clock=self.steady)
        self.get_logger().info(
            f'plant ready: {self.vehicle.name or "vehicle"} alpha={self.vehicle.alpha} rad, mode={self.mode}, '
            f'period={period} s, batches {self.batch} s, stamps {"wall" if self.wall_stamps else "sim"}, '
            f'duration={self.duration or "inf"} s')

    # ----------------------------------------------------------------- start
    def _ready(self) -> bool:
        own = {p.topic_name.lstrip('/'): p for p in (self.pub_engine, self.pub_wheel, self.pub_ecs, self.pub_truth,
                                                     self.pub_ecs_request) if p is not None}
        for entry in self.wait_topics:
            topic, _, n = entry.partition(':')
            # the plant's own outputs: the writer's count of matched subscriptions (what a message published
            # now reaches); other topics: the subscriptions this node has discovered in the graph
            pub = own.get(topic.lstrip('/'))
            have = pub.get_subscription_count() if pub is not None else self.count_subscribers(topic)
            if have < (int(n) if n.isdigit() else 1):
                self.ready_since = None
                return False
        if self.mode == 'lockstep' and self.sub.get_publisher_count() < 1:
            self.ready_since = None
            return False
        if self.ready_since is None:
            self.ready_since = time.monotonic()
        return time.monotonic() - self.ready_since >= self.start_delay

    def _start(self) -> None:
        self.started = True
        self.mono0 = time.monotonic_ns()
        if self.wall_stamps:
            self.epoch_ns = time.time_ns() // 1_000_000 * 1_000_000   # a whole ms: stamps on a ms grid
        self.get_logger().info('starting the simulation')
        if self.mode == 'realtime':
            # a timer anchored at the start: it fires at every period of the wall clock
            self.destroy_timer(self.timer)
            self.timer = self.create_timer(self.period_ns * 1e-9 / self.rt_factor, self._on_timer,
                                           clock=self.steady)
        self._publish_ecs()

    # ----------------------------------------------------------------- loop
    def _on_request(self, msg: TorqueRequest) -> None:
        if self.finished:
            return
        c = self.counters
        if self.mode == 'lockstep' and self.awaiting is not None and msg.counter != self.awaiting:
            c['late_requests'] += 1
            return
        if not math.isfinite(msg.torque):
            c['requests_rejected_nonfinite'] += 1   # the valid reply of the period may still come
            return
        self.replies.on_reply(msg.counter)
        self.pending = (msg.torque, msg.counter)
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
            wall = (time.monotonic_ns() - self.mono0) * self.rt_factor
            for _ in range(MAX_CATCH_UP):
                if self.finished or self.sim.plant.t_ns + self.period_ns > wall:
                    break
                u = None
                if self.pending is not None:
                    u, counter = self.pending
                    if counter != self.awaiting:
                        self.counters['late_requests'] += 1   # its reply is not here: hold the last
                self._advance(u)
        elif self.wait_since is not None and time.monotonic() - self.wait_since > self.timeout:
            self.counters['lockstep_timeouts'] += 1
            self.get_logger().warn(f'no command for ECS counter {self.awaiting} within '
                                   f'{self.timeout} s: holding the last request', throttle_duration_sec=5.0)
            self._advance(None)

    def _advance(self, u) -> None:
        if self.request_delay:
            self._held.append(u)
            u = self._held.popleft() if len(self._held) > self.request_delay else None   # None: hold the last
        with self.budget:
            self._simulate_period(u)

    def _simulate_period(self, u) -> None:
        sim = self.sim
        before = sim.plant.requests_saturated
        if u is not None:
            sim.plant.request_torque(u)
        self.counters['requests_saturated'] += sim.plant.requests_saturated - before
        steps = [sim.step() for _ in range(sim.steps_per_period)]
        self.counters['periods'] += 1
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
        if self._linger is not None:
            self._linger.cancel()
        if self.exit_ack_timeout > 0 and not self.done.done():
            t0 = time.monotonic()
            pubs = (self.pub_engine, self.pub_wheel, self.pub_ecs, self.pub_truth, self.pub_clock)
            left = [p.topic_name for p in pubs
                    if not p.wait_for_all_acked(Duration(seconds=max(
                        self.exit_ack_timeout - (time.monotonic() - t0), 0.0)))]
            if left:
                self.get_logger().warn(f'readers of {", ".join(left)} did not acknowledge every message '
                                       f'within {self.exit_ack_timeout} s: they may miss the last ones')
        if not self.done.done():
            self.done.set_result(0)

    def _publish_ecs(self) -> None:
        s = self.sim.sample_ecs()
        msg = self.pub_ecs.new()
        msg.counter, msg.torque_request = s.counter, float(s.torque_request)
        msg.engine_torque, msg.engine_speed = float(s.engine_torque), float(s.engine_speed)
        stamp = self.epoch_ns + self.sim.plant.t_ns
        set_header(msg, stamp, 'ecs')
        self.awaiting = s.counter
        self.wait_since = time.monotonic()
        if self.mode == 'realtime':
            self.lag.add((time.monotonic_ns() - self.mono0) * self.rt_factor - self.sim.plant.t_ns)
        self.pub_ecs.publish(msg)
        if self.pub_ecs_request is not None:
            # in force from this sample on (as the CAN plant's ECS_TORQUE.TorqueRequest): the next held
            # request, or the one acting now when none is held (a late reply in real time holds it)
            nxt = self._held[0] if self._held else None
            echo = TorqueRequest(torque=float(s.torque_request if nxt is None else nxt), counter=s.counter)
            echo.header.stamp = ns_to_time(stamp)
            self.pub_ecs_request.publish(echo)
        self.replies.on_publish(s.counter, stamp)

    def _publish_period(self, steps) -> None:
        t_ns = self.sim.plant.t_ns
        for k, (pub, sensor, name) in enumerate(((self.pub_engine, self.sim.engine, 'engine'),
                                                 (self.pub_wheel, self.sim.wheel, 'wheel'))):
            edges = [e for s in steps for e in s[k + 1]]
            for batch in self.batchers[k].cut(t_ns, edges):
                if not batch.dropped:
                    pub.publish(pulse_message(batch, sensor, name, self.epoch_ns, pub.new()))
                    self.timing.record(name, batch.stamp_ns + self.epoch_ns, time.time_ns())
        stamp = ns_to_time(self.epoch_ns + t_ns)
        if self.publish_clock:
            self.pub_clock.publish(ClockMsg(clock=stamp))
        self.pub_truth.publish(truth_message(steps, self.vehicle.alpha, self.truth_seq, self.epoch_ns, t_ns,
                                             self.pub_truth.new()))
        self.truth_seq = (self.truth_seq + 1) & 0xFFFFFFFF

    def _publish_diag(self) -> None:
        sim = self.sim
        c = self.counters
        wall = (time.monotonic_ns() - self.mono0) * 1e-9 if self.mono0 else 0.0
        values = dict(c)
        values.update(self.wire.values())
        values.update(GC_WATCH.values())
        values.update(self.budget.values())
        values.update({
            'sim_time': sim.t, 'mode': self.mode, 'stamps': 'wall' if self.wall_stamps else 'sim',
            'realtime_factor': sim.t / wall if wall > 0 else 0.0,
            'torque_request': sim.plant.u_request, 'engine_edges': sim.engine.edge_count,
            'wheel_edges': sim.wheel.edge_count, 'started': self.started,
            'pulse_batches_dropped': sum(b.dropped for b in self.batchers)})
        values.update(self.replies.latency.summary('request_latency_ms', 1e3))
        if self.mode == 'realtime':
            values.update(self.lag.summary('lag_ms', 1e-6))
        bad = [f'{k.replace("_", " ")}: {c[k]}' for k in ('lockstep_timeouts', 'requests_rejected_nonfinite',
                                                         'requests_saturated', 'late_requests') if c[k]]
        bad += self.wire.problems()
        level = 1 if bad else 0
        message = 'ok' if not bad else 'commands held, rejected or saturated: ' + ', '.join(bad)
        self.pub_diag.publish(diag_array(ns_to_time(self.epoch_ns + sim.plant.t_ns),
                                         [diag_status(self.get_fully_qualified_name(), values, level,
                                                      message, 'powertrain_sim')]))

    def close(self) -> None:
        """Called on shutdown: write the timing log (if asked for)."""
        self.timing.save()



#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = PlantNode


def main(args=None):
    """Console script ``plant``."""
    raise SystemExit(run_node(PlantNode, args))


if __name__ == '__main__':
    main()
