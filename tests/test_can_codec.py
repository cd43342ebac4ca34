"""The CAN frame contract (issue 11 sections 1, 2 and 7): DBC, CRC, encoder, checked decoder, ECU time."""
from __future__ import annotations

import random
import time

import can
import cantools
import numpy as np
import pytest

from backlash_common.can_codec import (ALIVE_COUNTER_MODULUS, PULSE_FRAMES, REJECT_REASONS, FrameDecoder,
                                       FrameEncoder, PulseFrameStream, SensorTimer, crc8_sae_j1850,
                                       crc8_sae_j1850_bitwise, default_dbc_path, load_dbc)

#: every frame of the DBC with a valid set of signals (extremes included)
SAMPLES = {
    'ENGINE_PULSES': [{'EdgeCount': 0, 'LastEdgeTime': 0}, {'EdgeCount': 65535, 'LastEdgeTime': 2**32 - 1},
                      {'EdgeCount': 1234, 'LastEdgeTime': 987654321}],
    'WHEEL_PULSES': [{'EdgeCount': 48, 'LastEdgeTime': 1000}, {'EdgeCount': 65535, 'LastEdgeTime': 2**31}],
    'WHEEL2_PULSES': [{'EdgeCount': 7, 'LastEdgeTime': 123}],
    'ECS_TORQUE': [{'TorqueRequest': -12.3, 'EngineTorque': 45.6}, {'TorqueRequest': -3276.8, 'EngineTorque': 3276.7},
                   {'TorqueRequest': -0.1, 'EngineTorque': 0.0}, {'TorqueRequest': -500.0, 'EngineTorque': 200.0}],
    'TORQUE_REQUEST': [{'TorqueRequest': -50.0, 'ControllerMode': 0}, {'TorqueRequest': 199.9, 'ControllerMode': 15},
                       {'TorqueRequest': -3276.8, 'ControllerMode': 3}],
    'DRIVER_PEDAL': [{'PedalPosition': 0.0}, {'PedalPosition': 100.0}, {'PedalPosition': 37.3}],
}


@pytest.fixture(scope='module')
def db():
    return load_dbc()


def pulse(enc, count, us=0, name='ENGINE_PULSES', **kw):
    return enc.encode(name, {'EdgeCount': count % 65536, 'LastEdgeTime': us % 2**32}, **kw)


# --------------------------------------------------------------------------
# DBC
# --------------------------------------------------------------------------
def test_dbc_file_loads_with_cantools_and_holds_the_contract():
    path = default_dbc_path()
    assert path.name == 'backlash.dbc' and path.parent.name == 'can'
    raw = cantools.database.load_file(str(path))
    ids = {m.name: m.frame_id for m in raw.messages}
    assert ids == {'ENGINE_PULSES': 0x100, 'WHEEL_PULSES': 0x101, 'WHEEL2_PULSES': 0x102, 'ECS_TORQUE': 0x110,
                   'TORQUE_REQUEST': 0x120, 'DRIVER_PEDAL': 0x130}
    cycle = {m.name: m.cycle_time for m in raw.messages}
    assert cycle == {'ENGINE_PULSES': 1, 'WHEEL_PULSES': 1, 'WHEEL2_PULSES': 1, 'ECS_TORQUE': 10,
                     'TORQUE_REQUEST': 10, 'DRIVER_PEDAL': 10}
    for msg in raw.messages:
        assert msg.length == 8 and not msg.is_extended_frame and msg.comment
        counter, crc = msg.get_signal_by_name('AliveCounter'), msg.get_signal_by_name('CRC')
        assert (counter.start, counter.length, crc.start, crc.length) == (48, 4, 56, 8)
        assert 2 ** counter.length == ALIVE_COUNTER_MODULUS        # the modulus the bridge's counters use
        for sig in msg.signals:
            assert sig.byte_order == 'little_endian' and sig.comment
    torque = raw.get_message_by_name('ECS_TORQUE').get_signal_by_name('EngineTorque')
    assert (torque.is_signed, torque.scale, torque.unit) == (True, 0.1, 'Nm')
    pedal = raw.get_message_by_name('DRIVER_PEDAL').get_signal_by_name('PedalPosition')
    assert (pedal.start, pedal.length, pedal.scale, pedal.unit) == (0, 10, 0.1, '%')
    assert set(PULSE_FRAMES) <= set(ids)
    load_dbc(path)  # the contract check passes


def test_load_dbc_errors_name_the_file(tmp_path):
    missing = tmp_path / 'none.dbc'
    with pytest.raises(ValueError, match='none.dbc'):
        load_dbc(missing)
    garbage = tmp_path / 'garbage.dbc'
    garbage.write_text('BO_ this is not a dbc\n')
    with pytest.raises(ValueError, match='garbage.dbc'):
        load_dbc(garbage)
    moved = tmp_path / 'moved.dbc'
    text = default_dbc_path().read_text()
    moved.write_text(text.replace('SG_ EngineTorque : 16|16@1-', 'SG_ EngineTorque : 16|16@1+'))  # unsigned
    with pytest.raises(ValueError, match=r'moved.dbc.*ECS_TORQUE\.EngineTorque'):
        load_dbc(moved)
    moved.write_text(text.replace('BO_ 304 DRIVER_PEDAL', 'BO_ 305 DRIVER_PEDAL'))                # other id
    with pytest.raises(ValueError, match=r'moved.dbc.*DRIVER_PEDAL: expected standard id 0x130'):
        load_dbc(moved)


