"""The ``can_bridge`` node's outputs: the core's samples -> messages, published on the Notifier's thread.

:class:`BridgeOutputs` creates the bridge's lifecycle publishers on the node (topics in
:mod:`backlash_estimator.nodes.can_bridge`) and turns what the
:class:`~backlash_estimator.can_bridge_core.CanBridgeCore` queued into messages:

- :meth:`~BridgeOutputs.on_output` is the core's ``on_output`` hook: when a frame completes an
  output (a pulse batch, an ECS or pedal sample) it is taken from the core's queue and published at
  once, on the Notifier's thread (rclpy publishers may be used from any thread), while the node is
  active (inactive: taken and dropped); counted in ``published_*``, with the ``seq`` of each stream
  and the receive stamp -> publish latency (``pulses_latency_ms_*``, ``ecs_latency_ms_*``) and the
  time per output (``drain_*_ms``). No hand-over to the executor: that cost a wake-up per output
  burst (``executor.create_task`` on the Notifier thread, the executor's spin, a thread switch in
  the latency); measured, publishing here takes 20 % less CPU per frame at 4000 frames/s on the
  virtual bus (5-10 % on python-can-remote) and cuts the latency (the node's module docstring);
- :meth:`~BridgeOutputs.on_raw` (``publish_raw``) publishes every received frame on ``can/rx`` the
  same way, :meth:`~BridgeOutputs.publish_tx` a sent one on ``can/tx``;
- :meth:`~BridgeOutputs.wake` (any thread) schedules one :meth:`~BridgeOutputs.drain` on the node's
  executor with ``executor.create_task`` -- thread-safe on both executors, the events executor has
  no guard conditions in rclpy 7.1 -- unless one is pending: the bus link's failure reports (the
  bus is closed and reopened on the executor's thread, never on the Notifier's own).

Counters (in the ``counters`` dict given, shared with ``/diagnostics``): ``wakeups`` (executor
hand-overs), ``drains`` (outputs published), ``drain_errors``, ``raw_dropped`` (raw frames whose
publish failed).
"""
from __future__ import annotations

import math
import time
from array import array
from typing import Callable, Dict, List, Optional, Tuple

import can
from backlash_msgs.msg import CanFrame, DriverDemand, EngineTorque, PulseEvents, TorqueRequest

from backlash_common.ros import COMMAND_QOS, SENSOR_QOS, ns_to_time
from backlash_common.ros_wire import WirePublisher
from backlash_common.wire import set_header
from backlash_common.timing import Budget, Stats

from ..can_bridge_core import CanBridgeCore, EcsSample, PedalSample, PulseBatch

__all__ = ['BridgeOutputs', 'SENSORS', 'frame_msg']

#: pulse streams (topics powertrain/<sensor>/pulses)
SENSORS = ('engine', 'wheel', 'wheel2')
IO_COUNTERS = ('wakeups', 'drains', 'drain_errors', 'raw_dropped')
_SEQ_MOD = 1 << 32
_THROTTLE = 5.0                 # s between repeats of a warning


def frame_msg(msg: can.Message, stamp_ns: int, frame_id: str) -> CanFrame:
    """A backlash_msgs/CanFrame of a python-can frame, stamped ``stamp_ns`` (ns)."""
    out = CanFrame(id=int(msg.arbitration_id), is_extended=bool(msg.is_extended_id),
                   is_remote=bool(msg.is_remote_frame), is_error=bool(msg.is_error_frame), is_fd=bool(msg.is_fd),
                   dlc=int(msg.dlc) & 0xFF, data=bytes(msg.data or b'')[:64])
    out.header.stamp = ns_to_time(stamp_ns)
    out.header.frame_id = frame_id
    return out


