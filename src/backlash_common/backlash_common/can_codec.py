"""CAN frames of the vehicle contract: DBC, CRC, encoder, checked decoder, sensor time (ROS-free).

The frames are those of ``config/can/backlash.dbc`` (issue 11, section 1):
standard 11-bit ids, 8 data bytes, Intel (little-endian) byte order, and on
every frame ``AliveCounter`` (bits 48-51, +1 mod 16 per frame of an id) and
``CRC`` (bits 56-63, CRC-8 SAE J1850 over bytes 0-6).

- :func:`crc8_sae_j1850` -- the frame CRC (table-driven; the bitwise
  reference is :func:`crc8_sae_j1850_bitwise`);
- :func:`load_dbc` -- the DBC through cantools, checked against the
  contract (ids, lengths, byte order, counter and CRC positions);
- :class:`FrameEncoder` -- physical values -> :class:`can.Message`, counter
  and CRC filled in, out-of-range values refused;
- :class:`FrameDecoder` -- :class:`can.Message` -> :class:`DecodedFrame` or
  ``None``, every rejected frame counted by reason (``counters``);
- :class:`SensorTimer` (in :mod:`backlash_common.sensor_timer`, re-exported
  here) -- the sensor ECU's free-running 32-bit microsecond timer mapped
  onto the receiver's clock (unwrap, offset and drift; with the frame
  counters, the 1 ms send tick separates the edge-to-tick wait from the bus
  delay);
- :class:`PulseFrameStream` -- successive pulse frames -> (edges, stamp of
  the latest edge) for the event-based prefilter.

cantools is used to read (and check) the DBC only. Encoding and decoding
use shift and mask operations precomputed from the DBC's signal layout
(little-endian integers), on the payload read once as a 64-bit integer
that the CRC and counter checks need anyway: an accepted frame, checks
included, costs about what ``cantools.database.Message.decode`` alone does
(~2 us here), 1 % of a core at 4000 frames/s. Nothing here builds a bus:
the caller owns it.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Dict, Mapping, NamedTuple, Optional, Tuple, Union

import can

from .sensor_timer import SensorTimer

__all__ = ['crc8_sae_j1850', 'crc8_sae_j1850_bitwise', 'load_dbc', 'default_dbc_path', 'FrameEncoder',
           'FrameDecoder', 'DecodedFrame', 'SensorTimer', 'PulseFrameStream', 'PulseEvent',
           'PULSE_FRAMES', 'REJECT_REASONS', 'DEFAULT_MAX_EDGES_PER_FRAME', 'ALIVE_COUNTER_MODULUS']

#: frames whose payload is (EdgeCount, LastEdgeTime) of a tooth wheel
PULSE_FRAMES = ('ENGINE_PULSES', 'WHEEL_PULSES', 'WHEEL2_PULSES')

#: keys of :attr:`FrameDecoder.counters`, one per reason a frame is rejected
REJECT_REASONS = ('error_frame', 'remote_frame', 'extended_id', 'fd_frame', 'unknown_id', 'bad_length',
                  'bad_crc', 'duplicate', 'counter_sequence', 'edge_jump')

#: Largest plausible number of tooth edges in one 1 ms pulse frame. The
#: engine wheel gives 58 edges per revolution (60 teeth, 2 missing): at
#: 8000 rpm that is 133 rev/s * 58 = 7733 edges/s, 7.7 per frame; the
#: driven wheel (48 edges/rev, r = 0.33 m) at 250 km/h turns 33.5 rev/s,
#: 1.6 edges per frame. The ECU's 1 ms send tick may jitter, so one frame
#: can cover a little more than 1 ms: twice the engine's worst case.
DEFAULT_MAX_EDGES_PER_FRAME = 16

# The contract of issue 11, section 1: frame -> (id, {signal: (start bit, length, signed, scale)}).
_TRAILER = {'AliveCounter': (48, 4, False, 1.0), 'CRC': (56, 8, False, 1.0)}
_PULSE = {'EdgeCount': (0, 16, False, 1.0), 'LastEdgeTime': (16, 32, False, 1.0), **_TRAILER}
_CONTRACT = {
    'ENGINE_PULSES': (0x100, _PULSE),
    'WHEEL_PULSES': (0x101, _PULSE),
    'WHEEL2_PULSES': (0x102, _PULSE),
    'ECS_TORQUE': (0x110, {'TorqueRequest': (0, 16, True, 0.1), 'EngineTorque': (16, 16, True, 0.1), **_TRAILER}),
    'TORQUE_REQUEST': (0x120, {'TorqueRequest': (0, 16, True, 0.1), 'ControllerMode': (16, 4, False, 1.0),
                               **_TRAILER}),
    'DRIVER_PEDAL': (0x130, {'PedalPosition': (0, 10, False, 0.1), **_TRAILER}),
}
_OPTIONAL_FRAMES = ('WHEEL2_PULSES',)
_FRAME_LENGTH = 8
#: values of the 4-bit AliveCounter (it steps +1 mod 16 per frame of an id)
ALIVE_COUNTER_MODULUS = 16
_COUNTER_MASK = ALIVE_COUNTER_MODULUS - 1


# --------------------------------------------------------------------------
# CRC-8 SAE J1850
# --------------------------------------------------------------------------
def crc8_sae_j1850_bitwise(data: bytes) -> int:
    """CRC-8 SAE J1850, bit by bit (the reference for the table version).

    Polynomial 0x1D, initial value 0xFF, final xor 0xFF, no reflection.

    Parameters
    ----------
    data : bytes
        The bytes to check (for a frame: bytes 0-6).

    Returns
    -------
    int
        The CRC, 0-255. ``crc8_sae_j1850_bitwise(b'123456789') == 0x4B``.
    """
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def _crc_table() -> Tuple[int, ...]:
    table = []
    for value in range(256):
        crc = value
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xor-out 0xFF, not reflected), table-driven.

    Parameters
    ----------
    data : bytes
        The bytes to check (for a frame: bytes 0-6).

    Returns
    -------
    int
        The CRC, 0-255; equal to :func:`crc8_sae_j1850_bitwise`.
    """
    crc = 0xFF
    table = _CRC_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ 0xFF


