"""``can_bridge`` node: the vehicle's CAN bus <-> the topics of SPEC section 4 (issue 11, section 2).

A lifecycle node (``rclpy.lifecycle.LifecycleNode``, as ros2_socketcan's bridge is) on
:class:`~backlash_estimator.can_bridge_core.CanBridgeCore`, the ROS-free core that checks and
decodes the frames of ``config/can/backlash.dbc`` (cantools reads the DBC):

- ``configure`` reads the parameters, loads the DBC and the vehicle file (a bad one: the transition
  fails, the error names it), builds the core and opens the bus (``can.Bus`` from ``interface``,
  ``channel``, ``bitrate``, ``fd``, ``receive_own_messages`` and ``filters`` in candump's ``id:mask``
  syntax). A bus that cannot be opened does not fail the transition: it is reported on
  ``/diagnostics`` and retried with back-off, as a bus that drops out later is;
- ``activate`` drops the frames queued while inactive, starts the ``can.Notifier`` (its thread
  feeds the core: the node never polls) and enables publishing and sending;
- ``deactivate`` stops the Notifier and the publishing; ``cleanup`` and ``shutdown`` stop it and
  close the bus. An unconfigured or inactive bridge never sends.

``autostart`` (for the pip-only runner, which cannot call lifecycle services) drives configure and
activate at start; a configure error then ends the process (exit code 2).

Topics (published while active):

- ``powertrain/engine/pulses``, ``powertrain/wheel/pulses`` (and ``powertrain/wheel2/pulses`` for a
  second wheel's frames) -- backlash_msgs/PulseEvents, one message per ECS_TORQUE frame with the
  pulse frames since the previous one (``batch_on_ecs``: published before the ECS sample, so the
  pulses up to a control tick come before the tick), or per ``pulse_batch_frames`` accepted frames
  of that sensor if that comes first (event driven: the batch is cut on the Notifier thread,
  :class:`~backlash_estimator.can_bridge_core.PulseBatch`). ``edge_stamps_ns``: the stamped edges
  (one per frame with new edges: a frame carries the time of its latest edge only),
  ``edge_teeth``: their tooth indexes (missing teeth counted, angle ``2 pi tooth / teeth``),
  ``edge_count``: edges the sensor counted (cumulative, the unstamped ones included, mod 2^32),
  ``seq`` +1 per message, ``header.stamp``: the time up to which the batch's edges are complete
  (:class:`~backlash_estimator.can_bridge_core.PulseBatch` ``stamp_ns``: the send tick of the
  batch's last frame on the receive clock, at most its receive time; never before its last edge
  stamp), ``frame_id`` the sensor, ``teeth``/``missing_teeth`` from the vehicle file,
  ``timer_resolution`` 1e-6 s;
- ``powertrain/engine/torque`` -- backlash_msgs/EngineTorque per ECS_TORQUE frame: ``counter`` +1 per
  frame, lost frames included (AliveCounter steps), stamp its receive time, ``engine_speed`` NaN;
- ``driver/pedal`` -- backlash_msgs/DriverDemand per DRIVER_PEDAL frame: ``pedal`` 0..1,
  ``acceleration_request`` NaN (the arbiter's pedal map applies), stamp its receive time;
- with ``echo_ecs_request``: each ECS_TORQUE frame's ``TorqueRequest`` -- the request the ECS acts
  on, in force from that frame -- as backlash_msgs/TorqueRequest on ``echo_topic`` (``counter`` the
  ECS sample's, stamp its receive time): the estimators' torque input (a listen-only graph has no
  arbiter; in the closed loop the ECS applies a request one period after the sample it answers, so
  the arbiter's own request would be 10 ms early for the estimators' delay model);
- with ``publish_raw``: every received frame on ``can/rx`` and every sent one on ``can/tx``
  (backlash_msgs/CanFrame);
- ``/diagnostics`` (always, once a second): lifecycle state, bus state, failures and reconnects,
  listen-only, the core's health (rejects by reason -- bad CRC, counter steps (late or reordered
  frames: ``rejected_counter_sequence``, repeated: ``rejected_duplicate``), impossible count jumps
  (``rejected_edge_jump``) --, lost frames, stale streams, sensor timer offset, drift and
  uncertainty), the published counts, frame-to-publish latency and CPU per frame.

Subscribes ``powertrain/torque_request`` (backlash_msgs/TorqueRequest): while active and
``send_requests``, each request goes out as a ``TORQUE_REQUEST`` frame, saturated to the vehicle's
``[u_min, T_m_max]`` by the core (non-finite: refused and counted), AliveCounter and CRC filled in,
``ControllerMode`` the ``controller_mode`` parameter (the DBC gives no value table: informative for
the ECS). ``send_requests: false`` is listen-only: nothing is ever sent (logged at configure, shown
on ``/diagnostics``).

Time policy
-----------
The node clock is ROS system time (``time.time_ns``, CLOCK_REALTIME; ``use_sim_time`` is not
honoured: a bus runs in real time, a warning says so). The frames' receive times come from the
interface when it stamps them on that clock -- socketcan's kernel receive stamp of the socket
(before the frame waits in the socket's queue), the sender's ``time.time()`` on the virtual bus, the
server's bus stamp through python-can-remote --, else from the arrival in the Notifier's thread:
``receive_stamps`` ``'auto'`` (default) keeps an interface stamp that is at most 60 s old and not
more than 50 ms in the future (the core's ``AUTO_STAMP_AGE``/``AUTO_STAMP_LEAD``) and restamps the
others (``restamped_frames``: e.g. a USB adapter counting from its power-up); ``'interface'``
trusts the interface (0 = none: arrival), ``'arrival'`` always stamps on arrival. ECS and pedal
messages carry their frame's receive time. The pulse edges carry the sensor ECU's microsecond
timer mapped onto that clock by a :class:`~backlash_common.sensor_timer.SensorTimer` per pulse
stream (offset and drift from the lower envelope of the delays, the AliveCounter's send-tick
model, the 32-bit wrap unwrapped): the two pulse streams carry independent stamps, a fault of
one ECU timer stays on its stream. Offset, drift and uncertainty per stream are on
``/diagnostics`` (``timer_*_<sensor>``); the first second of a stream is coarse (up to ~1 ms when
its first frames come on time; as late as they came otherwise -- 43 ms on a HIL run whose plant
started behind -- since the envelope learns the shorter delays only as they come;
``timer_ready_<sensor>`` false). The fitted drift is bounded (``timer_max_drift_ppm``). Staleness
is judged on the node clock at arrival (``stale_after``).

Threads and publishing
----------------------
The Notifier's thread decodes into the core's lock-free queues (see
:mod:`~backlash_estimator.can_bridge_core`), and when a frame completes an output (a pulse batch,
an ECS or pedal sample; with ``publish_raw`` every frame) the core's ``on_output`` hook publishes it
at once, on that thread (:class:`~backlash_estimator.nodes.can_bridge_io.BridgeOutputs`; rclpy
publishers may be used from any thread). The executor thread runs the ``/diagnostics`` timer, the
torque requests and the bus failure handling (a failure the Notifier reports is handed over with
``executor.create_task``: the bus is never closed on the Notifier's own thread). An earlier design
handed every output burst over to the executor (``create_task``, coalesced: 1-2 wake-ups per 10 ms
at the nominal load), a thread switch in the latency and an executor spin each; publishing on the
Notifier's thread, measured in interleaved runs of :mod:`backlash_estimator.can_bench` (BENCHMARKS.md
"CAN bridge"): at 4000 frames/s on python-can-remote 91-96 -> 78-90 us of CPU per frame, latency
p50 1.07-1.14 -> 0.81-0.93 ms and p99 4.0-6.2 -> 3.0-3.4 ms; on the virtual bus 62-64 -> 48-51 us
per frame in the quieter of the two series (no difference beyond the spread in the loaded one);
at the nominal load no difference beyond the run-to-run spread (about +-15 %). The price: one
thread receives, decodes and publishes, so at rates far above a loaded bus the latency tail grows
sooner -- at 8000 frames/s on python-can-remote p99 14-59 ms against 9.7-12.7 ms with the
hand-over (frames_per_s_max 6000-8000 against 8000; no frame lost either way).

Cost (same benchmark, shared 2-core machine): at the nominal load (the CAN plant in real time,
2200 frames/s) the bridge process on python-can-remote needs 0.18-0.25 core (83-112 us of process
CPU per frame). Per frame (timers in the bridge process, one run): the Notifier thread's receive
~42 us (a receive-only python-can-remote client: 19-44 us in 10 runs, 32-36 in most), the core ~37 us
(decode ~10, pulse chains ~21; 10-13 us per frame in its tight-loop benchmark, a fifth of that the
SensorTimer's envelope refits: frames one at a time on a busy machine cost about three times
more), the publishing ~16 us (87 us per message; a publish without a subscriber costs 13-16 us,
the rest is the delivery in Fast DDS). On the virtual bus 0.12-0.17 core (54-78 us per frame).

The node itself (:class:`CanBridgeNode`) is the lifecycle, parameter and diagnostics shell: the bus
life cycle is a :class:`~backlash_estimator.can_bus_link.CanBusLink` (ROS-free: open with the
parameters, Notifier start and stop, failure detection, back-off, close), the publishing a
:class:`~backlash_estimator.nodes.can_bridge_io.BridgeOutputs`.

Bus failures
------------
``bus.recv`` raising (the Notifier reports it: ``can.CanError``, OSError, a closed remote
connection), ``bus.send`` raising, or a bus-off error frame (socketcan ``CAN_ERR_BUSOFF``) close the
bus (reported, warning throttled) and retry ``can.Bus`` after ``reconnect_min`` s, doubling up to
``reconnect_max`` s until it opens (``reconnects`` counts the successes). The core and its counters
live on: the first frames after the gap re-base their streams (a silence of more than 16 periods),
the decoders restart on the edges after it. Missing frames make the streams stale
(``/diagnostics``, warning throttled); nothing is published for them, so the prefilters' and
estimators' own stale handling applies.

Shutdown: ``close()`` (run_node's teardown) and ``destroy_node`` stop the Notifier (joined) and
shut the bus down. ``main`` runs the node with ``run_node(..., ordered_stop=True)``: SIGINT / SIGTERM
end the spin, the Notifier is stopped, and only then is the ROS context shut down -- never under a
publish of the Notifier's thread.
"""
from __future__ import annotations