# --------------------------------------------------------------------------
# CRC
# --------------------------------------------------------------------------
def test_crc8_sae_j1850_known_vectors_and_table_equals_bitwise():
    # CRC-8/SAE-J1850 check value (CRC catalogue): 0x4B; the empty input gives init ^ xorout = 0.
    assert crc8_sae_j1850(b'123456789') == 0x4B == crc8_sae_j1850_bitwise(b'123456789')
    assert crc8_sae_j1850(b'') == 0x00
    # AUTOSAR SWS CRC Library, CRC8 (SAE J1850) examples
    for data, crc in [(b'\x00\x00\x00\x00', 0x59), (b'\xF2\x01\x83', 0x37), (b'\x0F\xAA\x00\x55', 0x79),
                      (b'\x00\xFF\x55\x11', 0xB8), (b'\x33\x22\x55\xAA\xBB\xCC\xDD\xEE\xFF', 0xCB),
                      (b'\x92\x6B\x55', 0x8C), (b'\xFF\xFF\xFF\xFF', 0x74)]:
        assert crc8_sae_j1850(data) == crc, data.hex()
    rng = random.Random(1)
    for _ in range(2000):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 12)))
        assert crc8_sae_j1850(data) == crc8_sae_j1850_bitwise(data)


# --------------------------------------------------------------------------
# Encoder and decoder against the DBC file
# --------------------------------------------------------------------------
def test_round_trip_every_frame_against_cantools(db):
    assert set(SAMPLES) == {m.name for m in db.messages}
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    for name, cases in SAMPLES.items():
        for k, signals in enumerate(cases):
            msg = enc.encode(name, signals, timestamp=12.5 + k)
            assert msg.arbitration_id == db.get_message_by_name(name).frame_id
            assert (msg.is_extended_id, msg.dlc, len(msg.data)) == (False, 8, 8)
            # the file's own codec reads what we wrote ...
            ref = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False)
            assert ref.pop('AliveCounter') == k and ref.pop('CRC') == crc8_sae_j1850(msg.data[:7]) == msg.data[7]
            assert ref == pytest.approx(signals, abs=1e-9)
            # ... writes what we write (counter and CRC included) ...
            assert db.encode_message(name, {**signals, 'AliveCounter': k, 'CRC': msg.data[7]}) == bytes(msg.data)
            # ... and our decoder agrees
            frame = dec.decode(msg)
            assert frame is not None and frame.name == name and frame.alive_counter == k
            assert frame.signals == pytest.approx(signals, abs=1e-9) and frame.timestamp == 12.5 + k
            assert frame.timestamp_ns == round((12.5 + k) * 1e9)
    assert sum(dec.counters.values()) == 0