# --------------------------------------------------------------------------
# DBC
# --------------------------------------------------------------------------
def default_dbc_path() -> Path:
    """``config_dir() / 'can' / 'backlash.dbc'``."""
    from .vehicle import config_dir
    return config_dir() / 'can' / 'backlash.dbc'


def load_dbc(path: Union[str, Path, None] = None):
    """Load the DBC with cantools and check it against the frame contract.

    Parameters
    ----------
    path : str or Path, optional
        The DBC file; default :func:`default_dbc_path`.

    Returns
    -------
    cantools.database.can.Database
        The database (strict loading: overlapping signals are refused).

    Raises
    ------
    ValueError
        The file is missing, does not parse, or a frame of the contract is
        missing or laid out differently (id, 8 bytes, standard id, Intel
        byte order, signal position, length, signedness or scale); the
        message names the file.
    """
    import cantools
    path = Path(path) if path is not None else default_dbc_path()
    try:
        db = cantools.database.load_file(str(path), database_format='dbc', strict=True)
    except FileNotFoundError as exc:
        raise ValueError(f'{path}: no such DBC file') from exc
    except Exception as exc:  # noqa: BLE001 - cantools raises many types
        raise ValueError(f'{path}: not a valid DBC file: {exc}') from exc
    problems = []
    for name, (frame_id, signals) in _CONTRACT.items():
        try:
            msg = db.get_message_by_name(name)
        except KeyError:
            if name not in _OPTIONAL_FRAMES:
                problems.append(f'frame {name} missing')
            continue
        if msg.frame_id != frame_id or msg.is_extended_frame or msg.length != _FRAME_LENGTH:
            problems.append(f'{name}: expected standard id 0x{frame_id:03X} and 8 bytes, got '
                            f'0x{msg.frame_id:X} {"extended" if msg.is_extended_frame else "standard"} '
                            f'{msg.length} bytes')
        for sig_name, (start, length, signed, scale) in signals.items():
            try:
                sig = msg.get_signal_by_name(sig_name)
            except KeyError:
                problems.append(f'{name}: signal {sig_name} missing')
                continue
            got = (sig.start, sig.length, sig.is_signed, float(sig.scale), sig.byte_order, sig.is_float)
            want = (start, length, signed, scale, 'little_endian', False)
            if got != want or sig.offset != 0:
                problems.append(f'{name}.{sig_name}: (start, length, signed, scale, byte order, float) = {got}, '
                                f'offset {sig.offset}; the contract is {want}, offset 0')
    for msg in db.messages:
        if msg.name not in _CONTRACT:
            problems.append(f'frame {msg.name} (0x{msg.frame_id:X}) is not part of the contract')
    if problems:
        raise ValueError(f'{path}: DBC does not match the frame contract (issue 11): ' + '; '.join(problems))
    return db