import re
import time
from typing import Callable, Dict, List, Optional, Sequence

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

import can  # noqa: E402
from backlash_msgs.msg import TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rcl_interfaces.msg import ParameterDescriptor, ParameterType, SetParametersResult  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.exceptions import ParameterUninitializedException  # noqa: E402
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402

from backlash_common.can_codec import default_dbc_path, load_dbc  # noqa: E402
from backlash_common.sensor_timer import MAX_DRIFT  # noqa: E402
from backlash_common.ros_wire import WireIO  # noqa: E402
from backlash_common.ros import (COMMAND_QOS, DIAG_QOS, GC_WATCH, POSITIVE, ParameterError, declare,  # noqa: E402
                                 diag_array, diag_status, run_node)
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..can_bridge_core import RECEIVE_STAMPS, CanBridgeCore  # noqa: E402
from ..can_bus_link import CAN_ERR_BUSOFF, CanBusLink  # noqa: E402
from .can_bridge_io import BridgeOutputs  # noqa: E402

__all__ = ['CanBridgeNode', 'NODE_CLASS', 'main', 'parse_filters', 'CAN_ERR_BUSOFF']

_SFF_MASK = 0x7FF
_HEX = re.compile('[0-9A-Fa-f]{1,8}')
_EFF_MASK = 0x1FFFFFFF
_SEND_TIMEOUT = 0.01            # s a send may wait for room in the transmit queue
_THROTTLE = 5.0                 # s between repeats of a warning
_MAX_PROBLEMS = 12              # problems named in the /diagnostics message (all are in the values)
#: the node's own counters (the bus link and the outputs add theirs to the same dict)
_COUNTERS = ('requests_received', 'requests_sent', 'requests_not_active', 'requests_listen_only',
             'requests_bus_down')


