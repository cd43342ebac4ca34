"""The ROS-free core of the ``can_bridge`` node (issue 11, section 2): CAN frames in, samples out, requests out.

:class:`CanBridgeCore` is a :class:`can.Listener`: the node attaches it to a
``can.Notifier(bus, [core])`` and never polls; the core never builds,
polls nor closes a bus. Per received frame (on the Notifier's thread):

- :class:`~backlash_common.can_codec.FrameDecoder` checks it (error, remote,
  extended or FD frame, unknown id, length, CRC, AliveCounter, edge jump);
  a rejected frame is counted by reason and gives nothing;
- a pulse frame (``ENGINE_PULSES`` 0x100 -> sensor ``'engine'``,
  ``WHEEL_PULSES`` 0x101 -> ``'wheel'``, optional ``WHEEL2_PULSES`` 0x102 ->
  ``'wheel2'``) goes through :class:`~backlash_common.sensor_timer.SensorTimer`
  (the sensor ECU's microsecond timer mapped onto the receive clock),
  :class:`~backlash_common.can_codec.PulseFrameStream` (count, stamp of the
  latest edge) and :class:`~backlash_estimator.counted_pulses.CountedPulseDecoder`
  (tooth angle from the count) into a queue of :class:`Edge`
  ``(stamp_ns, angle, next_angle, tooth)`` per sensor (:meth:`CanBridgeCore.take_edges`), or
  with ``batch_frames`` into a queue of :class:`PulseBatch` (the edges of that many accepted
  frames, or of those since the previous batch when an ``ECS_TORQUE`` frame comes
  (``batch_on_ecs``), stamped with the horizon up to which they are complete:
  :meth:`CanBridgeCore.take_batches`);
- ``ECS_TORQUE`` -> :class:`EcsSample` ``(counter, stamp_ns, torque_request,
  engine_torque)`` (:meth:`CanBridgeCore.take_ecs`);
- ``DRIVER_PEDAL`` -> :class:`PedalSample` ``(stamp_ns, pedal 0..1)``
  (:meth:`CanBridgeCore.take_pedal`).

:meth:`CanBridgeCore.encode_request` turns a torque request into a checked,
saturated ``TORQUE_REQUEST`` frame (:class:`~.can_request.RequestEncoder`); :meth:`CanBridgeCore.stale` and
:meth:`CanBridgeCore.health` give what ``/diagnostics`` reports. ``on_output``
(optional) is called on the Notifier's thread whenever a frame queued
something (an edge or batch, an ECS or pedal sample), with the queue's name:
the node's event-driven output (it publishes there and then, on that
thread).

Time policy
-----------
The receive time of a frame is ``msg.timestamp`` (s, the interface's
stamp: kernel time on socketcan, the sender's ``time.time()`` on the
virtual bus) converted to ns when it is > 0; a frame without a stamp
(0) is stamped with ``now_ns()`` on arrival, written into ``msg.timestamp``
so the decoder's silence check sees it too (``receive_stamps='interface'``,
the default). ``'arrival'`` stamps every frame with ``now_ns()``;
``'auto'`` keeps the interface's stamp only when it lies on the ``now_ns``
clock -- not after ``now_ns()`` by more than :data:`AUTO_STAMP_LEAD` nor
before it by more than :data:`AUTO_STAMP_AGE` -- and stamps the others on
arrival (``restamped_frames``): a hardware interface whose stamps count from
its own power-up (PCAN, Kvaser) then still gives one clock. The age bound is
wide (60 s): a bridge that falls seconds behind the bus (a machine too slow
for it) reads frames whose interface stamp is seconds old but true, and a
narrow bound would stamp some frames on arrival and the next, caught up, on
the interface again: seconds back in time (seen on a slow VM with 2 s). That one clock is the clock of
every output: ECS and pedal samples carry their frame's receive time, and
each pulse stream's :class:`SensorTimer` maps the ECU's edge times onto it
(lower envelope: offset and drift). The node must therefore give
``now_ns`` on the interface's clock (``time.time_ns`` for socketcan and
virtual, i.e. ROS system time) when it mixes both. Staleness is judged on
``now_ns()`` alone (read once per frame on arrival, kept when the frame is
accepted), so it does not depend on the interface stamps. The ECS and pedal
streams leave in strictly increasing stamps, as their consumers require: a
sample stamped at or before the previous one of its stream (an interface
stamping out of order, a restamp) is stamped 1 us after it
(``stamps_clamped_ecs``, ``stamps_clamped_pedal``).

SensorTimer policy: one timer per pulse frame name (default). The issue
wants independent stamps per pulse stream, the two wheels may sit on
different sensor ECUs on a real car, and a fault of one timer (reset,
jump) then stays on its stream. ``shared_timer=True`` uses one timer for
all pulse frames (one sensor ECU: twice the samples for the envelope).

Decoder resets: when a pulse stream re-bases (``PulseFrameStream`` resync:
the first frame after a silence of more than 16 frames, or an accepted
edge-count restart) or the count goes backwards, the edges in between are
unknown: the :class:`CountedPulseDecoder` is reset (counted in
``decoder_resets_<sensor>``) and its new angles are shifted to start a
whole revolution past the last angle returned, so a sensor's angle stays
increasing and keeps its tooth phase modulo 2 pi; the angle turned during
the silence is *not* known. A consumer (prefilter) must restart on the
edges after a reset: it sees the counter move, and the stream was stale
in between.

Threading design
----------------
Lock-free hand-over through :class:`collections.deque`: all decoding
state (decoder, timers, streams, pulse decoders, ECS counter) is touched
by the thread calling :meth:`~CanBridgeCore.on_message_received` only
(the Notifier's, which already serialises its listeners); results are
appended to bounded deques (``append`` and ``popleft`` are atomic in
CPython) and the consumer -- another thread, or (the node) the
``on_output`` hook on the Notifier's thread itself -- drains them with the
``take_*`` methods (``popleft`` one by one, so an item appended meanwhile is
kept for the next drain, never lost). A full queue drops its oldest item (``queue_overflow_*``
counted). :meth:`~CanBridgeCore.health` and :meth:`~CanBridgeCore.stale`
read counters (ints in dicts with fixed keys) without a lock: each value is
exact, the set may be a few frames apart from one another. ``health``
remembers what it reported (problems are what grew since the previous
call), so call it from one thread (the node's diagnostics timer). A
:class:`PulseBatch` is built on the Notifier's thread and queued whole.
:meth:`~CanBridgeCore.encode_request` (the encoder's AliveCounter) holds a
lock, so it may be called from any thread.
"""
from __future__ import annotations