class _Signal(NamedTuple):
    name: str
    start: int          # bit position of the LSB in the little-endian 64-bit payload
    mask: int           # (1 << length) - 1
    sign_bit: int       # 1 << (length - 1) for signed signals, else 0
    scale: float
    offset: float
    minimum: float      # physical
    maximum: float      # physical
    integer: bool       # scale 1 and offset 0: the physical value is an int
    unit: str


class _Frame(NamedTuple):
    name: str
    frame_id: int
    signals: Tuple[_Signal, ...]   # without AliveCounter and CRC
    pulse: bool
    cycle_s: Optional[float]       # GenMsgCycleTime (s), None when absent


def _layouts(db) -> Dict[str, _Frame]:
    """The shift/mask layout of every frame of a checked database (:func:`load_dbc`)."""
    frames = {}
    for msg in db.messages:
        signals = []
        for sig in msg.signals:
            if sig.name in _TRAILER:
                continue
            lo_raw = -(1 << (sig.length - 1)) if sig.is_signed else 0
            hi_raw = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
            lo = lo_raw * sig.scale + sig.offset if sig.minimum is None else sig.minimum
            hi = hi_raw * sig.scale + sig.offset if sig.maximum is None else sig.maximum
            integer = sig.scale == 1 and sig.offset == 0
            signals.append(_Signal(sig.name, sig.start, (1 << sig.length) - 1,
                                   (1 << (sig.length - 1)) if sig.is_signed else 0,
                                   float(sig.scale), float(sig.offset), lo, hi, integer, sig.unit or ''))
        cycle = msg.cycle_time / 1000.0 if msg.cycle_time else None
        frames[msg.name] = _Frame(msg.name, msg.frame_id, tuple(signals), msg.name in PULSE_FRAMES, cycle)
    return frames


# --------------------------------------------------------------------------
# Encoder
# --------------------------------------------------------------------------
class FrameEncoder:
    """Physical values -> CAN frames of the DBC, with AliveCounter and CRC.

    Parameters
    ----------
    db : cantools.database.can.Database
        From :func:`load_dbc`.

    Notes
    -----
    The AliveCounter of each frame name starts at 0 and steps +1 mod 16 per
    encoded frame. Values are rounded to the signal's resolution (0.1 Nm,
    0.1 %); a value outside the signal's DBC range, not finite, or not an
    integer for an integer signal is refused. A wrapping signal
    (``EdgeCount``, ``LastEdgeTime``) must be wrapped by the caller
    (``count % 65536``, ``us % 2**32``).
    """

    def __init__(self, db):
        self._frames = _layouts(db)
        self._counters: Dict[str, int] = {name: 0 for name in self._frames}

    def encode(self, name: str, signals: Mapping[str, float], *, timestamp: float = 0.0,
               alive_counter: Optional[int] = None) -> can.Message:
        """One frame.

        Parameters
        ----------
        name : str
            Frame name of the DBC (``'ECS_TORQUE'``, ...).
        signals : mapping of str to float
            Every signal of the frame except AliveCounter and CRC, physical
            values in the DBC's units (Nm, %, edges, us).
        timestamp : float, optional
            ``can.Message.timestamp`` (s); 0 by default.
        alive_counter : int, optional
            Send this counter (0-15) instead of the next one (fault
            injection, tests); the frame's counter sequence continues from it.

        Returns
        -------
        can.Message
            Standard id, 8 data bytes, counter and CRC filled in.

        Raises
        ------
        ValueError
            Unknown frame, a signal missing or unknown, or a value out of range
            (the message names the frame and the signal).
        """
        frame = self._frames.get(name)
        if frame is None:
            raise ValueError(f'unknown CAN frame {name!r}; the DBC has {sorted(self._frames)}')
        unknown = set(signals) - {s.name for s in frame.signals}
        if unknown:
            raise ValueError(f'{name}: unknown signal(s) {sorted(unknown)} (AliveCounter and CRC are filled in '
                             f'by the encoder); the frame has {[s.name for s in frame.signals]}')
        payload = 0
        for sig in frame.signals:
            try:
                value = signals[sig.name]
            except KeyError:
                raise ValueError(f'{name}: signal {sig.name} missing') from None
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise ValueError(f'{name}.{sig.name}: {value!r} is not a number') from None
            if not math.isfinite(value) or not sig.minimum <= value <= sig.maximum:
                raise ValueError(f'{name}.{sig.name}: {value} outside [{sig.minimum}, {sig.maximum}] {sig.unit}')
            if sig.integer and value != int(value):
                raise ValueError(f'{name}.{sig.name}: {value} is not an integer')
            raw = round((value - sig.offset) / sig.scale)
            payload |= (raw & sig.mask) << sig.start
        if alive_counter is None:
            counter = self._counters[name]
        elif isinstance(alive_counter, int) and 0 <= alive_counter <= _COUNTER_MASK:
            counter = alive_counter
        else:
            raise ValueError(f'{name}.AliveCounter: {alive_counter!r} outside [0, 15]')
        self._counters[name] = (counter + 1) & _COUNTER_MASK
        payload |= counter << 48
        data = bytearray(payload.to_bytes(8, 'little'))
        data[7] = crc8_sae_j1850(data[:7])
        return can.Message(arbitration_id=frame.frame_id, data=data, is_extended_id=False, dlc=_FRAME_LENGTH,
                           timestamp=timestamp)