class BridgeOutputs:
    """The bridge's publishers, publishing on the Notifier's thread; the failure hand-over (see the module docstring).

    Parameters
    ----------
    node : rclpy.lifecycle.LifecycleNode
        The bridge node: the publishers are created on it, its ``executor`` runs :meth:`drain`.
    counters : dict
        Where the counters go (``IO_COUNTERS`` are added).
    publish_raw : bool
        Publish every received frame on ``can/rx`` and every sent one on ``can/tx``.
    echo_topic : str, optional
        Publish each ECS sample's TorqueRequest on this topic (``echo_ecs_request``); None: not.
    """

    def __init__(self, node, counters: Dict[str, int], publish_raw: bool = False, echo_topic: Optional[str] = None):
        self.node = node
        self.counters = counters
        for key in IO_COUNTERS:
            counters.setdefault(key, 0)
        self.published: Dict[str, int] = {k: 0 for k in SENSORS + ('ecs', 'pedal', 'echo', 'rx', 'tx')}
        self.seq: Dict[str, int] = {k: 0 for k in SENSORS + ('pedal',)}
        self.budget = Budget('drain', 2.0)              # ms per output published (drain_*_ms)
        self.latency = {'pulses': Stats(cap=20_000), 'ecs': Stats(cap=20_000)}   # receive -> publish (ms)
        #: (core or None, active) for a drain; set by the node
        self.source: Callable[[], Tuple[Optional[CanBridgeCore], bool]] = lambda: (None, False)
        #: called first in every drain (the bus link's failure handling); set by the node
        self.before_drain: Callable[[], None] = lambda: None
        self.channel = ''                               # frame_id of the raw frames
        self.teeth: Dict[str, Tuple[int, int]] = {}     # sensor -> (teeth, missing teeth), set at configure
        self._pending = False
        pub = node.create_lifecycle_publisher
        # the samples go out as CDR bytes (backlash_common.wire: no rclpy message object per publish)
        self.pubs = {s: WirePublisher(pub(PulseEvents, f'powertrain/{s}/pulses', SENSOR_QOS), PulseEvents)
                     for s in SENSORS}
        self.pub_ecs = WirePublisher(pub(EngineTorque, 'powertrain/engine/torque', SENSOR_QOS), EngineTorque)
        self.pub_pedal = WirePublisher(pub(DriverDemand, 'driver/pedal', COMMAND_QOS), DriverDemand)
        self.pub_rx = pub(CanFrame, 'can/rx', SENSOR_QOS) if publish_raw else None
        self.pub_tx = pub(CanFrame, 'can/tx', SENSOR_QOS) if publish_raw else None
        self.pub_echo = pub(TorqueRequest, echo_topic, COMMAND_QOS) if echo_topic is not None else None

    def set_vehicle(self, vehicle) -> None:
        """Tooth counts of the PulseEvents messages, from the vehicle file."""
        self.teeth = {'engine': (vehicle.engine_teeth, vehicle.engine_missing_teeth),
                      'wheel': (vehicle.wheel_teeth, 0), 'wheel2': (vehicle.wheel_teeth, 0)}

    # ------------------------------------------------------------------ outputs (Notifier thread)
    def on_output(self, name: str) -> None:
        """The core queued output ``name`` (the core's ``on_output`` hook, Notifier thread): publish it now.

        ``name`` is a sensor (its pulse batches), ``'ecs'`` or ``'pedal'``; taken from the core's queue
        and published while the node is active, dropped otherwise. A failure (a publish racing the
        shutdown, a bug) is counted in ``drain_errors`` and logged (throttled; not once the context
        is shut down).
        """
        core, active = self.source()
        if core is None:
            return
        try:
            with self.budget:
                if name == 'ecs':
                    self._publish_ecs(core.take_ecs(), active)
                elif name == 'pedal':
                    self._publish_pedal(core.take_pedal(), active)
                else:
                    self._publish_batches(name, core.take_batches(name), active)
            self.counters['drains'] += 1
        except Exception as exc:  # noqa: BLE001 - a publish racing the shutdown, or a bug: counted, logged
            self.counters['drain_errors'] += 1
            if self.node.context.ok():      # after a SIGINT the context is down before the Notifier stops
                self.node.get_logger().error(f'publish {name}: {type(exc).__name__}: {exc}',
                                             throttle_duration_sec=_THROTTLE)

    def on_raw(self, msg: can.Message) -> None:
        """A received frame: published on ``can/rx`` while active (Notifier thread)."""
        if self.source()[1]:
            try:
                self.pub_rx.publish(frame_msg(msg, round(msg.timestamp * 1e9), self.channel))
                self.published['rx'] += 1
            except Exception:  # noqa: BLE001 - racing the shutdown: counted
                self.counters['raw_dropped'] += 1

    # ------------------------------------------------------------------ hand-over (any thread -> executor)
    def wake(self, _name: str = '') -> None:
        """Schedule one :meth:`drain` on the executor unless one is pending (any thread; bus failures)."""
        if self._pending:
            return
        executor = self.node.executor
        if executor is None:
            return
        self._pending = True
        self.counters['wakeups'] += 1
        try:
            executor.create_task(self.drain)
        except Exception:  # noqa: BLE001 - the executor is shutting down
            self._pending = False

    def drain(self) -> None:
        """Executor thread: the ``before_drain`` hook (the bus link's failure handling).

        Nothing is published here: every output goes out on the Notifier's thread as it comes
        (:meth:`on_output`); publishing queued items from this thread too would race it on the
        streams' ``seq``.
        """
        self._pending = False          # first: a report from now on wakes again
        self.before_drain()

    # ------------------------------------------------------------------ publishing
    def _publish_batches(self, sensor: str, batches: List[PulseBatch], active: bool) -> None:
        if not active or not batches:
            return
        teeth, missing = self.teeth[sensor]
        pub = self.pubs[sensor]
        latency = self.latency['pulses']
        for batch in batches:
            edges = batch.edges
            seq = self.seq[sensor]
            msg = pub.new()
            msg.seq, msg.edge_count, msg.teeth, msg.missing_teeth = seq, batch.edge_count % _SEQ_MOD, teeth, missing
            msg.timer_resolution = 1e-6
            if edges:
                msg.edge_stamps_ns = array('q', [e.stamp_ns for e in edges])
                msg.edge_teeth = array('q', [e.tooth for e in edges])
                stamp = max(batch.stamp_ns, edges[-1].stamp_ns)
            else:
                stamp = batch.stamp_ns
            set_header(msg, stamp, sensor)
            pub.publish(msg)
            self.seq[sensor] = (seq + 1) % _SEQ_MOD
            self.published[sensor] += 1
            latency.add((time.time_ns() - batch.stamp_ns) * 1e-6)

    def _publish_ecs(self, samples: List[EcsSample], active: bool) -> None:
        if not active:
            return
        for s in samples:
            msg = self.pub_ecs.new()
            msg.counter, msg.torque_request = s.counter, float(s.torque_request)
            msg.engine_torque, msg.engine_speed = float(s.engine_torque), math.nan
            set_header(msg, s.stamp_ns, 'ecs')
            self.pub_ecs.publish(msg)
            self.published['ecs'] += 1
            if self.pub_echo is not None:
                echo = TorqueRequest(torque=float(s.torque_request), counter=s.counter)
                echo.header.stamp = ns_to_time(s.stamp_ns)
                self.pub_echo.publish(echo)
                self.published['echo'] += 1
            self.latency['ecs'].add((time.time_ns() - s.stamp_ns) * 1e-6)

    def _publish_pedal(self, samples: List[PedalSample], active: bool) -> None:
        if not active:
            return
        for p in samples:
            msg = self.pub_pedal.new()
            msg.seq, msg.pedal, msg.acceleration_request = self.seq['pedal'], float(p.pedal), math.nan
            set_header(msg, p.stamp_ns, 'pedal')
            self.pub_pedal.publish(msg)
            self.seq['pedal'] = (self.seq['pedal'] + 1) % _SEQ_MOD
            self.published['pedal'] += 1

    def publish_tx(self, frame: can.Message) -> None:
        """A sent frame on ``can/tx`` (with ``publish_raw``), stamped now."""
        if self.pub_tx is not None:
            self.pub_tx.publish(frame_msg(frame, time.time_ns(), self.channel))
            self.published['tx'] += 1

    # ------------------------------------------------------------------ diagnostics
    def published_values(self) -> Dict[str, int]:
        """``published_<output>``: messages published per output (-)."""
        return {f'published_{k}': n for k, n in self.published.items()}

    def timing_values(self) -> Dict[str, object]:
        """The drain's budget values (``drain_*_ms``) and the receive stamp -> publish latency summaries (ms)."""
        out: Dict[str, object] = dict(self.budget.values())
        for name, stats in self.latency.items():
            if stats.count:
                out.update(stats.summary(f'{name}_latency_ms'))
        return out