import math
import time
from collections import deque
from typing import Callable, Deque, Dict, List, Mapping, NamedTuple, Optional, Tuple

import can

from backlash_common.can_codec import ALIVE_COUNTER_MODULUS as _ALIVE, DecodedFrame, FrameDecoder, PulseFrameStream
from backlash_common.sensor_timer import SensorTimer
from backlash_common.vehicle import Vehicle

from .can_request import RequestEncoder
from .counted_pulses import CountedPulseDecoder

__all__ = ['CanBridgeCore', 'Edge', 'PulseBatch', 'EcsSample', 'PedalSample', 'SENSOR_OF_FRAME', 'DEFAULT_EXPECTED',
           'RECEIVE_STAMPS', 'AUTO_STAMP_LEAD', 'AUTO_STAMP_AGE']

TWO_PI = 2.0 * math.pi
#: pulse frame name -> sensor name
SENSOR_OF_FRAME = {'ENGINE_PULSES': 'engine', 'WHEEL_PULSES': 'wheel', 'WHEEL2_PULSES': 'wheel2'}
#: frames that are stale from the start until they arrive (others only once seen)
DEFAULT_EXPECTED = ('ENGINE_PULSES', 'WHEEL_PULSES', 'ECS_TORQUE')
_RECEIVED = ('ENGINE_PULSES', 'WHEEL_PULSES', 'WHEEL2_PULSES', 'ECS_TORQUE', 'DRIVER_PEDAL')
_COUNTER_MOD = 1 << 32
#: receive-time policies (see the module docstring)
RECEIVE_STAMPS = ('interface', 'arrival', 'auto')
#: 'auto': an interface stamp later than now_ns() by more than this (s) is on another clock
AUTO_STAMP_LEAD = 0.05
#: 'auto': an interface stamp older than now_ns() by more than this (s) is on another clock (module docstring)
AUTO_STAMP_AGE = 60.0
#: a sample stamped at or before the previous one of its stream is stamped this much after it (ns)
_CLAMP_NS = 1000


class Edge(NamedTuple):
    """One stamped tooth edge: ``stamp_ns`` (ns, receive clock), ``angle`` (rad, cumulative),
    ``next_angle`` (rad: the next stamped edge's or, for the latest, the next real tooth's angle:
    ``EventPrefilter.edge``'s bound), ``tooth`` (-: the tooth index, missing teeth counted,
    ``angle = 2 pi tooth / N``: what ``PulseEvents.edge_teeth`` carries)."""

    stamp_ns: int
    angle: float
    next_angle: float
    tooth: int