# --------------------------------------------------------------------------
# Decoder
# --------------------------------------------------------------------------
#: cycles after a silence during which frames that come faster than the cycle are taken back from the
#: frames counted lost for it (FrameDecoder._catch_up); 1000: 1 s of the 1 ms pulse frames
CATCH_UP_CYCLES = 1000


@dataclasses.dataclass(slots=True)
class DecodedFrame:
    """One accepted frame (a plain slotted record: frozen would cost 0.7 us per frame).

    Attributes
    ----------
    name : str
        Frame name of the DBC.
    signals : dict of str to float
        Physical values (Nm, %, edges, us); integer signals as int.
    timestamp : float
        Receive time ``msg.timestamp`` (s, the bus interface's clock).
    alive_counter : int
        The frame's AliveCounter, 0-15.
    lost_before : int
        Frames of this id missing right before this one (counter skip, or
        estimated from the receive time after a silence).
    resync : bool
        The decoder took this frame as a new reference (first frame of the
        id, after a silence, or after persistent edge-count jumps): the
        AliveCounter step to the previous accepted frame is not known.
    edges_known : bool
        A pulse frame's EdgeCount step to the previous accepted frame of its
        id is known: always without ``resync``; after a silence when the step
        is one the wheel can make in that time (at most ``max_edges_per_frame``
        per elapsed cycle, and fewer than the 65536 of a wrap), the sensor
        ECU's timer having moved on by no more than the silence: the frames
        were lost, the count goes on. False on the first frame of an id and
        after an edge-jump reference.
    """

    name: str
    signals: Dict[str, float]
    timestamp: float
    alive_counter: int
    lost_before: int = 0
    resync: bool = False
    edges_known: bool = True

    @property
    def timestamp_ns(self) -> int:
        """Receive time in integer ns."""
        return round(self.timestamp * 1e9)


class _StreamState:
    __slots__ = ('counter', 'edges', 'stamp', 'jumps', 'edge_time', 'k', 't0', 'held', 'ref', 'until')

    def __init__(self, counter: int, edges: int, stamp: float, edge_time: int = 0):
        self.counter = counter
        self.edges = edges
        self.stamp = stamp
        self.jumps = 0
        self.edge_time = edge_time
        # the catch-up after silences (FrameDecoder._catch_up): send ticks counted since the reference
        # (silences as counted lost), its receive time, frames counted lost that a catch-up may still
        # take back, the ticks' lead over the receive time before the silences, the end of the watch (s)
        self.k = 0
        self.t0 = stamp
        self.held = 0
        self.ref = 0.0
        self.until = 0.0