def parse_filters(entries: Sequence[str]) -> List[dict]:
    """candump-style ``id:mask`` filters -> python-can ``can_filters``.

    Parameters
    ----------
    entries : sequence of str
        Hexadecimal ``<can_id>:<can_mask>`` each (candump's syntax): a frame passes when
        ``received_id & mask == can_id & mask``. An id of 8 hex digits is a 29-bit extended id
        (candump's rule), otherwise an 11-bit standard one. Empty: every frame passes.

    Returns
    -------
    list of dict
        ``{'can_id', 'can_mask', 'extended'}`` per entry (python-can's filter format).

    Raises
    ------
    ValueError
        An entry that is not ``id:mask`` in hex, an inverted (``id~mask``) or error-mask
        (``#mask``) filter (python-can has neither), or an id or mask out of range; the message
        names the entry.
    """
    out = []
    for k, entry in enumerate(entries):
        text = str(entry).strip()
        where = f"parameter 'filters'[{k}] {entry!r}"
        if '~' in text or text.startswith('#'):
            raise ValueError(f"{where}: inverted ('id~mask') and error ('#mask') filters are not supported "
                             "by python-can; give 'id:mask' in hex")
        parts = text.split(':')
        if len(parts) != 2 or not all(parts) or any(len(p) > 8 for p in parts):
            raise ValueError(f"{where}: expected '<can_id>:<can_mask>' in hex, e.g. '100:7F0'")
        if not all(_HEX.fullmatch(p) for p in parts):
            raise ValueError(f"{where}: not hexadecimal; expected '<can_id>:<can_mask>', e.g. '100:7F0'")
        can_id, mask = int(parts[0], 16), int(parts[1], 16)
        extended = len(parts[0]) == 8
        limit = _EFF_MASK if extended else _SFF_MASK
        if can_id > limit or mask > limit:
            kind = 'extended (8 hex digits)' if extended else 'standard'
            raise ValueError(f'{where}: id and mask of a {kind} filter must be <= 0x{limit:X}')
        out.append({'can_id': can_id, 'can_mask': mask, 'extended': extended})
    return out