class PulseBatch(NamedTuple):
    """The output of ``batch_frames`` accepted pulse frames of one sensor.

    ``stamp_ns`` (ns, receive clock): the time up to which the batch's edges are complete -- the send
    tick of the batch's last frame (:meth:`_PulseChain.cut`), at most its receive time; never before
    the previous batch's. (The receive time alone is later than
    the edges by the transport delay: a prefilter sampling its grid up to it extrapolated past the last
    edge by that delay, and the HIL size estimator's innovation on theta_m was 0.29 rad instead of
    0.02, its alpha_hat going to 0 on a loaded machine.) ``edges``: the
    :class:`Edge` of its frames, oldest first (none when the wheel stood or the decoder waits for the
    gap); ``edge_count`` (-): edges the sensor counted, cumulative over the bridge's run up to the last
    frame (``PulseFrameStream.edges``: edges unknown across a re-based stream are not in it, the
    unstamped ones are); ``frames`` (-): accepted frames in the batch.
    """

    stamp_ns: int
    edges: List[Edge]
    edge_count: int
    frames: int


class EcsSample(NamedTuple):
    """One ECS_TORQUE frame: ``counter`` (-, uint32: +1 per frame, lost frames included), ``stamp_ns``
    (ns, receive time), ``torque_request`` and ``engine_torque`` (Nm)."""

    counter: int
    stamp_ns: int
    torque_request: float
    engine_torque: float


class PedalSample(NamedTuple):
    """One DRIVER_PEDAL frame: ``stamp_ns`` (ns, receive time), ``pedal`` (-, 0 released .. 1 fully pressed)."""

    stamp_ns: int
    pedal: float


class _Queue:
    """A bounded deque with an overflow count (producer: one thread; consumer: one thread)."""

    __slots__ = ('items', 'maxlen', 'overflow')

    def __init__(self, maxlen: int):
        self.items: Deque = deque(maxlen=maxlen)
        self.maxlen = maxlen
        self.overflow = 0

    def put(self, item) -> None:
        if len(self.items) >= self.maxlen:
            self.overflow += 1          # deque(maxlen) drops the oldest
        self.items.append(item)

    def take(self) -> list:
        out = []
        pop = self.items.popleft
        try:
            for _ in range(len(self.items)):
                out.append(pop())
        except IndexError:              # only if items were dropped meanwhile
            pass
        return out