class FrameDecoder:
    """CAN frames -> physical values, rejecting every frame that fails a check.

    Parameters
    ----------
    db : cantools.database.can.Database
        From :func:`load_dbc`.
    max_edges_per_frame : int or mapping of str to int, optional
        Largest EdgeCount step per elapsed frame of a pulse frame (per frame
        name if a mapping); default :data:`DEFAULT_MAX_EDGES_PER_FRAME`.
    max_counter_skip : int, optional
        Largest number of frames that may be lost between two accepted frames
        of an id (counter step ``1 + max_counter_skip``); a larger step (which
        mod 16 is also what a late, out-of-order frame looks like) is rejected
        as ``counter_sequence``. Default 7.
    resync_cycles : float, optional
        A frame received more than this many cycle times (GenMsgCycleTime)
        after the last accepted frame of its id starts a new reference
        (``resync``): after a silence of more than 16 cycles the 4-bit counter
        may have wrapped and says nothing. Default 16 (a shorter gap is left
        to the counter, so a receive-delay spike does not break the stream).
    edge_resync : int, optional
        After this many consecutive ``edge_jump`` rejects of an id the next
        such frame is accepted as a new reference (the sensor ECU restarted,
        or the reference was bad). Default 3.

    Notes
    -----
    Checks, in order; the first that fails rejects the frame, counts it once
    in ``counters[reason]`` (:data:`REJECT_REASONS`) and returns ``None``:
    error frame, remote frame, extended id, CAN FD frame, unknown id, dlc or
    data length other than 8, bad CRC, a repeated AliveCounter
    (``duplicate``), a counter step above ``1 + max_counter_skip``
    (``counter_sequence``), and for pulse frames more edges since the last
    accepted frame than ``max_edges_per_frame`` times the frames elapsed
    (``edge_jump``; EdgeCount wraps 65535 -> 0, so a count that runs back
    is a jump of nearly 65536).

    Counter policy (as an AUTOSAR E2E receiver): the first frame of an id
    sets the reference; a step of +1 mod 16 is in sequence; a step of 2 to
    ``1 + max_counter_skip`` means ``step - 1`` frames were lost: the frame
    is accepted and the loss added to ``lost_frames[name]``. A rejected frame
    never moves the reference, so it is also counted as lost by the next
    accepted frame: ``lost_frames`` counts the frames missing from the
    accepted stream, whatever the cause. A stream whose counter restarted
    elsewhere re-enters the window within 8 frames. After a silence
    (``resync_cycles``) the lost frames are estimated from its length; frames
    that then come faster than the cycle were held up, not lost, and are taken
    back (:meth:`_catch_up`).
    """

    def __init__(self, db, max_edges_per_frame: Union[int, Mapping[str, int]] = DEFAULT_MAX_EDGES_PER_FRAME,
                 max_counter_skip: int = 7, resync_cycles: float = 16.0, edge_resync: int = 3):
        if not 0 <= int(max_counter_skip) <= 14:
            raise ValueError(f'max_counter_skip {max_counter_skip} outside [0, 14]')
        layouts = _layouts(db)
        self._by_id: Dict[int, _Frame] = {f.frame_id: f for f in layouts.values()}
        if isinstance(max_edges_per_frame, Mapping):
            self._max_edges = {n: int(max_edges_per_frame.get(n, DEFAULT_MAX_EDGES_PER_FRAME)) for n in layouts}
        else:
            self._max_edges = {n: int(max_edges_per_frame) for n in layouts}
        self._max_step = int(max_counter_skip) + 1
        self._resync_cycles = float(resync_cycles)
        self._edge_resync = int(edge_resync)
        self._state: Dict[int, _StreamState] = {}
        #: rejected frames by reason (every key of REJECT_REASONS present)
        self.counters: Dict[str, int] = {reason: 0 for reason in REJECT_REASONS}
        #: frames missing from the accepted stream, by frame name
        self.lost_frames: Dict[str, int] = {name: 0 for name in layouts}
        #: accepted frames by frame name
        self.accepted: Dict[str, int] = {name: 0 for name in layouts}
        #: new references taken (first frame, silence, edge resync), by frame name
        self.resyncs: Dict[str, int] = {name: 0 for name in layouts}

    def reset(self) -> None:
        """Forget every stream's reference (the counters are kept)."""
        self._state.clear()

    def _delayed(self, state: _StreamState, edges: int, edge_time: int, cycle_s: float) -> bool:
        """A pulse frame received after a silence that the sensor ECU's own timer says was short.

        New edges whose latest is less than ``resync_cycles`` cycles of ECU time after the previous
        frame's: the frames were held up on the way (a stalled receiver or relay delivers them in a
        burst), none lost in numbers the counter cannot tell, so the stream goes on (before, every such
        delay re-based it, and the 60-2 decoder behind it lost its gap phase for the rest of a drive).
        """
        if (edges - state.edges) & 0xFFFF == 0:
            return False                     # no new edge: the ECU time says nothing
        dt_us = (edge_time - state.edge_time) & 0xFFFFFFFF
        return dt_us < self._resync_cycles * cycle_s * 1e6

    def _count_goes_on(self, frame, state: _StreamState, edges: int, edge_time: int, stamp: float) -> bool:
        """After a silence: the EdgeCount step is one the wheel can have made in it (``edges_known``)."""
        cycles = (stamp - state.stamp) / frame.cycle_s + 1.0
        limit = self._max_edges[frame.name] * cycles
        step = (edges - state.edges) & 0xFFFF
        if limit >= 65536 or step > limit:
            return False                     # a wrap may hide in it, or more than the wheel can turn
        if step == 0:
            return True
        dt_us = (edge_time - state.edge_time) & 0xFFFFFFFF
        return dt_us <= cycles * frame.cycle_s * 1e6   # the ECU's timer went on by no more than the silence

    def _catch_up(self, frame, state: _StreamState, stamp: float) -> None:
        """After silences counted lost: frames that come faster than the cycle were held up, not lost.

        A silence's frames are counted lost from its length (as the counter allows). A stalled sender,
        relay or receiver then delivers what it held in a burst: the counted send ticks run ahead of
        the receive time by more than they did before the silence, and each tick of that lead takes
        back a frame from ``lost_frames`` (at most those counted for the silences), while within
        :data:`CATCH_UP_CYCLES` cycles of the latest silence. (A HIL run on a loaded machine: every
        frame on the bus, 131 silences of 17-59 ms in the wheel stream, and 4995 frames counted lost.)
        """
        if stamp > state.until:
            state.held = 0                   # the watch is over: what is left was lost
            return
        back = min(round(state.k - (stamp - state.t0) / frame.cycle_s - state.ref), state.held)
        if back > 0:
            state.held -= back
            state.ref += back
            self.lost_frames[frame.name] -= back

    def _reject(self, reason: str) -> None:
        self.counters[reason] += 1

    def decode(self, msg: can.Message) -> Optional[DecodedFrame]:
        """Check and decode one frame.

        Parameters
        ----------
        msg : can.Message
            A received frame (``timestamp`` in s).

        Returns
        -------
        DecodedFrame or None
            ``None`` when the frame is rejected (counted in ``counters``).
        """
        if msg.is_error_frame:
            return self._reject('error_frame')
        if msg.is_remote_frame:
            return self._reject('remote_frame')
        if msg.is_extended_id:
            return self._reject('extended_id')
        if msg.is_fd:
            return self._reject('fd_frame')
        frame = self._by_id.get(msg.arbitration_id)
        if frame is None:
            return self._reject('unknown_id')
        data = msg.data
        if msg.dlc != _FRAME_LENGTH or data is None or len(data) != _FRAME_LENGTH:
            return self._reject('bad_length')
        if crc8_sae_j1850(data[:7]) != data[7]:
            return self._reject('bad_crc')
        counter = data[6] & _COUNTER_MASK
        payload = int.from_bytes(data, 'little')
        stamp = msg.timestamp
        edges = payload & 0xFFFF
        edge_time = (payload >> 16) & 0xFFFFFFFF
        state = self._state.get(frame.frame_id)
        lost = 0
        resync = state is None
        known = not resync
        silence = False
        if state is not None and frame.cycle_s is not None and \
                stamp - state.stamp > self._resync_cycles * frame.cycle_s and \
                not (frame.pulse and self._delayed(state, edges, edge_time, frame.cycle_s)):
            lost = max(0, round((stamp - state.stamp) / frame.cycle_s) - 1)
            resync = silence = True
            known = frame.pulse and self._count_goes_on(frame, state, edges, edge_time, stamp)
        if not resync:
            step = (counter - state.counter) & _COUNTER_MASK
            if step == 0:
                return self._reject('duplicate')
            if step > self._max_step:
                return self._reject('counter_sequence')
            lost = step - 1
            if frame.pulse and (edges - state.edges) & 0xFFFF > self._max_edges[frame.name] * step:
                state.jumps += 1
                if state.jumps <= self._edge_resync:
                    return self._reject('edge_jump')
                resync = True
                known = False
        if resync:
            self.resyncs[frame.name] += 1
        if resync and not silence:
            self._state[frame.frame_id] = _StreamState(counter, edges, stamp, edge_time)
        else:
            if silence:                      # its frames counted lost; a catch-up may take them back
                if not state.held:           # the lead before the silence (a lagging sender's, if it lags)
                    state.ref = state.k - (state.stamp - state.t0) / frame.cycle_s
                state.held += lost
                state.until = stamp + CATCH_UP_CYCLES * frame.cycle_s
            state.counter = counter
            state.edges = edges
            state.stamp = stamp
            state.jumps = 0
            state.edge_time = edge_time
            state.k += lost + 1
            if state.held and not silence:
                self._catch_up(frame, state, stamp)
        self.lost_frames[frame.name] += lost
        self.accepted[frame.name] += 1
        values = {}
        for sig in frame.signals:
            raw = (payload >> sig.start) & sig.mask
            if raw & sig.sign_bit:
                raw -= sig.mask + 1
            values[sig.name] = raw if sig.integer else raw * sig.scale + sig.offset
        return DecodedFrame(frame.name, values, stamp, counter, lost, resync, known)