class CanBridgeNode(LifecycleNode):
    """See the module docstring: the lifecycle, parameter and diagnostics shell.

    The bus life cycle is a :class:`~backlash_estimator.can_bus_link.CanBusLink` (``link``), the
    publishing and the Notifier -> executor hand-over a
    :class:`~backlash_estimator.nodes.can_bridge_io.BridgeOutputs` (``io``).

    Parameters
    ----------
    bus_factory : callable, optional
        Builds the bus from ``can.Bus``'s keyword arguments (``interface``, ``channel``, ...);
        default ``can.Bus``. For tests and embedding (a bus stub).
    **node_kwargs
        Passed to the node (``cli_args``, ``parameter_overrides``, ...).
    """

    def __init__(self, bus_factory: Optional[Callable[..., can.BusABC]] = None, **node_kwargs):
        super().__init__('can_bridge', **node_kwargs)
        self.bus_factory = bus_factory if bus_factory is not None else can.Bus
        _declare_parameters(self)
        self.publish_raw = declare(self, 'publish_raw', False,
                                   'publish every received frame on can/rx and every sent one on can/tx '
                                   '(backlash_msgs/CanFrame; debugging: ~2200 messages/s at nominal load)',
                                   read_only=True)
        self.echo_ecs_request = declare(self, 'echo_ecs_request', False,
                                        "publish each ECS_TORQUE frame's TorqueRequest (the request the ECS acts "
                                        'on) on echo_topic: the estimators\' torque input, in force from that '
                                        'frame (a listen-only graph has no other; in the closed loop the ECS '
                                        "applies the arbiter's request one period after the sample it answers)",
                                        read_only=True)
        self.echo_topic = declare(self, 'echo_topic', 'powertrain/torque_request',
                                  'topic of echo_ecs_request (powertrain/torque_request only with '
                                  'send_requests false: the bridge would send its own echo back)', read_only=True)
        self.state = 'unconfigured'
        self.core: Optional[CanBridgeCore] = None
        self.vehicle = None
        self.counters: Dict[str, int] = {k: 0 for k in _COUNTERS}
        self._cpu0 = (time.process_time(), 0)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.io = BridgeOutputs(self, self.counters, self.publish_raw,
                                self.echo_topic if self.echo_ecs_request else None)
        self.link = CanBusLink(self.bus_factory, schedule=self._timer, cancel=self.destroy_timer,
                               wake=self.io.wake, logger=self.get_logger(), counters=self.counters)
        self.io.before_drain = self.link.handle_failure
        self.io.source = lambda: (self.core, self.state == 'active')
        self._pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.wire = WireIO(self)        # the requests come in as CDR bytes, decoded without rclpy's class
        self.wire.subscribe(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.create_timer(1.0, self._diag, clock=self._steady)
        if self.get_parameter('use_sim_time').value:
            self.get_logger().warn('use_sim_time is set, but a CAN bus runs in real time: the bridge stamps on '
                                   'the system clock (time.time_ns)')
        if self.autostart:
            self._autostart()

    def _timer(self, delay: float, callback: Callable[[], None]):
        return self.create_timer(delay, callback, clock=self._steady)

    # ------------------------------------------------------------------ the link's and the outputs' state
    @property
    def bus(self) -> Optional[can.BusABC]:
        """The open bus, None when closed or down."""
        return self.link.bus

    @property
    def notifier(self) -> Optional[can.Notifier]:
        """The running Notifier, None when inactive or the bus is down."""
        return self.link.notifier

    @property
    def bus_state(self) -> str:
        """``'closed'``, ``'up'`` or ``'down'`` (failed or not opened yet: reopening with back-off)."""
        return self.link.state

    @property
    def last_failure(self) -> str:
        """Why configure failed, or why the bus was last closed (the later of the two)."""
        return self.link.last_failure

    @last_failure.setter
    def last_failure(self, text: str) -> None:
        self.link.last_failure = text

    @property
    def published(self) -> Dict[str, int]:
        """Messages published per output (``engine``, ``wheel``, ``wheel2``, ``ecs``, ``pedal``, ``echo``, ...)."""
        return self.io.published

    # ------------------------------------------------------------------ parameters
    def _on_set_filters(self, params) -> SetParametersResult:
        for p in params:
            if p.name == 'filters':
                try:
                    parse_filters(p.value or [])
                except (TypeError, ValueError) as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _read_parameters(self) -> None:
        """Re-read the parameters read at configure (they may have changed while unconfigured)."""
        g = self.get_parameter
        self.p_interface, self.p_channel = g('interface').value, g('channel').value
        self.p_bitrate, self.p_fd, self.p_own = g('bitrate').value, g('fd').value, g('receive_own_messages').value
        try:
            self.p_filters = list(g('filters').value or [])
        except ParameterUninitializedException:         # declared without a value: none given
            self.p_filters = []
        self.p_dbc, self.p_vehicle = g('dbc_file').value, g('vehicle_file').value
        self.p_stale, self.p_send = float(g('stale_after').value), g('send_requests').value
        self.p_mode, self.p_stamps = g('controller_mode').value, g('receive_stamps').value
        self.p_rmin, self.p_rmax = float(g('reconnect_min').value), float(g('reconnect_max').value)
        self.p_batch = g('pulse_batch_frames').value
        self.p_batch_ecs = g('batch_on_ecs').value
        self.p_drift = float(g('timer_max_drift_ppm').value)
        if self.p_rmax < self.p_rmin:
            raise ParameterError(f"parameter 'reconnect_max' ({self.p_rmax:g} s) must be >= reconnect_min "
                                 f'({self.p_rmin:g} s)')
        if self.echo_ecs_request and self.p_send and self.echo_topic.strip('/') == 'powertrain/torque_request':
            raise ParameterError("parameter 'echo_ecs_request' on powertrain/torque_request needs send_requests "
                                 'false: the bridge would send its own echo of the ECS request back to the ECS '
                                 '(or set echo_topic)')

    def _bus_kwargs(self) -> dict:
        kwargs = {'interface': self.p_interface, 'channel': self.p_channel, 'bitrate': self.p_bitrate,
                  'fd': self.p_fd, 'receive_own_messages': self.p_own}
        filters = parse_filters(self.p_filters)
        if filters:
            kwargs['can_filters'] = filters
        return kwargs

    # ------------------------------------------------------------------ lifecycle
    def _autostart(self) -> None:
        if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
            raise ParameterError(f'can_bridge: configure failed: {self.last_failure}')
        if self.trigger_activate() != TransitionCallbackReturn.SUCCESS:
            raise ParameterError(f'can_bridge: activate failed: {self.last_failure}')

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Read the parameters, load the DBC and the vehicle, build the core, open the bus."""
        try:
            self._read_parameters()
            dbc = self.p_dbc or str(default_dbc_path())
            db = load_dbc(dbc)
            self.vehicle = load_vehicle(self.p_vehicle or reference_vehicle_path())
            self.core = CanBridgeCore(db, self.vehicle, now_ns=time.time_ns, stale_after=self.p_stale,
                                      batch_frames=self.p_batch, batch_on_ecs=self.p_batch_ecs,
                                      receive_stamps=self.p_stamps,
                                      timer_options={'max_drift': self.p_drift * 1e-6},
                                      on_output=self.io.on_output)
        except Exception as exc:  # noqa: BLE001 - a bad parameter, DBC or vehicle file (ValueError, OSError, ...)
            self.last_failure = str(exc) if isinstance(exc, (ValueError, OSError)) else f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'configure failed: {self.last_failure}')
            self.core = None
            return TransitionCallbackReturn.FAILURE
        self.io.set_vehicle(self.vehicle)
        self.io.channel = str(self.p_channel)
        self.link.configure(self._bus_kwargs(), self.core, reconnect_min=self.p_rmin, reconnect_max=self.p_rmax,
                            on_frame=self.io.on_raw if self.publish_raw else None)
        self.state = 'inactive'
        how = 'listen-only: never sends' if not self.p_send else \
            f'sends TORQUE_REQUEST (ControllerMode {self.p_mode}) while active'
        self.get_logger().info(
            f'configured: {self.p_interface}:{self.p_channel} ({self.p_bitrate} bit/s{", FD" if self.p_fd else ""}'
            f'{", filters " + ",".join(self.p_filters) if self.p_filters else ""}), DBC {dbc}, '
            f'{len(self.core.chains)} pulse streams, batches of {self.p_batch} frames, stale after '
            f'{self.p_stale * 1e3:g} ms, receive stamps {self.p_stamps}; {how}; bus {self.bus_state}')
        return super().on_configure(state)

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Drop the frames queued while inactive, start the Notifier, enable publishing and sending."""
        self.state = 'active'
        self.link.activate()
        self._cpu0 = (time.process_time(), self._frames())
        self.get_logger().info(f'active (bus {self.bus_state})')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the Notifier, publishing and sending (the bus stays open)."""
        self.state = 'inactive'
        self.link.deactivate()
        self.get_logger().info('inactive: not publishing, not sending')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the Notifier, close the bus, drop the core."""
        self.link.release()
        self.core = None
        self.state = 'unconfigured'
        return super().on_cleanup(state)

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop the Notifier and close the bus."""
        self.link.release()
        self.state = 'finalized'
        return super().on_shutdown(state)

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        """A transition raised: release the bus, back to unconfigured."""
        self.link.release()
        self.core = None
        self.state = 'unconfigured'
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ requests
    def _on_request(self, msg: TorqueRequest) -> None:
        c = self.counters
        c['requests_received'] += 1
        if self.state != 'active' or self.core is None:
            c['requests_not_active'] += 1
            return
        if not self.p_send:
            c['requests_listen_only'] += 1
            return
        if self.link.bus is None:
            c['requests_bus_down'] += 1
            return
        # AliveCounter: that of the ECS sample the request answers (its counter continues the
        # ECS frames' AliveCounter, can_bridge_core): the ECS sees which sample it answers
        frame = self.core.encode_request(msg.torque, self.p_mode, counter=int(msg.counter) & 0x0F)
        if frame is None:
            self.get_logger().warn(f'torque request {msg.torque!r} refused (not finite): not sent',
                                   throttle_duration_sec=_THROTTLE)
            return
        if not self.link.send(frame, _SEND_TIMEOUT):   # a failed send: counted, the bus closed and reopened
            return
        c['requests_sent'] += 1
        self.io.publish_tx(frame)

    # ------------------------------------------------------------------ diagnostics
    def _frames(self) -> int:
        core = self.core
        if core is None:
            return 0
        dec = core.decoder
        return sum(dec.accepted.values()) + sum(dec.counters.values())

    def diagnostics(self) -> tuple:
        """``(level, message, values)`` of the bridge's ``/diagnostics`` status (for tests too)."""
        values: Dict[str, object] = {'state': self.state, 'bus': self.bus_state, 'listen_only': not self.p_send,
                                     'interface': self.p_interface, 'channel': self.p_channel,
                                     'last_failure': self.last_failure, 'last_open_error': self.link.last_open_error}
        values.update(self.counters)
        values.update(self.io.published_values())
        values.update(self.wire.values())
        problems: List[str] = []
        core = self.core
        if core is not None:
            health, problems = core.health()
            problems = list(problems) + self.wire.problems()
            if self.state != 'active':        # a stopped Notifier: silent streams are not faults
                problems = [p for p in problems if ': stale' not in p]
            values.update(health)
            frames = self._frames()
            values['frames_received'] = frames
            cpu0, frames0 = self._cpu0
            if self.state == 'active' and frames > frames0:
                values['cpu_us_per_frame'] = (time.process_time() - cpu0) / (frames - frames0) * 1e6
        values.update(self.io.timing_values())
        values.update(GC_WATCH.values())
        if self.state == 'unconfigured' or self.state == 'finalized':
            return 1, f'{self.state}: no bus, not publishing, not sending', values
        if self.bus_state != 'up':
            why = '; '.join(t for t in (self.last_failure, self.link.last_open_error) if t)
            return 2, f'bus {self.bus_state} ({why}): reopening with back-off', values
        mode = ' (listen-only: never sends)' if not self.p_send else ''
        if self.state != 'active':
            return 1, f'inactive: not publishing, not sending{mode}', values
        stale = [p.split(':')[0] for p in problems if ': stale' in p]
        problems = ([f'stale (no valid frame for {self.p_stale * 1e3:g} ms): {", ".join(stale)}'] if stale else []) \
            + [p for p in problems if ': stale' not in p]
        if problems:
            return 1, '; '.join(problems[:_MAX_PROBLEMS]) + (
                f' (+{len(problems) - _MAX_PROBLEMS} more)' if len(problems) > _MAX_PROBLEMS else '') + mode, values
        return 0, 'ok' + mode, values

    def _diag(self) -> None:
        level, message, values = self.diagnostics()
        if self.state == 'active' and self.core is not None:
            stale = [name for name, flag in self.core.stale().items() if flag]
            if stale:
                self.get_logger().warn(f'stale (no valid frame for {self.p_stale * 1e3:g} ms): {", ".join(stale)}',
                                       throttle_duration_sec=_THROTTLE)
        self._pub_diag.publish(diag_array(self.get_clock().now().to_msg(), [
            diag_status(self.get_fully_qualified_name(), values, level, message,
                        hardware_id=f'{self.p_interface}:{self.p_channel}')]))

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Stop the Notifier and shut the bus down (run_node's teardown; idempotent)."""
        self.link.release()

    def destroy_node(self):
        """Release the bus, then destroy the node."""
        self.link.release()
        return super().destroy_node()


def _declare_parameters(node: CanBridgeNode) -> None:
    """Declare the bridge's parameters read at configure; their values as ``node.p_*``."""
    at_configure = ' (read at configure)'
    node.p_interface = declare(node, 'interface', 'virtual',
                               "python-can interface: 'virtual', 'socketcan', 'remote' (python-can-remote), "
                               'or any other installed one' + at_configure,
                               lambda v: v in can.interfaces.VALID_INTERFACES,
                               f'one of {", ".join(sorted(can.interfaces.VALID_INTERFACES))}')
    node.p_channel = declare(node, 'channel', 'vcan0', "bus channel: 'vcan0', a virtual channel name, "
                             "'ws://127.0.0.1:54701/' for remote" + at_configure,
                             lambda v: bool(v.strip()), 'must not be empty')
    node.p_bitrate = declare(node, 'bitrate', 500_000, 'nominal bit rate (bit/s), where the interface '
                             'sets it (socketcan takes it from ip link)' + at_configure, lo=10_000, hi=1_000_000)
    node.p_fd = declare(node, 'fd', False, 'open the bus in CAN FD mode (the DBC frames are classic CAN; '
                        'FD frames are rejected and counted)' + at_configure)
    node.p_own = declare(node, 'receive_own_messages', False, 'receive the frames this bus sends (they '
                         'are counted as ignored_frames)' + at_configure)
    desc = ParameterDescriptor(name='filters', type=ParameterType.PARAMETER_STRING_ARRAY,
                               description="receive filters in candump's hex '<can_id>:<can_mask>' syntax, "
                               "e.g. ['100:7F0'] (ids 0x100-0x10F); 8 hex digits: an extended id; empty: "
                               'every frame' + at_configure,
                               additional_constraints="each entry 'id:mask' in hex")
    try:
        value = node.declare_parameter('filters', Parameter.Type.STRING_ARRAY, desc).value
    except Exception as exc:  # noqa: BLE001 - rclpy raises several types for bad overrides
        raise ParameterError(f"parameter 'filters': {exc}") from exc
    node.p_filters = list(value or [])
    parse_filters(node.p_filters)
    node.add_on_set_parameters_callback(node._on_set_filters)
    node.p_dbc = declare(node, 'dbc_file', '', 'DBC file of the frames; empty: the shipped '
                         'config/can/backlash.dbc' + at_configure)
    node.p_vehicle = declare(node, 'vehicle_file', '', 'vehicle file (tooth wheels, torque limits); empty: '
                             'the reference car' + at_configure)
    node.p_stale = declare(node, 'stale_after', 0.05, 's without a valid frame of a stream before it is '
                           'reported stale' + at_configure, *POSITIVE, lo=0.0, hi=60.0)
    node.p_send = declare(node, 'send_requests', True, 'send powertrain/torque_request as TORQUE_REQUEST '
                          'frames; false: listen-only, nothing is ever sent' + at_configure)
    node.p_mode = declare(node, 'controller_mode', 1, 'ControllerMode of the TORQUE_REQUEST frames (raw '
                          '0-15; the DBC has no value table: informative for the ECS)' + at_configure,
                          lo=0, hi=15)
    node.p_stamps = declare(node, 'receive_stamps', 'auto', "receive time of a frame: 'auto' (the "
                            "interface's stamp when it is on the system clock, else the arrival time), "
                            "'interface' or 'arrival'" + at_configure, lambda v: v in RECEIVE_STAMPS,
                            f'one of {", ".join(RECEIVE_STAMPS)}')
    node.autostart = declare(node, 'autostart', False, 'configure and activate at start (for the pip-only '
                             'runner, which cannot call lifecycle services)', read_only=True)
    node.p_rmin = declare(node, 'reconnect_min', 0.1, 'first wait (s) before reopening a failed bus; '
                          'doubled per failed attempt' + at_configure, *POSITIVE,
                          lo=0.0, hi=60.0)
    node.p_rmax = declare(node, 'reconnect_max', 5.0, 'longest wait (s) between attempts to reopen the bus'
                          + at_configure, *POSITIVE, lo=0.0, hi=600.0)
    node.p_batch = declare(node, 'pulse_batch_frames', 10, 'accepted pulse frames (1 ms each) per published '
                           'PulseEvents message at most (-)' + at_configure, lo=1, hi=1000)
    node.p_batch_ecs = declare(node, 'batch_on_ecs', True, 'an ECS_TORQUE frame also closes the open pulse '
                               'batches, published before its sample (the pulses up to each control tick come '
                               'before the tick)' + at_configure)
    node.p_drift = declare(node, 'timer_max_drift_ppm', MAX_DRIFT * 1e6, "largest rate difference (ppm) of a "
                           "sensor ECU's timer against this clock that the timer mapping fits: a steeper fitted "
                           'drift is a sender falling behind, not a clock' + at_configure, *POSITIVE,
                           lo=0.0, hi=100_000.0)


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = CanBridgeNode


def main(args=None):
    """Console script ``can_bridge``."""
    # ordered stop: a signal ends the spin, the Notifier thread (which publishes) is stopped, and only
    # then the context shuts down (rclpy's own handler would shut it down under a publish in progress;
    # seen once in a full test run, 2026-12-24: 'malloc_consolidate(): unaligned fastbin chunk
    # detected', exit -6, at the stop of a HIL run)
    raise SystemExit(run_node(CanBridgeNode, args, ordered_stop=True))


if __name__ == '__main__':
    main()