class _PulseChain:
    """SensorTimer -> PulseFrameStream -> CountedPulseDecoder -> edge queue of one pulse frame."""

    def __init__(self, sensor: str, teeth: int, missing: int, timer: SensorTimer, queue_size: int,
                 batch_frames: int = 0):
        self.sensor = sensor
        self.stream = PulseFrameStream(timer)
        self.decoder = CountedPulseDecoder(teeth, missing, sensor, 1e-6)
        self.per_rad = teeth / TWO_PI   # teeth per radian (N includes the missing teeth)
        self.queue = _Queue(queue_size)
        self.offset = 0.0               # rad added to the decoder's angles (after resets)
        self.last_angle: Optional[float] = None
        self.resets = 0
        self._stream_resyncs = 0
        self.batch_frames = int(batch_frames)
        self.frames = 0                 # accepted frames in the open batch
        self.pending: List[Edge] = []   # edges of the open batch
        self._put = self.pending.append if self.batch_frames else self.queue.put
        self.last_edge_us: Optional[int] = None   # raw LastEdgeTime of the latest frame with new edges
        self.last_stamp: Optional[int] = None     # receive-clock stamp of the latest edge returned (ns)
        self.batch_stamp = -1                      # stamp of the latest batch (ns)
        self.last_frame_ns = -1                    # receive time of the latest accepted frame (ns)
        self.last_counter = 0                      # its AliveCounter
        self.edges_behind_horizon = 0              # edges stamped before a published horizon: moved after it
        # the send tick of the latest frame, counted (cut): the timer's tick index of this stream's latest
        # sample, the send ticks since (the frames' AliveCounter steps) and the timer's restarts then
        self.sample_tick: Optional[int] = None
        self.ticks_since = 0
        self.sample_resets = 0

    def reset(self) -> None:
        self.decoder.reset()
        self.resets += 1
        if self.last_angle is not None:
            self.offset = TWO_PI * (math.floor(self.last_angle / TWO_PI) + 1)

    def feed(self, frame: DecodedFrame) -> bool:
        """One accepted frame of this sensor; True when something was queued (edges, or a batch)."""
        if not self.batch_frames:
            return self._decode(frame)
        stream = self.stream
        events = stream.events
        self._decode(frame)
        if stream.events != events:             # a new edge time: the timer has this frame's tick
            timer = stream.timer
            self.sample_tick, self.ticks_since, self.sample_resets = timer.tick_index, 0, timer.resets
        elif frame.resync:
            # after a silence (or an edge-count reference) the counter step is all that is known: the
            # fewest ticks it allows (never a horizon past the true send tick; frames held up and
            # delivered in a burst are in sequence, their receive times say nothing)
            self.ticks_since += (frame.alive_counter - self.last_counter) % _ALIVE or _ALIVE
        else:
            self.ticks_since += 1 + frame.lost_before
        self.frames += 1
        self.last_frame_ns = frame.timestamp_ns
        self.last_counter = frame.alive_counter
        if self.frames < self.batch_frames:
            return False
        self.cut()
        return True

    def cut(self) -> bool:
        """Close the open batch (if it has frames) and queue it; True if one was queued.

        Its stamp, the horizon up to which its edges are complete: the send tick of its last frame on
        the receive clock (a frame without a new edge says there was none up to then, so a slow or
        standing wheel's horizon moves on with its frames), at most the last frame's receive time
        ``r``, never before the stream's latest edge nor the previous batch's; ``r`` while the stream
        has had no edge (its timer no sample). The tick is counted, not guessed: the tick index of the
        stream's latest sample (:attr:`SensorTimer.tick_index`) plus the AliveCounter steps of the
        frames since (lost frames included; across a silence the fewest ticks the counter allows), so
        frames held up and delivered in a burst keep the ticks the ECU sent them at. (``r`` minus a
        5 ms margin broke on a burst: after a 58 ms stall of the vehicle side every edge of the held
        frames lay before it, 837 were moved, and the size estimate drifted from 0.028 to 0.0155 rad.
        Whole counter periods from the receive time step, :meth:`SensorTimer.tick_ns`, broke on a
        slow wheel's held frames without edges: a HIL run on a loaded machine moved 204 of 1759 wheel
        edges by up to 50 ms, and its bag's replay gave 0 rad for 0.029.)
        """
        if not self.frames:
            return False
        r = self.last_frame_ns
        horizon = r
        if self.last_stamp is not None:      # an edge came: the timer has a sample (and its tick model)
            timer = self.stream.timer
            if self.sample_tick is not None and timer.resets == self.sample_resets:
                tick = timer.tick_time_ns(self.sample_tick + self.ticks_since)
            else:                            # a shared timer restarted by another stream: from the receive time
                tick = timer.tick_ns(self.last_counter, r)
            horizon = min(r, max(tick, self.last_stamp))
        horizon = max(horizon, self.batch_stamp + 1)
        self.batch_stamp = horizon
        self.queue.put(PulseBatch(horizon, self.pending, self.stream.edges, self.frames))
        self.pending = []
        self._put = self.pending.append
        self.frames = 0
        return True

    def _decode(self, frame: DecodedFrame) -> bool:
        stream = self.stream
        event = stream.update(frame)
        if stream.resyncs != self._stream_resyncs:
            self._stream_resyncs = stream.resyncs
            self.reset()
        if event is None:
            return False
        self.last_edge_us = frame.signals['LastEdgeTime']
        dec = self.decoder
        backwards = dec.counters['count_backwards']
        out = dec.push(event.count, event.stamp_ns)
        if dec.counters['count_backwards'] != backwards:
            self.reset()
            return False
        if not out:
            return False
        off = self.offset
        put = self._put
        k = self.per_rad
        floor = self.batch_stamp
        if out[0][0] <= floor:
            # stamped before the horizon of a batch already out (a frame delayed past the margin, or the
            # timer's mapping error): the prefilter has sampled up to that horizon without it
            moved = []
            for t, a in out:
                floor = max(t, floor + 1)
                moved.append((floor, a))
            out = moved
            self.edges_behind_horizon += 1
        for i in range(len(out) - 1):
            a = out[i][1] + off
            put(Edge(out[i][0], a, out[i + 1][1] + off, round(a * k)))
        stamp, angle = out[-1]
        nxt = dec.next_angle
        put(Edge(stamp, angle + off, (nxt if nxt is not None else angle + dec.pitch) + off, round((angle + off) * k)))
        self.last_angle = angle + off
        self.last_stamp = stamp
        return True

    def timer_values(self) -> Dict[str, object]:
        """The SensorTimer's state for ``/diagnostics`` (keys without the sensor suffix)."""
        timer = self.stream.timer
        out: Dict[str, object] = {'timer_samples': timer.samples, 'timer_ready': timer.ready,
                                  'timer_late': timer.late}
        if self.last_edge_us is not None:
            raw = self.last_edge_us
            # receive clock minus ECU timer at the latest sample (ns): offset of the mapping
            out['timer_offset_ns'] = timer.to_receiver_ns(raw) - 1000 * timer.unwrap(raw)
            out['timer_drift_ppm'] = timer.drift * 1e6
            out['timer_uncertainty_us'] = timer.uncertainty_ns * 1e-3
        return out