# --------------------------------------------------------------------------
# Pulse frames -> edge events
# --------------------------------------------------------------------------
class PulseEvent(NamedTuple):
    """What one pulse frame tells the prefilter.

    Attributes
    ----------
    count : int
        Cumulative edges since the stream's (latest) reference, unwrapped (-).
    edges : int
        Edges since the previous event (>= 1).
    stamp_ns : int
        Receiver-clock time of the latest of them (ns).
    unstamped : int
        Edges of this step whose own time the frame does not carry
        (``edges - 1``: only the last edge is time-stamped).
    """

    count: int
    edges: int
    stamp_ns: int
    unstamped: int


class PulseFrameStream:
    """Successive decoded pulse frames of one tooth wheel -> :class:`PulseEvent`.

    A frame carries the exact cumulative count at the exact ECU time of the
    latest edge. A frame with new edges gives one event (count, time of its
    last edge); a frame without new edges gives none (the wheel turned less
    than a tooth). Several edges in one frame leave all but the last without
    a stamp: they are counted in ``unstamped`` (so are those of frames lost
    on the way, when the count after the gap is one the wheel can have made:
    ``DecodedFrame.edges_known``). A frame whose edge step is not known
    (first frame, sensor ECU restart, a silence too long for the count)
    re-bases the stream: its edges since the previous frame are unknown and
    give no event (``resyncs`` counts them).

    Parameters
    ----------
    timer : SensorTimer, optional
        The ECU timer mapping (fed with each new edge time); a new one by default.
    """

    def __init__(self, timer: Optional[SensorTimer] = None):
        self.timer = timer if timer is not None else SensorTimer()
        self._last_edges: Optional[int] = None
        self._count = 0
        #: events given, edges counted, edges without a stamp, re-bases
        self.events = 0
        self.edges = 0
        self.unstamped = 0
        self.resyncs = 0

    def update(self, frame: DecodedFrame) -> Optional[PulseEvent]:
        """Feed one accepted pulse frame (``EdgeCount``, ``LastEdgeTime``); the event, if any."""
        edges = int(frame.signals['EdgeCount'])
        edge_us = int(frame.signals['LastEdgeTime'])
        if self._last_edges is None or not frame.edges_known:
            if self._last_edges is not None:
                self.resyncs += 1
            self._last_edges = edges
            return None
        step = (edges - self._last_edges) & 0xFFFF
        self._last_edges = edges
        if step == 0:
            return None
        self.timer.update(edge_us, frame.timestamp_ns, frame.alive_counter)
        self._count += step
        self.events += 1
        self.edges += step
        self.unstamped += step - 1
        return PulseEvent(self._count, step, self.timer.to_receiver_ns(edge_us), step - 1)