def test_scaling_resolution_and_negative_torques(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    msg = enc.encode('ECS_TORQUE', {'TorqueRequest': -0.1, 'EngineTorque': -3276.8})
    assert msg.data[:4] == bytes([0xFF, 0xFF, 0x00, 0x80])         # -1 and -32768, little endian
    msg = enc.encode('ECS_TORQUE', {'TorqueRequest': 12.34, 'EngineTorque': -12.36})  # rounded to 0.1 Nm
    assert dec.decode(msg).signals == pytest.approx({'TorqueRequest': 12.3, 'EngineTorque': -12.4}, abs=1e-9)
    assert db.decode_message(0x110, msg.data) == pytest.approx(
        {'TorqueRequest': 12.3, 'EngineTorque': -12.4, 'AliveCounter': 1, 'CRC': msg.data[7]}, abs=1e-9)
    msg = enc.encode('DRIVER_PEDAL', {'PedalPosition': 100.0})
    assert int.from_bytes(msg.data[:2], 'little') == 1000
    msg = enc.encode('TORQUE_REQUEST', {'TorqueRequest': 0.0, 'ControllerMode': 9})
    assert msg.data[2] == 9 and msg.data[3:6] == b'\x00\x00\x00'


@pytest.mark.parametrize('name, signals, match', [
    ('ECS_TORQUE', {'TorqueRequest': 3276.8, 'EngineTorque': 0.0}, r'ECS_TORQUE\.TorqueRequest'),
    ('ECS_TORQUE', {'TorqueRequest': 0.0, 'EngineTorque': -3277.0}, r'ECS_TORQUE\.EngineTorque'),
    ('ECS_TORQUE', {'TorqueRequest': float('nan'), 'EngineTorque': 0.0}, r'ECS_TORQUE\.TorqueRequest'),
    ('DRIVER_PEDAL', {'PedalPosition': 100.1}, r'DRIVER_PEDAL\.PedalPosition'),
    ('DRIVER_PEDAL', {'PedalPosition': -0.1}, r'DRIVER_PEDAL\.PedalPosition'),
    ('ENGINE_PULSES', {'EdgeCount': 65536, 'LastEdgeTime': 0}, r'ENGINE_PULSES\.EdgeCount'),
    ('ENGINE_PULSES', {'EdgeCount': 1.5, 'LastEdgeTime': 0}, r'ENGINE_PULSES\.EdgeCount'),
    ('WHEEL_PULSES', {'EdgeCount': 0, 'LastEdgeTime': 2**32}, r'WHEEL_PULSES\.LastEdgeTime'),
    ('TORQUE_REQUEST', {'TorqueRequest': 0.0, 'ControllerMode': 16}, r'TORQUE_REQUEST\.ControllerMode'),
    ('TORQUE_REQUEST', {'TorqueRequest': 0.0}, r'TORQUE_REQUEST: signal ControllerMode missing'),
    ('TORQUE_REQUEST', {'TorqueRequest': 0.0, 'ControllerMode': 0, 'CRC': 1}, r'TORQUE_REQUEST: unknown signal'),
    ('NO_SUCH_FRAME', {}, 'NO_SUCH_FRAME'),
])
def test_encoder_refuses_out_of_range(db, name, signals, match):
    with pytest.raises(ValueError, match=match):
        FrameEncoder(db).encode(name, signals)


# --------------------------------------------------------------------------
# Decoder checks
# --------------------------------------------------------------------------
def test_alive_counter_wraps_and_counts_skip_and_duplicate(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    frames = [dec.decode(pulse(enc, 2 * k)) for k in range(40)]          # counters 0..15, 0..15, 0..7
    assert all(f is not None for f in frames) and frames[15].alive_counter == 15 and frames[16].alive_counter == 0
    assert dec.lost_frames['ENGINE_PULSES'] == 0 and frames[0].resync and not frames[1].resync
    # duplicate: same counter again -> rejected, reference unchanged
    assert dec.decode(pulse(enc, 80, alive_counter=7)) is None
    assert dec.counters['duplicate'] == 1
    # skip: counter 7 -> 10 = 2 frames lost, the frame is accepted
    frame = dec.decode(pulse(enc, 84, alive_counter=10))
    assert frame is not None and frame.lost_before == 2 and dec.lost_frames['ENGINE_PULSES'] == 2
    # a step of 9 (mod 16: also a frame from the past) is a sequence error
    assert dec.decode(pulse(enc, 86, alive_counter=(10 + 9) % 16)) is None
    assert dec.counters['counter_sequence'] == 1
    # the stream continues from 10 after the reject: 11 is in sequence
    assert dec.decode(pulse(enc, 88, alive_counter=11)).lost_before == 0
    # an out-of-order (late) frame: counter 10 after 11
    assert dec.decode(pulse(enc, 87, alive_counter=10)) is None
    # 15 -> 0 at the wrap on another id, independent of the engine stream
    assert dec.decode(pulse(enc, 0, name='WHEEL_PULSES', alive_counter=15)) is not None
    assert dec.decode(pulse(enc, 1, name='WHEEL_PULSES')).alive_counter == 0
    assert sum(dec.counters.values()) == 3


def test_crc_corruption_detected(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    msg = enc.encode('ECS_TORQUE', {'TorqueRequest': 10.0, 'EngineTorque': 9.0})
    for byte in range(8):
        for bit in range(8):
            bad = bytearray(msg.data)
            bad[byte] ^= 1 << bit
            assert dec.decode(can.Message(arbitration_id=0x110, data=bad, is_extended_id=False)) is None
    assert dec.counters['bad_crc'] == 64 and sum(dec.counters.values()) == 64
    assert dec.decode(msg) is not None


def test_frame_type_and_length_rejects(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    good = enc.encode('DRIVER_PEDAL', {'PedalPosition': 20.0})
    cases = [
        ('error_frame', can.Message(arbitration_id=0x130, data=good.data, is_error_frame=True, is_extended_id=False)),
        ('remote_frame', can.Message(arbitration_id=0x130, is_remote_frame=True, dlc=8, is_extended_id=False)),
        ('extended_id', can.Message(arbitration_id=0x130, data=good.data, is_extended_id=True)),
        ('fd_frame', can.Message(arbitration_id=0x130, data=good.data, is_fd=True, is_extended_id=False)),
        ('unknown_id', can.Message(arbitration_id=0x131, data=good.data, is_extended_id=False)),
        ('bad_length', can.Message(arbitration_id=0x130, data=good.data[:7], is_extended_id=False)),
        ('bad_length', can.Message(arbitration_id=0x130, data=good.data, dlc=7, is_extended_id=False, check=False)),
    ]
    for reason, msg in cases:
        before = dict(dec.counters)
        assert dec.decode(msg) is None
        assert {k: v - before[k] for k, v in dec.counters.items() if v != before[k]} == {reason: 1}, reason
    assert dec.decode(good).signals == {'PedalPosition': 20.0}


def test_edge_count_wrap_accepted_and_impossible_jump_rejected(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db, max_edges_per_frame=16)
    counts = [65530, 65535, 3, 19]                          # +5, +8 across the wrap, +16 (the limit)
    assert all(dec.decode(pulse(enc, c)) is not None for c in counts)
    assert dec.decode(pulse(enc, 19 + 17)) is None          # 17 > 16 in one frame
    assert dec.decode(pulse(enc, 18)) is None               # running back = a jump of 65535
    assert dec.counters['edge_jump'] == 2
    # two frames lost (counter +3 since the last accepted): up to 3 * 16 edges are possible
    frame = dec.decode(pulse(enc, 19 + 48))
    assert frame is not None and frame.lost_before == 2 and not frame.resync
    # a sensor ECU restart: persistent jumps, the 4th such frame is a new reference
    results = [dec.decode(pulse(enc, 30000 + k)) for k in range(5)]
    assert results[:3] == [None] * 3 and results[3].resync and results[4] is not None
    assert dec.counters['edge_jump'] == 5 and dec.resyncs['ENGINE_PULSES'] == 2
    # the pedal frame has no edge check
    assert dec.decode(enc.encode('DRIVER_PEDAL', {'PedalPosition': 5.0})) is not None


def test_silence_resynchronises_the_counter(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    assert dec.decode(pulse(enc, 0, 1_000_000, timestamp=1.000)) is not None
    assert dec.decode(pulse(enc, 1, 1_001_000, timestamp=1.001)) is not None
    # 50 ms of silence (bus gone; the ECU's latest edge 50 ms on too): the counter says nothing,
    # the receive time says ~49 lost
    frame = dec.decode(pulse(enc, 400, 1_050_900, alive_counter=0, timestamp=1.051))
    assert frame is not None and frame.resync and frame.lost_before == 49
    assert frame.edges_known                                # 399 edges in 50 ms: the count goes on
    assert not dec.decode(pulse(enc, 400 + 5000, 1_100_900, timestamp=1.101)).edges_known   # > 16 per ms
    assert sum(dec.counters.values()) == 0


def test_a_delayed_frame_is_not_a_silence(db):
    """A receiver (or relay) stalled for 30 ms delivers the held frames in a burst: the ECU timer of the
    first late frame's edge is 1 ms after the previous frame's, so the stream goes on, nothing lost."""
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    assert dec.decode(pulse(enc, 10, 1_000_000, timestamp=1.000)) is not None
    frame = dec.decode(pulse(enc, 12, 1_000_950, timestamp=1.031))          # held up 30 ms on the way
    assert frame is not None and not frame.resync and frame.lost_before == 0
    frame = dec.decode(pulse(enc, 13, 1_001_900, timestamp=1.0311))         # the burst
    assert frame is not None and not frame.resync and dec.resyncs['ENGINE_PULSES'] == 1   # the first frame only
    # without new edges the ECU time says nothing: a silence re-bases as before
    frame = dec.decode(pulse(enc, 13, 1_001_900, timestamp=1.060))
    assert frame is not None and frame.resync


def _standing_wheel(enc, dec, sends, receives):
    """WHEEL_PULSES of a standing wheel (no new edge: the ECU time says nothing) sent at tick ``sends``
    (ms, the AliveCounter follows the tick) and received at ``receives`` (s); the decoded frames."""
    out = []
    for tick, rx in zip(sends, receives):
        out.append(dec.decode(pulse(enc, 7, 500, name='WHEEL_PULSES', alive_counter=int(tick) % 16, timestamp=rx)))
    assert all(f is not None for f in out)
    return out


def test_frames_held_up_and_delivered_in_a_burst_are_not_counted_lost(db):
    """A stalled sender (the HIL plant on a loaded machine), relay or receiver holds frames and delivers
    them in a burst: the silence before the burst is counted lost from its length, and the frames that
    then come faster than the cycle take it back. A bus that was gone stays counted: its frames never
    come, the stream goes on at the cycle (jitter and all)."""
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    rng = np.random.default_rng(4)
    ticks = np.arange(1, 401)
    rx = ticks * 1e-3 + rng.uniform(0, 3e-4, ticks.size)            # on time, 0-0.3 ms of bus delay
    held = (ticks >= 101) & (ticks <= 140)                            # sent at 101-140 ms, all at 140.2 ms
    rx[held] = 0.1402 + np.arange(held.sum()) * 2e-5
    late = (ticks >= 201) & (ticks <= 260)                            # a lagging sender: 40 ms late at 201 ms,
    rx[late] = ticks[late] * 1e-3 + 0.040 - (ticks[late] - 201) * 0.040 / 59   # on time again at 260 ms
    frames = _standing_wheel(enc, dec, ticks, rx)
    assert frames[100].resync and frames[100].lost_before == 39       # the silence, counted from its length
    assert frames[200].resync and frames[200].lost_before == 40
    assert dec.resyncs['WHEEL_PULSES'] == 3 and dec.lost_frames['WHEEL_PULSES'] == 0
    # 40 frames never sent (the bus gone 401-440 ms), then on time with jitter: 40 lost, none taken back
    ticks2 = np.arange(441, 1441)
    _standing_wheel(enc, dec, ticks2, ticks2 * 1e-3 + rng.uniform(0, 3e-4, ticks2.size))
    assert dec.resyncs['WHEEL_PULSES'] == 4 and dec.lost_frames['WHEEL_PULSES'] == 40
    assert dec.accepted['WHEEL_PULSES'] == 1400 and sum(dec.counters.values()) == 0


# --------------------------------------------------------------------------
# Fuzz
# --------------------------------------------------------------------------
def test_fuzz_100k_random_frames_every_frame_decoded_or_counted_once(db):
    rng = random.Random(11)
    known = [m.frame_id for m in db.messages]
    n = 100_000
    msgs = []
    for _ in range(n):
        r = rng.random()
        if r < 0.6:
            fid = rng.choice(known)
        elif r < 0.8:
            fid = rng.choice(known) + rng.randint(-3, 3)
        else:
            fid = rng.randrange(0x800)
        length = 8 if rng.random() < 0.7 else rng.randint(0, 8)
        data = bytearray(rng.randbytes(length))
        if length == 8 and rng.random() < 0.5:
            data[7] = crc8_sae_j1850(data[:7])
        kind = rng.random()
        msgs.append(can.Message(arbitration_id=fid, data=data, is_extended_id=kind < 0.02,
                                is_remote_frame=0.02 <= kind < 0.03, is_error_frame=0.03 <= kind < 0.04,
                                timestamp=rng.random(), check=False))
    dec = FrameDecoder(db)
    t0 = time.perf_counter()
    decoded = sum(dec.decode(m) is not None for m in msgs)
    elapsed = time.perf_counter() - t0
    print(f'\nfuzz: {n} frames in {elapsed:.2f} s ({elapsed / n * 1e6:.2f} us/frame), decoded {decoded}, '
          f'rejects {dec.counters}')
    assert set(dec.counters) == set(REJECT_REASONS)
    assert decoded + sum(dec.counters.values()) == n
    assert decoded == sum(dec.accepted.values()) > 1000
    assert all(dec.counters[r] > 0 for r in ('unknown_id', 'bad_length', 'bad_crc', 'extended_id', 'remote_frame',
                                             'error_frame', 'duplicate', 'counter_sequence', 'edge_jump'))
    assert elapsed < 5.0


def test_decode_and_encode_cost_per_frame(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    n = 20_000
    t0 = time.perf_counter()
    msgs = [pulse(enc, 5 * k, 1000 * k) for k in range(n)]
    t_enc = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    assert all(dec.decode(m) is not None for m in msgs)
    t_dec = (time.perf_counter() - t0) / n
    print(f'\nencode {t_enc * 1e6:.2f} us/frame, decode {t_dec * 1e6:.2f} us/frame')
    # 4000 frames/s (issue 11 section 6) must cost well under 0.1 core in decoding
    assert 4000 * t_dec < 0.05


# --------------------------------------------------------------------------
# Sensor ECU time
# --------------------------------------------------------------------------
def simulate(seconds, offset_s=123.456, drift=50e-6, ecu_start_us=0, min_delay_us=230.0, seed=3, rate=3000.0,
             tick_clock='ecu', counters=False):
    """A sensor ECU: edges at ``rate``/s (+-50 % jitter), a frame every 1 ms of ECU time with the latest edge.

    Returns the frames (edge count, raw LastEdgeTime, receive ns) and the true receiver ns of each frame's edge.
    The ECU timer runs (1 + drift) times the receiver's clock and is ``offset_s`` behind it at start. The
    send tick is every 1 ms of ECU time (``tick_clock='ecu'``) or of the receiver's clock (``'receiver'``,
    as ``CanPlant`` sends on its step). The delay from an edge to its frame's receive stamp is the wait
    for the next tick (uniform in [0, 1 ms) at sparse edges) plus the bus delay: ``min_delay_us`` plus
    an exponential of 150 us mean plus 1-5 ms on 1 % of the frames. ``counters``: also the frames'
    AliveCounter (the send tick's number mod 16).
    """
    rng = np.random.default_rng(seed)
    recv0_ns = 1_700_000_000 * 10**9                           # receiver clock: an epoch, as CLOCK_REALTIME
    n_edges = int(seconds * rate * 1.1)
    edge_t = np.cumsum(rng.uniform(0.5, 1.5, n_edges) / rate)   # true time since start (s), jittered teeth
    edge_ecu = ecu_start_us + (edge_t * (1 + drift) * 1e6)     # ECU us (unwrapped, float)
    if tick_clock == 'ecu':
        ticks = ecu_start_us + np.arange(1, int(seconds * 1000)) * 1000.0
    else:
        ticks = ecu_start_us + (np.arange(1, int(seconds * 1000)) * 1e-3 + 0.37e-3) * (1 + drift) * 1e6
    idx = np.searchsorted(edge_ecu, ticks, side='right') - 1
    ok = idx >= 0
    ticks, idx, alive = ticks[ok], idx[ok], np.flatnonzero(ok) % 16
    tick_t = (ticks - ecu_start_us) / (1 + drift) / 1e6
    delay = min_delay_us * 1e-6 + rng.exponential(150e-6, len(ticks))
    spikes = rng.random(len(ticks)) < 0.01
    delay[spikes] += rng.uniform(1e-3, 5e-3, spikes.sum())     # scheduler hiccups
    recv_ns = recv0_ns + np.round((offset_s + tick_t + delay) * 1e9).astype(np.int64)
    last_us = np.floor(edge_ecu[idx]).astype(np.int64)
    true_ns = recv0_ns + np.round((offset_s + (last_us - ecu_start_us) / (1 + drift) / 1e6) * 1e9).astype(np.int64)
    if counters:
        return idx + 1, last_us % 2**32, recv_ns, true_ns, alive
    return idx + 1, last_us % 2**32, recv_ns, true_ns


@pytest.mark.parametrize('ecu_start_us', [0, 2**32 - 4_000_000], ids=['no_wrap', 'wrap_at_4s'])
def test_sensor_timer_offset_drift_jitter_and_wrap(ecu_start_us):
    counts, raw_us, recv_ns, true_ns = simulate(14.0, ecu_start_us=ecu_start_us)
    timer = SensorTimer(min_delay_ns=230_000)
    errors = []
    for k in range(len(raw_us)):
        timer.update(int(raw_us[k]), int(recv_ns[k]))
        errors.append(timer.to_receiver_ns(int(raw_us[k])) - int(true_ns[k]))
    errors = np.abs(np.array(errors[10_000:])) / 1000.0     # after 10 s of frames (us)
    print(f'\nstart {ecu_start_us}: |error| after 10 s max {errors.max():.1f} us, median {np.median(errors):.1f} us,'
          f' drift {timer.drift * 1e6:.2f} ppm')
    assert errors.max() < 50.0
    assert timer.drift == pytest.approx(-50e-6 / (1 + 50e-6), abs=2e-6)  # receiver runs slow against the ECU
    assert timer.resets == 0
    if ecu_start_us:
        assert raw_us.min() < 10_000_000 and raw_us.max() > 2**32 - 10_000_000   # the wrap is in the data


@pytest.mark.parametrize('rate, bound_2s_us, bound_10s_us', [(40.0, 150.0, 20.0), (500.0, 20.0, 5.0)],
                         ids=['40_edges_per_s', '500_edges_per_s'])
def test_sensor_timer_sparse_edges_with_the_tick_model(rate, bound_2s_us, bound_10s_us):
    # sparse edges: the edge-to-tick wait is uniform in [0, 1 ms); only frames with new edges are fed (as
    # PulseFrameStream does), with their AliveCounter; 50 ppm drift, bus jitter and spikes, a wrap at 4 s
    counts, raw_us, recv_ns, true_ns, alive = simulate(10.5, ecu_start_us=2**32 - 4_000_000, rate=rate,
                                                       counters=True)
    new = np.concatenate([[True], np.diff(counts) != 0])
    raw_us, recv_ns, true_ns, alive = raw_us[new], recv_ns[new], true_ns[new], alive[new]
    t = (recv_ns - recv_ns[0]) * 1e-9
    timer, plain = SensorTimer(min_delay_ns=230_000), SensorTimer(min_delay_ns=230_000)
    errors, errors_plain = [], []
    for k in range(len(raw_us)):
        timer.update(int(raw_us[k]), int(recv_ns[k]), int(alive[k]))
        plain.update(int(raw_us[k]), int(recv_ns[k]))
        errors.append(timer.to_receiver_ns(int(raw_us[k])) - int(true_ns[k]))
        errors_plain.append(plain.to_receiver_ns(int(raw_us[k])) - int(true_ns[k]))
    errors, errors_plain = np.abs(errors) / 1000.0, np.abs(errors_plain) / 1000.0
    after_2, after_10 = errors[t >= 2.0].max(), errors[t >= 10.0].max()
    print(f'\n{rate:.0f} edges/s: |error| max after 2 s {after_2:.1f} us, after 10 s {after_10:.1f} us '
          f'(lower envelope only: {errors_plain[t >= 2.0].max():.1f} us, {errors_plain[t >= 10.0].max():.1f} us), '
          f'drift {timer.drift * 1e6:.2f} ppm, late {timer.late}')
    assert raw_us.min() < 10_000_000 and raw_us.max() > 2**32 - 10_000_000   # the wrap is in the data
    assert after_2 < bound_2s_us and after_10 < bound_10s_us
    assert after_2 < errors_plain[t >= 2.0].max()
    assert timer.resets == 0 and timer.ready
    assert timer.drift == pytest.approx(-50e-6, abs=5e-6)
    with pytest.raises(ValueError):
        timer.update(int(raw_us[-1]), int(recv_ns[-1]))      # tick model: the counter with every sample


def test_sensor_timer_tick_model_survives_receiver_stalls():
    """A receiver (or relay) that stalls 10-60 ms once a second, then takes the queued frames in a burst.

    Receive delays then differ by far more than half a counter period (8 ms) between neighbours. The
    tick index must come from the edges' ECU times, not the receive times: measured with the receive
    times (before) the grid took the stalls for missed counter periods and the drift came out at -1100 to
    -1800 ppm on a HIL bus log (true 0); from the ECU times it stays within a few ppm.
    """
    counts, raw_us, recv_ns, true_ns, alive = simulate(12.0, drift=0.0, rate=800.0, counters=True)
    rng = np.random.default_rng(5)
    t = (recv_ns - recv_ns[0]) * 1e-9
    recv = recv_ns.astype(np.float64)
    for start in np.arange(0.5, 12.0, 1.0):                   # a stall of 10-60 ms every second
        stall = rng.uniform(0.010, 0.060)
        sel = (t >= start) & (t < start + stall)
        release = recv_ns[0] + (start + stall) * 1e9
        recv[sel] = release + np.arange(sel.sum()) * 20_000.0  # the burst: 20 us apart
    recv_ns = recv.astype(np.int64)
    new = np.concatenate([[True], np.diff(counts) != 0])
    timer = SensorTimer(min_delay_ns=230_000)
    errors = []
    for k in np.flatnonzero(new):
        timer.update(int(raw_us[k]), int(recv_ns[k]), int(alive[k]))
        errors.append(timer.to_receiver_ns(int(raw_us[k])) - int(true_ns[k]))
    errors = np.abs(np.array(errors)) / 1000.0
    late = errors[t[new] >= 3.0]
    print(f'\nstalls: drift {timer.drift * 1e6:.2f} ppm, |error| after 3 s max {late.max():.1f} us, late {timer.late}')
    assert abs(timer.drift) < 10e-6
    assert late.max() < 50.0
    assert timer.resets == 0


def test_sensor_timer_does_not_take_a_sender_falling_behind_for_a_drift():
    """A sender that falls 60 ms behind over 1 s, stays there for 1 s, then catches up in a burst (the
    HIL plant on a loaded machine; three times in 8 s): a free fit takes the ramps for a clock running
    6 % slow and maps the edges up to 112 ms off; with the drift bounded (500 ppm) the mapping stays
    on the on-time frames, within 1.6 ms (measured)."""
    counts, raw_us, recv_ns, true_ns, alive = simulate(8.0, drift=30e-6, rate=800.0, counters=True)
    t = (recv_ns - recv_ns[0]) * 1e-9
    lag = np.zeros_like(t)
    for start in (0.5, 3.0, 5.5):
        ramp = (t >= start) & (t < start + 1.0)
        lag[ramp] = (t[ramp] - start) * 0.060
        lag[(t >= start + 1.0) & (t < start + 2.0)] = 0.060
    recv = recv_ns + np.round(lag * 1e9).astype(np.int64)
    new = np.flatnonzero(np.concatenate([[True], np.diff(counts) != 0]))
    worst = {}
    for max_drift in (0.1, None):
        timer = SensorTimer(min_delay_ns=230_000) if max_drift is None else \
            SensorTimer(min_delay_ns=230_000, max_drift=max_drift)
        errors = []
        for k in new:
            timer.update(int(raw_us[k]), int(recv[k]), int(alive[k]))
            errors.append(timer.to_receiver_ns(int(raw_us[k])) - int(true_ns[k]))
        worst[max_drift] = np.abs(np.array(errors))[t[new] >= 1.0].max() / 1e6
        assert abs(timer.drift) < 100e-6                   # 30 ppm true: the lag is no drift at the end
    print(f'\nsender falling behind: |error| max {worst[0.1]:.1f} ms (free fit), {worst[None]:.2f} ms (bounded)')
    assert worst[0.1] > 50.0 and worst[None] < 3.0
    for bad in (0.0, -1e-4, 0.2):
        with pytest.raises(ValueError, match='max_drift'):
            SensorTimer(max_drift=bad)


def test_sensor_timer_tick_of_a_frame_after_the_latest_sample():
    """tick_ns: the send tick of a later frame from its AliveCounter step, whole counter periods from
    its receive time step; a burst of held frames keeps its ticks; None without the tick model."""
    timer = SensorTimer()
    r0 = 10**15
    for k in range(3000):                                   # frames every 1 ms, 300 us bus delay
        timer.update(5_000_000 + 1000 * k - 400, r0 + 1_000_000 * k + 300_000, k % 16)
    last = r0 + 2999 * 1_000_000 + 300_000
    assert timer.tick_ns(2999 % 16, last) == pytest.approx(last, abs=20_000)
    # a standing wheel: 40 frames later (counter +40 = +8 mod 16), on time
    assert timer.tick_ns((2999 + 40) % 16, last + 40_000_000) == pytest.approx(last + 40_000_000, abs=20_000)
    # the same frame held up 2 ms (received 42 ms after the sample): its tick stays at +40 ms (the
    # counter step 8 plus the two whole counter periods nearest the receive step)
    assert timer.tick_ns((2999 + 40) % 16, last + 42_000_000) == pytest.approx(last + 40_000_000, abs=20_000)
    # frames of a burst (held 5 ms, received within 0.1 ms) keep their counter steps
    ticks = [timer.tick_ns((2999 + j) % 16, last + 5_000_000 + 10_000 * j) for j in range(1, 12)]
    assert np.allclose(np.diff(ticks), 1_000_000, atol=1_000)
    # counted ticks (a receiver that counts the frames since the sample): exact, whatever the receive times
    assert timer.tick_index == 2999
    assert timer.tick_time_ns(2999 + 40) == pytest.approx(last + 40_000_000, abs=20_000)
    assert timer.tick_time_ns(2999 + 40) == timer.tick_ns((2999 + 40) % 16, last + 40_000_000)
    assert SensorTimer().tick_ns(0, r0) is None and SensorTimer().tick_index is None
    untimed = SensorTimer()
    untimed.update(1000, r0)
    assert untimed.tick_ns(0, r0) is None and untimed.tick_index is None   # no counters given: no tick model
    with pytest.raises(RuntimeError, match='no tick model'):
        untimed.tick_time_ns(0)


def test_sensor_timer_restarts_when_the_ecu_timer_jumps():
    timer = SensorTimer()
    for k in range(1000):
        timer.update(5_000_000 + 1000 * k, 10**15 + 1_000_000 * k + 100_000)
    assert timer.to_receiver_ns(5_000_000 + 1000 * 999) == pytest.approx(10**15 + 999_000_000 + 100_000, abs=1000)
    for k in range(1000, 1100):                              # the ECU restarted: its timer begins at 0 again
        timer.update(1000 * (k - 1000), 10**15 + 1_000_000 * k + 100_000)
    assert timer.resets == 1
    assert timer.to_receiver_ns(1000 * 99) == pytest.approx(10**15 + 1_099_000_000 + 100_000, abs=1000)
    with pytest.raises(RuntimeError):
        SensorTimer().to_receiver_ns(0)


class _FullEnvelope:
    """The lower envelope refitted from all its kept minima every time (the definition, O(windows) per fit)."""

    def __init__(self, window, windows):
        self.window, self.points, self.a, self.b, self.start, self.min = window, [], 0.0, 0.0, 0.0, (0.0, 0.0)
        self.windows = windows

    def add(self, x, y):
        if y - (self.a + self.b * x) < 0:
            self.a = y - self.b * x
        if x - self.start >= self.window:
            self.points = (self.points + [self.min])[-self.windows:]
            self.start, self.min = x, (x, y)
            pts = self.points + [self.min]
            hull = []
            for p in pts:                       # lower hull, monotone chain
                while len(hull) >= 2 and ((hull[-1][0] - hull[-2][0]) * (p[1] - hull[-2][1])
                                          - (hull[-1][1] - hull[-2][1]) * (p[0] - hull[-2][0])) <= 0:
                    hull.pop()
                hull.append(p)
            if len(hull) >= 2:
                mean_x = sum(p[0] for p in pts) / len(pts)
                for p, q in zip(hull, hull[1:]):
                    if q[0] >= mean_x:
                        break
                if q[0] > p[0]:
                    self.b = (q[1] - p[1]) / (q[0] - p[0])
            self.a = min(p[1] - self.b * p[0] for p in pts)
        elif y - self.b * x < self.min[1] - self.b * self.min[0]:
            self.min = (x, y)


@pytest.mark.parametrize('windows', [1, 2, 5, 40, 400])
@pytest.mark.parametrize('backwards', [False, True])
def test_envelope_kept_hull_equals_the_full_refit(windows, backwards):
    """The incrementally kept hull gives the line of a full refit, also when x goes back now and then."""
    from backlash_common.sensor_timer import _Envelope
    for trial in range(20):
        rnd = random.Random(1000 * windows + trial)
        fast, full = _Envelope(50.0, windows), _FullEnvelope(50.0, windows)
        x, drift = 0.0, rnd.uniform(-1, 1)
        for _ in range(rnd.randint(10, 3000)):
            x += rnd.choice([-3, 1, 2, 5, 10] if backwards else [1, 2, 3, 5, 10])
            y = float(round(drift * x + rnd.expovariate(1 / 50.0) + (rnd.random() < 0.01) * rnd.uniform(-500, 500)))
            fast.add(x, y)
            full.add(x, y)
            assert fast.a == pytest.approx(full.a, abs=1e-6) and fast.b == pytest.approx(full.b, abs=1e-9)
    assert len(fast._hull) <= len(fast._pts) <= windows


def test_pulse_frame_stream_edges_and_stamps(db):
    enc, dec = FrameEncoder(db), FrameDecoder(db)
    counts, raw_us, recv_ns, true_ns = simulate(12.0, rate=8000.0, ecu_start_us=2**32 - 3_000_000)
    stream = PulseFrameStream(SensorTimer(min_delay_ns=230_000))
    events = []
    for k in range(len(raw_us)):
        msg = pulse(enc, int(counts[k]), int(raw_us[k]), timestamp=int(recv_ns[k]) / 1e9)
        frame = dec.decode(msg)
        assert frame is not None
        event = stream.update(frame)
        if event is not None:
            events.append((k, event))
    assert sum(dec.counters.values()) == 0
    k_last, last = events[-1]
    assert last.count == counts[k_last] - counts[0] == stream.edges
    assert stream.unstamped == sum(e.unstamped for _, e in events) == stream.edges - stream.events
    assert all(e.edges >= 1 and e.unstamped == e.edges - 1 for _, e in events)
    # 8000 edges/s in 1 ms frames: ~8 per frame, one of them stamped
    assert 0.8 < stream.unstamped / stream.edges < 0.9
    late = [abs(e.stamp_ns - int(true_ns[k])) for k, e in events if k > 10_000]
    assert max(late) < 50_000
    # a frame without a new edge gives no event
    same = pulse(enc, int(counts[-1]), int(raw_us[-1]), timestamp=int(recv_ns[-1]) / 1e9 + 1e-3)
    assert stream.update(dec.decode(same)) is None
    # 50 ms of lost frames, 400 edges meanwhile (8 per ms, as before): the counter is re-referenced, the
    # count goes on; the event carries the 399 edges of the gap unstamped
    edges_before, unstamped_before = stream.edges, stream.unstamped
    later = pulse(enc, int(counts[-1]) + 400, int(raw_us[-1]) + 50_000, timestamp=int(recv_ns[-1]) / 1e9 + 0.05)
    frame = dec.decode(later)
    assert frame.resync and frame.edges_known and frame.lost_before == 48
    event = stream.update(frame)
    assert event.edges == 400 and event.count == last.count + 400 and stream.resyncs == 0
    assert stream.edges - edges_before == 400 and stream.unstamped - unstamped_before == 399
    # a count the wheel cannot have made in 50 ms (16 edges per ms at most) re-bases it without an event
    later = pulse(enc, int(counts[-1]) + 400 + 5000, int(raw_us[-1]) + 100_000,
                  timestamp=int(recv_ns[-1]) / 1e9 + 0.1)
    frame = dec.decode(later)
    assert frame.resync and not frame.edges_known and stream.update(frame) is None and stream.resyncs == 1
    # so does a sensor ECU timer that moved on further than the silence lasted (an ECU restart)
    later = pulse(enc, int(counts[-1]) + 400 + 5000 + 10, int(raw_us[-1]) + 900_000,
                  timestamp=int(recv_ns[-1]) / 1e9 + 0.15)
    frame = dec.decode(later)
    assert frame.resync and not frame.edges_known and stream.update(frame) is None and stream.resyncs == 2