class CanBridgeCore(can.Listener):
    """CAN frames of ``config/can/backlash.dbc`` <-> the bridge's samples (see the module docstring).

    Parameters
    ----------
    db : cantools.database.can.Database
        From :func:`~backlash_common.can_codec.load_dbc`.
    vehicle : Vehicle
        Tooth wheels (``engine_teeth``, ``engine_missing_teeth``, ``wheel_teeth``) and request limits
        (``u_min``, ``T_m_max``, Nm).
    now_ns : callable, optional
        The node clock (ns): stamps frames without an interface stamp, judges staleness.
        Default :func:`time.monotonic_ns`; see the time policy for mixing it with interface stamps.
    stale_after : float, optional
        A stream with no accepted frame for longer than this is stale (s), > 0. Default 0.05.
    shared_timer : bool, optional
        One :class:`SensorTimer` for all pulse frames instead of one per frame name. Default False.
    timer_options : mapping, optional
        Keyword arguments of every :class:`SensorTimer` (``min_delay_ns``, ``window_s``, ...).
    expected : tuple of str, optional
        Frames reported stale until they first arrive; other received frames (pedal, second
        wheel) are watched once seen. Default :data:`DEFAULT_EXPECTED`.
    queue_size : int, optional
        Items kept per output queue (-); the oldest is dropped when full. Default 10000.
    decoder_options : mapping, optional
        Keyword arguments of the :class:`FrameDecoder` (``max_counter_skip``, ...).
    batch_frames : int, optional
        0 (default): edges are queued one by one (:meth:`take_edges`); n >= 1: the edges of every n
        accepted frames of a sensor are queued as one :class:`PulseBatch` (:meth:`take_batches`).
    batch_on_ecs : bool, optional
        With ``batch_frames``: an ``ECS_TORQUE`` frame also closes every open batch, before its own
        sample is queued (default True). The vehicle side sends the ECS frame after the pulse frames
        of its millisecond, so each ECS sample (the control tick) is preceded by the pulses up to it,
        as the topic plant publishes them; ``batch_frames`` then only bounds a batch when no ECS frames
        come (listening to a sensor bus alone). Without it the batches run on their own 10-frame beat,
        and the estimates of a tick waited up to 9 ms for the next batch (the arbiter's deadline: in a
        HIL run 2020 of 2994 ticks hit it).
    receive_stamps : str, optional
        Receive-time policy, one of :data:`RECEIVE_STAMPS` (module docstring). Default ``'interface'``.
    on_output : callable, optional
        ``on_output(name)`` on the Notifier's thread after a frame queued something; ``name`` is the
        sensor (``'engine'``, ``'wheel'``, ``'wheel2'``), ``'ecs'`` or ``'pedal'``. It must be quick and
        must not raise (an exception is counted in ``handler_errors``).
    """

    def __init__(self, db, vehicle: Vehicle, *, now_ns: Callable[[], int] = time.monotonic_ns,
                 stale_after: float = 0.05, shared_timer: bool = False, timer_options: Optional[Mapping] = None,
                 expected: Tuple[str, ...] = DEFAULT_EXPECTED, queue_size: int = 10_000,
                 decoder_options: Optional[Mapping] = None, batch_frames: int = 0, batch_on_ecs: bool = True,
                 receive_stamps: str = 'interface',
                 on_output: Optional[Callable[[str], None]] = None):
        if not (math.isfinite(stale_after) and stale_after > 0):
            raise ValueError(f'stale_after must be a number > 0 s, got {stale_after!r}')
        if int(queue_size) < 1:
            raise ValueError(f'queue_size must be >= 1, got {queue_size!r}')
        if isinstance(batch_frames, bool) or not isinstance(batch_frames, int) or batch_frames < 0:
            raise ValueError(f'batch_frames must be an integer >= 0, got {batch_frames!r}')
        if receive_stamps not in RECEIVE_STAMPS:
            raise ValueError(f'receive_stamps must be one of {RECEIVE_STAMPS}, got {receive_stamps!r}')
        unknown = set(expected) - set(_RECEIVED)
        if unknown:
            raise ValueError(f'expected: unknown frame(s) {sorted(unknown)}; received frames are {_RECEIVED}')
        self.vehicle = vehicle
        self.now_ns = now_ns
        self.stale_after_ns = round(stale_after * 1e9)
        self.decoder = FrameDecoder(db, **dict(decoder_options or {}))
        present = {m.name for m in db.messages}
        opts = dict(timer_options or {})
        shared = SensorTimer(**opts) if shared_timer else None
        wheels = {'ENGINE_PULSES': (vehicle.engine_teeth, vehicle.engine_missing_teeth),
                  'WHEEL_PULSES': (vehicle.wheel_teeth, 0), 'WHEEL2_PULSES': (vehicle.wheel_teeth, 0)}
        self.chains: Dict[str, _PulseChain] = {
            SENSOR_OF_FRAME[name]: _PulseChain(SENSOR_OF_FRAME[name], teeth, missing,
                                               shared if shared is not None else SensorTimer(**opts), queue_size,
                                               batch_frames)
            for name, (teeth, missing) in wheels.items() if name in present}
        self.batch_frames = batch_frames
        self.batch_on_ecs = bool(batch_on_ecs) and batch_frames > 0
        self.receive_stamps = receive_stamps
        self.on_output = on_output
        self._stamp_lead = AUTO_STAMP_LEAD
        self._stamp_age = AUTO_STAMP_AGE
        self._ecs = _Queue(queue_size)
        self._pedal = _Queue(queue_size)
        self._ecs_counter: Optional[int] = None
        #: the last stamp out of the ECS and pedal streams (ns; None: none yet)
        self._last_stamp: Dict[str, Optional[int]] = {'ecs': None, 'pedal': None}
        #: frame name -> (output name, handler returning True when it queued something)
        self._handlers: Dict[str, Tuple[str, Callable[[DecodedFrame], bool]]] = {
            name: (sensor, self.chains[sensor].feed) for name, sensor in SENSOR_OF_FRAME.items()
            if sensor in self.chains}
        self._handlers.update({'ECS_TORQUE': ('ecs', self._on_ecs), 'DRIVER_PEDAL': ('pedal', self._on_pedal)})
        self.expected = tuple(expected)
        #: now_ns() at the arrival of the last accepted frame of each name (None: never)
        self.last_ns: Dict[str, Optional[int]] = {name: None for name in _RECEIVED}
        #: bus errors (on_error), handler exceptions, ignored frames; the request outcomes (``requests_encoded``,
        #: ``requests_saturated``, ``requests_refused``) are added by the :class:`RequestEncoder` below
        self.counters: Dict[str, int] = {k: 0 for k in (
            'bus_errors', 'handler_errors', 'ignored_frames', 'pedal_out_of_range', 'restamped_frames',
            'stamps_clamped_ecs', 'stamps_clamped_pedal')}
        self.last_bus_error = ''
        self.last_handler_error = ''
        self._reported: Dict[str, float] = {}
        self._request = RequestEncoder(db, vehicle, self.counters)

    # ------------------------------------------------------------------ can.Listener (Notifier thread)
    def on_message_received(self, msg: can.Message) -> None:
        """Check, decode and queue one received frame; never raises (a bug is counted in ``handler_errors``).

        Parameters
        ----------
        msg : can.Message
            A frame from the bus; ``timestamp`` (s) the interface's receive time, 0 if none (then
            set here to ``now_ns()``; see ``receive_stamps`` for the other policies).
        """
        try:
            arrival = self.now_ns()                      # one clock read per frame: stamp and staleness
            policy = self.receive_stamps
            if policy == 'interface':
                if not msg.timestamp > 0:
                    msg.timestamp = arrival * 1e-9
            else:
                now = arrival * 1e-9
                stamp = msg.timestamp
                if policy == 'arrival' or not now - self._stamp_age <= stamp <= now + self._stamp_lead:
                    if policy == 'auto':
                        self.counters['restamped_frames'] += 1
                    msg.timestamp = now
            frame = self.decoder.decode(msg)
            if frame is None:
                return
            self.last_ns[frame.name] = arrival
            entry = self._handlers.get(frame.name)
            if entry is None:
                self.counters['ignored_frames'] += 1     # e.g. our own TORQUE_REQUEST echoed
            elif entry[1](frame) and self.on_output is not None:
                self.on_output(entry[0])
        except Exception as exc:  # noqa: BLE001 - the Notifier thread must survive any frame
            self.counters['handler_errors'] += 1
            self.last_handler_error = f'{type(exc).__name__}: {exc}'

    def on_error(self, exc: Exception) -> None:
        """A bus error from the Notifier (``bus.recv`` raised): counted, its text kept; the Notifier goes on."""
        self.counters['bus_errors'] += 1
        self.last_bus_error = f'{type(exc).__name__}: {exc}'

    def stop(self) -> None:
        """Nothing to release (the node owns the bus and the Notifier)."""

    def _on_ecs(self, frame: DecodedFrame) -> bool:
        # the counter continues the frames' AliveCounter (c = AliveCounter mod 16), lost frames
        # included: a request answering sample c goes out with AliveCounter c mod 16, so the
        # vehicle side (and a bus monitor) can tell which sample it answers
        c = self._ecs_counter
        alive = frame.alive_counter
        if c is None:
            c = alive
        else:
            c += 1 + frame.lost_before
            c = (c + (alive - c) % _ALIVE) % _COUNTER_MOD
        self._ecs_counter = c
        if self.batch_on_ecs:
            # the pulses up to this tick go out before it (module docstring, ``batch_on_ecs``)
            on_output = self.on_output
            for sensor, chain in self.chains.items():
                if chain.cut() and on_output is not None:
                    on_output(sensor)
        s = frame.signals
        self._ecs.put(EcsSample(c, self._increasing('ecs', frame.timestamp), s['TorqueRequest'], s['EngineTorque']))
        return True

    def _increasing(self, stream: str, timestamp: float) -> int:
        """``timestamp`` (s) in ns, clamped to just after the previous stamp of ``stream`` (module docstring)."""
        stamp = round(timestamp * 1e9)
        last = self._last_stamp[stream]
        if last is not None and stamp <= last:
            stamp = last + _CLAMP_NS
            self.counters['stamps_clamped_' + stream] += 1
        self._last_stamp[stream] = stamp
        return stamp

    def _on_pedal(self, frame: DecodedFrame) -> bool:
        pedal = frame.signals['PedalPosition'] / 100.0
        if not 0.0 <= pedal <= 1.0:              # 10 bits reach 102.3 %: corrupted, not a pedal
            self.counters['pedal_out_of_range'] += 1
            return False
        self._pedal.put(PedalSample(self._increasing('pedal', frame.timestamp), pedal))
        return True

    # ------------------------------------------------------------------ outputs (node thread)
    def take_edges(self, sensor: str) -> List[Edge]:
        """The stamped edges of ``sensor`` (``'engine'``, ``'wheel'``, ``'wheel2'``) since the last call, oldest first.

        Raises
        ------
        KeyError
            Unknown sensor (or ``'wheel2'`` with a DBC without ``WHEEL2_PULSES``).
        RuntimeError
            The core batches its edges (``batch_frames`` > 0): use :meth:`take_batches`.
        """
        if self.batch_frames:
            raise RuntimeError('CanBridgeCore: edges are batched (batch_frames > 0): use take_batches')
        return self._chain(sensor).queue.take()

    def take_batches(self, sensor: str) -> List[PulseBatch]:
        """The pulse batches of ``sensor`` completed since the last call, oldest first.

        Raises
        ------
        KeyError
            Unknown sensor.
        RuntimeError
            The core queues single edges (``batch_frames`` 0): use :meth:`take_edges`.
        """
        if not self.batch_frames:
            raise RuntimeError('CanBridgeCore: edges are not batched (batch_frames 0): use take_edges')
        return self._chain(sensor).queue.take()

    def _chain(self, sensor: str) -> _PulseChain:
        try:
            return self.chains[sensor]
        except KeyError:
            raise KeyError(f'unknown sensor {sensor!r}; the bridge has {sorted(self.chains)}') from None

    def take_ecs(self) -> List[EcsSample]:
        """The ECS samples received since the last call, oldest first."""
        return self._ecs.take()

    def take_pedal(self) -> List[PedalSample]:
        """The pedal samples received since the last call, oldest first."""
        return self._pedal.take()

    # ------------------------------------------------------------------ request (any thread)
    def encode_request(self, u: float, mode: int, counter: Optional[int] = None) -> Optional[can.Message]:
        """A ``TORQUE_REQUEST`` frame for ``u`` (Nm), saturated to the vehicle's limits; None when refused.

        See :meth:`~.can_request.RequestEncoder.encode`; the outcomes count in :attr:`counters`.
        """
        return self._request.encode(u, mode, counter)

    # ------------------------------------------------------------------ diagnostics (the node's thread)
    def stale(self, now_ns: Optional[int] = None) -> Dict[str, bool]:
        """Per watched frame name: no accepted frame for longer than ``stale_after``.

        Parameters
        ----------
        now_ns : int, optional
            The time to judge at (ns, the ``now_ns`` clock); default ``now_ns()``.

        Returns
        -------
        dict of str to bool
            The expected frames (stale until their first frame) and every other frame seen once.
        """
        now = self.now_ns() if now_ns is None else int(now_ns)
        out = {}
        for name, last in self.last_ns.items():
            if last is None:
                if name in self.expected:
                    out[name] = True
            else:
                out[name] = now - last > self.stale_after_ns
        return out

    def health(self, now_ns: Optional[int] = None) -> Tuple[Dict[str, object], List[str]]:
        """What ``/diagnostics`` reports: the counters (cumulative) and the problems.

        Parameters
        ----------
        now_ns : int, optional
            Time for the staleness check (ns); default ``now_ns()``.

        Returns
        -------
        values : dict
            ``rejected_<reason>`` (decoder rejects, every reason), ``accepted_<FRAME>``,
            ``lost_<FRAME>`` (frames missing from the accepted stream), ``resyncs_<FRAME>`` (decoder
            re-references), ``stale_<FRAME>`` (bool), per sensor ``timer_resets_<s>``,
            ``stream_resyncs_<s>``, ``decoder_resets_<s>``, ``edges_<s>``, ``unstamped_edges_<s>``,
            ``edges_behind_horizon_<s>`` (frames whose edges were stamped before a batch stamp already
            out, moved just after it), ``queue_overflow_<s|ecs|pedal>``, the sensor timer's
            ``timer_samples_<s>``, ``timer_ready_<s>``,
            ``timer_late_<s>`` and, once it has a sample, ``timer_offset_ns_<s>`` (receive clock minus ECU
            timer, ns), ``timer_drift_ppm_<s>``, ``timer_uncertainty_us_<s>``; and ``bus_errors``, ``last_bus_error``,
            ``handler_errors``, ``last_handler_error``, ``ignored_frames``, ``pedal_out_of_range``,
            ``requests_encoded``, ``requests_saturated``, ``requests_refused``, ``restamped_frames``,
            ``stamps_clamped_ecs``, ``stamps_clamped_pedal``.
        problems : list of str
            One line per stale stream, and per counter of trouble (rejects, losses, resets, bus and
            handler errors, overflows, refused requests) that grew since the previous call.
        """
        return _health(self, now_ns)


_TROUBLE = ('rejected_', 'lost_', 'timer_resets_', 'stream_resyncs_', 'decoder_resets_', 'queue_overflow_',
            'edges_behind_horizon_',
            'bus_errors', 'handler_errors', 'pedal_out_of_range', 'requests_refused', 'requests_saturated',
            'stamps_clamped_')


def _health(core: CanBridgeCore, now_ns: Optional[int]) -> Tuple[Dict[str, object], List[str]]:
    """:meth:`CanBridgeCore.health` (a function to keep the class short)."""
    dec = core.decoder
    values: Dict[str, object] = {f'rejected_{k}': v for k, v in dec.counters.items()}
    for name in _RECEIVED:
        if name in dec.accepted:
            values[f'accepted_{name}'] = dec.accepted[name]
            values[f'lost_{name}'] = dec.lost_frames[name]
            values[f'resyncs_{name}'] = dec.resyncs[name]
    stale = core.stale(now_ns)
    values.update({f'stale_{name}': flag for name, flag in stale.items()})
    for sensor, chain in core.chains.items():
        values[f'timer_resets_{sensor}'] = chain.stream.timer.resets
        values[f'stream_resyncs_{sensor}'] = chain.stream.resyncs
        values[f'decoder_resets_{sensor}'] = chain.resets
        values[f'edges_{sensor}'] = chain.decoder.counters['accepted']
        values[f'unstamped_edges_{sensor}'] = chain.stream.unstamped
        values[f'queue_overflow_{sensor}'] = chain.queue.overflow
        values[f'edges_behind_horizon_{sensor}'] = chain.edges_behind_horizon
        values.update({f'{k}_{sensor}': v for k, v in chain.timer_values().items()})
    values['queue_overflow_ecs'] = core._ecs.overflow
    values['queue_overflow_pedal'] = core._pedal.overflow
    values.update(core.counters)
    values['last_bus_error'] = core.last_bus_error
    values['last_handler_error'] = core.last_handler_error
    problems = [f'{name}: stale (no valid frame for more than {core.stale_after_ns / 1e6:g} ms)'
                for name, flag in stale.items() if flag]
    for key, value in values.items():
        if key.startswith(_TROUBLE) and isinstance(value, int) and not isinstance(value, bool):
            grown = value - core._reported.get(key, 0)
            if grown > 0:
                text = f'{key}: +{grown} (total {value})'
                if key == 'bus_errors':
                    text += f', last: {core.last_bus_error}'
                elif key == 'handler_errors':
                    text += f', last: {core.last_handler_error}'
                problems.append(text)
            core._reported[key] = value
    return values, problems
