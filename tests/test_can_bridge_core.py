"""``backlash_estimator.can_bridge_core``: the ROS-free core of the can_bridge node (issue 11, section 2).

End to end in one process: the CAN plant on a python-can ``virtual`` bus (plant time as the frames'
timestamps: ``preserve_timestamps``), a second bus object on the same channel feeding the core --
frame by frame with ``bus.recv`` (deterministic), or through a ``can.Notifier`` on its thread -- and
the core's torque requests sent back to the plant. Then hand-made frames: rejects, staleness on a
fake clock, bus errors, request encoding, a stream re-basing, and the cost per frame.
"""
from __future__ import annotations

import math
import threading
import time
import uuid
from collections import deque

import can
import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from backlash_common.can_codec import FrameDecoder, FrameEncoder, crc8_sae_j1850, load_dbc
from backlash_common.vehicle import default_vehicle
from backlash_estimator.can_bridge_core import CanBridgeCore, EcsSample, Edge, PedalSample
from powertrain_sim.can_plant import CanPlant, EcuTimer
from powertrain_sim.scenarios import tip_in

TWO_PI = 2 * math.pi
SECONDS = 3.0
HIGH_K, LOW_K = 250, 262           # ECS samples answered with absurd requests (saturated by the core)


@pytest.fixture(scope='module')
def db():
    return load_dbc()


def _bus(channel: str, preserve: bool = False) -> can.BusABC:
    return can.Bus(interface='virtual', channel=channel, receive_own_messages=False, preserve_timestamps=preserve)


def _plant(bus, **kw) -> CanPlant:
    """From 1.5 m/s accelerating at 1 m/s^2 (engine ~520 rpm: the 60-2 gap can be found), both ECU timers
    wrapping within the run, with drift, on separate sensor ECUs."""
    return CanPlant(bus, default_vehicle(), engine_timer=EcuTimer(2 ** 32 - 800_000, 50.0),
                    wheel_timer=EcuTimer(123_456_789, -30.0), count_offset=(65536 - 1500, 65536 - 50),
                    v0=1.5, a0=1.0, keep_edges=True, **kw)


def _request(k: int, u0: float) -> float:
    if k == HIGH_K:
        return 5000.0
    if k == LOW_K:
        return -5000.0
    return u0 + 2.0 * (k % 5)


@pytest.fixture(scope='module')
def e2e(db):
    """SECONDS of CAN plant <-> core, frames handed over with bus.recv; everything the core gave."""
    channel = f'test-bridge-{uuid.uuid4().hex[:8]}'
    plant_bus, rx_bus = _bus(channel, preserve=True), _bus(channel)
    plant = _plant(plant_bus, profile=tip_in(t0=1.0, duration=SECONDS + 1))
    core = CanBridgeCore(db, plant.vehicle, now_ns=lambda: plant.t_ns)
    edges = {'engine': [], 'wheel': []}
    ecs, pedal, replies = [], [], []

    def drain():
        while (msg := rx_bus.recv(timeout=0)) is not None:
            core.on_message_received(msg)
        for sensor, out in edges.items():
            out += core.take_edges(sensor)
        pedal.extend(core.take_pedal())
        for sample in core.take_ecs():
            ecs.append(sample)
            u = _request(len(replies), ecs[0].torque_request)
            replies.append(u)
            rx_bus.send(core.encode_request(u, 1))

    try:
        plant.start()
        drain()
        for _ in range(int(SECONDS * 1000)):
            plant.step()
            drain()
    finally:
        plant_bus.shutdown()
        rx_bus.shutdown()
    return plant, core, edges, ecs, pedal, replies


def _angle_error(plant, rows, col):
    truth = np.array(plant.truth()[1])
    spline = CubicHermiteSpline(truth[:, 0], truth[:, col], truth[:, col + 1])
    stamps = np.array([r.stamp_ns for r in rows]) * 1e-9
    ok = stamps > truth[0, 0]
    return np.array([r.angle for r in rows])[ok] - spline(stamps[ok])


@pytest.mark.parametrize('sensor, col, teeth, missing', [('engine', 1, 60, 2), ('wheel', 3, 48, 0)])
def test_edges_follow_the_true_angles(e2e, sensor, col, teeth, missing):
    plant, core, edges, _, _, _ = e2e
    rows = edges[sensor]
    pitch = TWO_PI / teeth
    assert all(isinstance(r, Edge) for r in rows)
    assert len(rows) > (1500 if missing else 150)
    stamps = np.array([r.stamp_ns for r in rows])
    angles = np.array([r.angle for r in rows])
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(angles) > 0)
    # next_angle: one pitch on (missing + 1 before the gap), and never beyond the next edge's angle
    step = np.array([r.next_angle - r.angle for r in rows]) / pitch
    assert np.allclose(step, np.round(step), atol=1e-9) and set(np.round(step).astype(int)) <= {1, missing + 1}
    assert np.all(np.array([r.next_angle for r in rows[:-1]]) <= angles[1:] + 1e-9)
    # one constant offset (whole pitches) between decoded and true angles; the SensorTimer stamps'
    # clock error (lower envelope under 50 ppm drift, converging) shows as a fraction of a pitch
    err = _angle_error(plant, rows, col)
    offset = round(float(np.median(err)) / pitch) * pitch
    dev = np.abs(err - offset) / pitch
    late = np.array([r.stamp_ns for r in rows])[-len(err):] > 1.0e9
    print(f'\n{sensor}: {len(rows)} edges, angle error vs truth max {dev.max():.3f} pitch, after 1 s '
          f'{dev[late].max():.3f} pitch')
    assert dev.max() < 0.5 and dev[late].max() < 0.1
    v, _ = core.health()
    assert v[f'decoder_resets_{sensor}'] == 0 and v[f'timer_resets_{sensor}'] == 0
    assert v[f'edges_{sensor}'] == len(rows)


def test_ecs_samples_consecutive_and_requests_applied_saturated(e2e):
    plant, core, _, ecs, _, replies = e2e
    vehicle = plant.vehicle
    n = int(SECONDS * 100) + 1
    assert len(ecs) == n and all(isinstance(s, EcsSample) for s in ecs)
    assert [s.counter for s in ecs] == list(range(n))
    assert np.allclose([s.stamp_ns for s in ecs], np.arange(n) * 10_000_000, atol=1000)   # the frames' stamps
    assert np.allclose([s.engine_torque for s in ecs], [r[3] for r in plant.ecs_log], atol=0.051)
    for k in range(n - 1):       # the request answering sample k is in force at sample k + 1
        want = min(max(replies[k], vehicle.u_min), vehicle.T_m_max)
        assert ecs[k + 1].torque_request == pytest.approx(want, abs=0.051), k
    assert ecs[HIGH_K + 1].torque_request == pytest.approx(vehicle.T_m_max)
    assert ecs[LOW_K + 1].torque_request == pytest.approx(vehicle.u_min)
    assert plant.counters['requests_saturated'] == 0                     # the core did it
    assert plant.counters['frames_rejected'] == 0 and plant.counters['requests_applied'] == n - 1
    v, _ = core.health()
    assert v['requests_saturated'] == 2 and v['requests_encoded'] == n and v['requests_refused'] == 0


def test_pedal_and_health_after_a_clean_run(e2e):
    plant, core, _, _, pedal, _ = e2e
    n = int(SECONDS * 100) + 1
    assert len(pedal) == n and all(isinstance(p, PedalSample) for p in pedal)
    values = np.array([p.pedal for p in pedal])
    assert np.all((values >= 0) & (values <= 1)) and values[-1] > values[0]     # the tip-in at 1 s
    v, _ = core.health(now_ns=plant.t_ns)
    assert all(v[f'rejected_{r}'] == 0 for r in FrameDecoder(load_dbc()).counters)
    assert v['accepted_ENGINE_PULSES'] == v['accepted_WHEEL_PULSES'] == SECONDS * 1000
    assert v['accepted_ECS_TORQUE'] == v['accepted_DRIVER_PEDAL'] == n
    assert all(v[f'lost_{f}'] == 0 for f in ('ENGINE_PULSES', 'WHEEL_PULSES', 'ECS_TORQUE', 'DRIVER_PEDAL'))
    assert v['bus_errors'] == v['handler_errors'] == v['ignored_frames'] == 0
    assert not any(v[k] for k in v if k.startswith('stale_'))
    assert v['unstamped_edges_engine'] > 100                              # multi-edge frames once faster
    assert core.stale(now_ns=plant.t_ns + 60_000_000) == {
        'ENGINE_PULSES': True, 'WHEEL_PULSES': True, 'ECS_TORQUE': True, 'DRIVER_PEDAL': True}


def test_notifier_thread_feeds_while_the_main_thread_drains(db):
    """Thread-safety smoke test: the Notifier's thread decodes while this one steps the plant and drains."""
    channel = f'test-bridge-nt-{uuid.uuid4().hex[:8]}'
    plant_bus, rx_bus = _bus(channel, preserve=True), _bus(channel)
    plant = _plant(plant_bus)
    core = CanBridgeCore(db, plant.vehicle, now_ns=lambda: plant.t_ns)
    notifier = can.Notifier(rx_bus, [core], timeout=0.01)
    got = {'engine': [], 'wheel': [], 'ecs': []}

    def drain():
        got['engine'] += core.take_edges('engine')
        got['wheel'] += core.take_edges('wheel')
        got['ecs'] += core.take_ecs()

    try:
        plant.start()
        for _ in range(1500):
            plant.step()
            drain()
        deadline = time.monotonic() + 20
        while core.decoder.accepted['ECS_TORQUE'] < plant.counters['sent_ECS_TORQUE'] or \
                core.decoder.accepted['WHEEL_PULSES'] < plant.counters['sent_WHEEL_PULSES'] or \
                core.decoder.accepted['ENGINE_PULSES'] < plant.counters['sent_ENGINE_PULSES']:
            assert time.monotonic() < deadline, core.health()[0]
            drain()
            time.sleep(0.005)
        assert isinstance(threading.current_thread(), threading._MainThread)
    finally:
        notifier.stop()
        plant_bus.shutdown()
        rx_bus.shutdown()
    drain()
    v, _ = core.health()
    assert v['handler_errors'] == 0 and v['bus_errors'] == 0, v['last_handler_error']
    assert sum(v[k] for k in v if k.startswith('rejected_')) == 0
    assert [s.counter for s in got['ecs']] == list(range(151))
    for sensor in ('engine', 'wheel'):
        rows = got[sensor]
        assert len(rows) == v[f'edges_{sensor}'] > 0 and v[f'queue_overflow_{sensor}'] == 0
        assert np.all(np.diff([r.stamp_ns for r in rows]) > 0) and np.all(np.diff([r.angle for r in rows]) > 0)


# --------------------------------------------------------------------------- hand-made frames
def _pulse(enc, name, count, edge_us, t_s, **kw):
    msg = enc.encode(name, {'EdgeCount': count % 65536, 'LastEdgeTime': edge_us % 2 ** 32}, **kw)
    msg.timestamp = t_s
    return msg


def test_bad_frames_counted_by_reason_and_give_nothing(db):
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0)
    core.on_message_received(_pulse(enc, 'WHEEL_PULSES', 100, 1_000, 0.001))
    good = _pulse(enc, 'WHEEL_PULSES', 101, 1_900, 0.002)
    core.on_message_received(good)
    assert len(core.take_edges('wheel')) == 1                          # the first stamped step
    bad = _pulse(enc, 'WHEEL_PULSES', 102, 2_900, 0.003)
    bad.data[7] ^= 0xFF
    dup = _pulse(enc, 'WHEEL_PULSES', 102, 2_900, 0.003, alive_counter=good.data[6] & 0x0F)
    unknown = can.Message(arbitration_id=0x555, data=bytes(8), is_extended_id=False, timestamp=0.003)
    short = can.Message(arbitration_id=0x101, data=bytes(4), dlc=4, is_extended_id=False, timestamp=0.003)
    ext = can.Message(arbitration_id=0x101, data=bytes(8), is_extended_id=True, timestamp=0.003)
    remote = can.Message(arbitration_id=0x101, is_remote_frame=True, dlc=8, is_extended_id=False, timestamp=0.003)
    ecs_bad = enc.encode('ECS_TORQUE', {'TorqueRequest': 10.0, 'EngineTorque': 9.0}, timestamp=0.003)
    ecs_bad.data[0] ^= 0x01
    raw = 1023 | (0 << 48)                                             # 102.3 %: valid CRC, impossible pedal
    data = bytearray(raw.to_bytes(8, 'little'))
    data[7] = crc8_sae_j1850(data[:7])
    pedal_high = can.Message(arbitration_id=0x130, data=data, is_extended_id=False, timestamp=0.003)
    for msg in (bad, dup, unknown, short, ext, remote, ecs_bad, pedal_high):
        core.on_message_received(msg)
    assert core.take_edges('wheel') == [] and core.take_ecs() == [] and core.take_pedal() == []
    v, problems = core.health()
    assert (v['rejected_bad_crc'], v['rejected_duplicate'], v['rejected_unknown_id'], v['rejected_bad_length'],
            v['rejected_extended_id'], v['rejected_remote_frame']) == (2, 1, 1, 1, 1, 1)
    assert v['pedal_out_of_range'] == 1 and v['accepted_WHEEL_PULSES'] == 2 and v['accepted_ECS_TORQUE'] == 0
    for key in ('rejected_bad_crc: +2', 'rejected_duplicate: +1', 'rejected_unknown_id: +1',
                'rejected_bad_length: +1', 'pedal_out_of_range: +1'):
        assert any(p.startswith(key) for p in problems), (key, problems)
    # the next good frame, after the bad-CRC one: accepted, the rejected one counted as lost
    core.on_message_received(_pulse(enc, 'WHEEL_PULSES', 103, 3_800, 0.004,
                                    alive_counter=(bad.data[6] + 1) & 0x0F))
    assert len(core.take_edges('wheel')) == 1
    v, problems = core.health()
    assert v['lost_WHEEL_PULSES'] == 1 and any(p.startswith('lost_WHEEL_PULSES: +1') for p in problems)
    assert not any(p.startswith('rejected_') for p in problems)          # reported once, totals stay in values
    assert v['rejected_bad_crc'] == 2 and v['handler_errors'] == 0


def test_stale_after_silence_on_a_fake_clock(db):
    clock = [0]
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: clock[0], stale_after=0.05)
    assert core.stale() == {'ENGINE_PULSES': True, 'WHEEL_PULSES': True, 'ECS_TORQUE': True}
    clock[0] = 1_000_000_000
    ecs = {'TorqueRequest': 10.0, 'EngineTorque': 9.0}
    core.on_message_received(enc.encode('ECS_TORQUE', ecs, timestamp=1.0))
    core.on_message_received(enc.encode('DRIVER_PEDAL', {'PedalPosition': 12.5}, timestamp=1.0))
    assert core.stale() == {'ENGINE_PULSES': True, 'WHEEL_PULSES': True, 'ECS_TORQUE': False, 'DRIVER_PEDAL': False}
    assert core.take_pedal() == [PedalSample(1_000_000_000, 0.125)]
    clock[0] += 50_000_000
    assert core.stale()['ECS_TORQUE'] is False
    clock[0] += 1
    assert core.stale()['ECS_TORQUE'] is True and core.stale()['DRIVER_PEDAL'] is True
    _, problems = core.health()
    assert any(p.startswith('ECS_TORQUE: stale') for p in problems)
    core.on_message_received(enc.encode('ECS_TORQUE', ecs, timestamp=1.06))
    assert core.stale()['ECS_TORQUE'] is False
    assert core.stale(now_ns=clock[0] + 10 ** 9)['ECS_TORQUE'] is True
    # a frame without an interface stamp is stamped with now_ns()
    clock[0] = 1_070_000_000
    msg = enc.encode('ECS_TORQUE', ecs)
    assert msg.timestamp == 0
    core.on_message_received(msg)
    assert [s.stamp_ns for s in core.take_ecs()] == [1_000_000_000, 1_060_000_000, clock[0]]


def test_ecs_counter_steps_over_lost_frames(db):
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0)
    for k in (0, 1, 2, 5, 6):                       # frames 3 and 4 lost: AliveCounter skips them
        core.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                            timestamp=0.01 * (k + 1), alive_counter=k))
    assert [s.counter for s in core.take_ecs()] == [0, 1, 2, 5, 6]
    assert core.health()[0]['lost_ECS_TORQUE'] == 2
    small = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0, queue_size=3)   # a full queue drops the oldest
    for k in range(5):
        small.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                             timestamp=0.01 * (k + 1)))
    # (the shared encoder's AliveCounter went on at 7: the counter continues it, 7..11)
    assert [s.counter for s in small.take_ecs()] == [9, 10, 11]
    v, problems = small.health()
    assert v['queue_overflow_ecs'] == 2 and any(p.startswith('queue_overflow_ecs: +2') for p in problems)


class _FlakyBus(can.BusABC):
    """recv raises once (a bus-off), then hands out the frames given."""

    def __init__(self, frames):
        self._frames = deque(frames)
        self._raised = False
        super().__init__(channel='flaky')

    def _recv_internal(self, timeout):
        if not self._raised:
            self._raised = True
            raise can.CanOperationError('bus off (test)')
        if self._frames:
            return self._frames.popleft(), False
        time.sleep(timeout or 0.001)
        return None, False

    def send(self, msg, timeout=None):
        pass


def test_bus_errors_counted_and_the_notifier_goes_on(db):
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle())
    core.on_error(can.CanOperationError('error passive'))
    v, problems = core.health()
    assert v['bus_errors'] == 1 and 'error passive' in v['last_bus_error']
    assert any(p.startswith('bus_errors: +1') and 'error passive' in p for p in problems)
    frames = [enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0}, timestamp=0.01 * (k + 1))
              for k in range(5)]
    bus = _FlakyBus(frames)
    notifier = can.Notifier(bus, [core], timeout=0.01)
    try:
        deadline = time.monotonic() + 10
        while core.decoder.accepted['ECS_TORQUE'] < 5:
            assert time.monotonic() < deadline
            time.sleep(0.005)
    finally:
        notifier.stop()
        bus.shutdown()
    v, problems = core.health()
    assert v['bus_errors'] == 2 and 'bus off (test)' in v['last_bus_error']
    assert [s.counter for s in core.take_ecs()] == [0, 1, 2, 3, 4]


def test_a_handler_bug_is_counted_not_raised(db):
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0)
    core.on_message_received(object())              # not a can.Message
    v, problems = core.health()
    assert v['handler_errors'] == 1 and 'AttributeError' in v['last_handler_error']


def test_encode_request_saturates_refuses_and_encodes(db):
    vehicle = default_vehicle()
    core = CanBridgeCore(db, vehicle)
    dec = FrameDecoder(db)

    def sent(msg):
        frame = dec.decode(msg)
        assert frame is not None and frame.name == 'TORQUE_REQUEST'
        return frame.signals['TorqueRequest'], frame.signals['ControllerMode'], frame.alive_counter

    assert sent(core.encode_request(12.34, 2)) == (pytest.approx(12.3), 2, 0)
    assert sent(core.encode_request(1e9, 1))[0] == pytest.approx(vehicle.T_m_max)
    assert sent(core.encode_request(-1e9, 1))[0] == pytest.approx(vehicle.u_min)
    assert sent(core.encode_request(0.0, 3, counter=9))[2] == 9
    for u, mode, counter in ((math.nan, 1, None), (math.inf, 1, None), ('x', 1, None), (1.0, 16, None),
                             (1.0, -1, None), (1.0, True, None), (1.0, 1, 16)):
        assert core.encode_request(u, mode, counter) is None, (u, mode, counter)
    c = core.counters
    assert (c['requests_encoded'], c['requests_saturated'], c['requests_refused']) == (4, 2, 7)
    # a limit off the 0.1 Nm grid: the frame stays inside it
    off_grid = CanBridgeCore(db, vehicle.replace(T_m_max=200.06))
    u = FrameDecoder(db).decode(off_grid.encode_request(1e4, 1)).signals['TorqueRequest']
    assert u == pytest.approx(200.0)


def test_lost_frames_keep_the_count_and_an_impossible_count_rebases_the_stream(db):
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0)
    t_us = 0
    for k in range(50):                               # one edge per frame
        t_us += 1000
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', k, t_us - 100, t_us * 1e-6))
    before = core.take_edges('wheel')
    t_us += 40_000                                    # 40 frames lost (> 16 cycles), the count goes on
    for k in range(90, 100):
        t_us += 1000
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', k, t_us - 100, t_us * 1e-6))
    kept = core.take_edges('wheel')
    v, _ = core.health()
    assert v['stream_resyncs_wheel'] == 0 and v['decoder_resets_wheel'] == 0 and v['lost_WHEEL_PULSES'] == 40
    assert len(kept) == 10 and kept[0].angle - before[-1].angle == pytest.approx(41 * TWO_PI / 48)
    before = kept
    t_us += 40_000                                    # then 5000 edges in 41 ms: not a wheel, a re-base
    for k in range(5140, 5150):
        t_us += 1000
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', k, t_us - 100, t_us * 1e-6))
    after = core.take_edges('wheel')
    v, problems = core.health()
    assert v['stream_resyncs_wheel'] == 1 and v['decoder_resets_wheel'] == 1 and v['resyncs_WHEEL_PULSES'] == 3
    assert v['lost_WHEEL_PULSES'] == 80                   # frames of 51..90 ms and of 101..140 ms
    assert any(p.startswith('decoder_resets_wheel: +1') for p in problems)
    assert len(after) == 9                             # the re-basing frame gives no edge, the first after does
    assert after[0].angle == pytest.approx(TWO_PI * (math.floor(before[-1].angle / TWO_PI) + 1))
    assert np.allclose(np.diff([e.angle for e in after]), TWO_PI / 48)


def test_batches_cut_at_ecs_frames_and_the_horizon_moves_on_a_standing_wheel(db):
    """batch_on_ecs: an ECS frame closes the open batches, published before its sample; without new
    edges the batch stamp trails the last frame by the 5 ms margin instead of freezing at the last
    edge; an edge stamped before a published horizon is moved just after it, counted."""
    enc = FrameEncoder(db)
    names = []
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0, batch_frames=20, on_output=names.append)
    count, edge_us = 0, 0
    for ms in range(1, 61):
        if ms <= 30:                                  # one edge per frame, then the wheel stands
            count, edge_us = count + 1, 1000 * ms - 100
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', count, edge_us, ms * 1e-3))
        if ms % 10 == 0:                              # the ECS frame after the pulse frames of its ms
            core.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                                timestamp=ms * 1e-3 + 1e-5))
    assert names == ['wheel', 'ecs'] * 6              # the pulses up to each tick before the tick
    batches = core.take_batches('wheel')
    assert [b.frames for b in batches] == [10] * 6    # cut by the ECS frames, not by batch_frames (20)
    heads = np.array([b.stamp_ns for b in batches])
    assert np.all(np.diff(heads) > 0)
    last_edge = batches[2].edges[-1].stamp_ns         # 29.9 ms on the ECU timer, mapped
    assert abs(last_edge - 29_900_000) < 200_000
    assert heads[2] == min(30_000_000, last_edge + 1_000_000)
    # standing: the frames without new edges move the horizon on to their send ticks (on time here:
    # their receive times), instead of freezing it at the last edge
    assert np.all(np.abs(heads[3:] - [40_000_000, 50_000_000, 60_000_000]) < 50_000), heads
    assert np.all(heads[3:] <= [40_000_000, 50_000_000, 60_000_000])
    assert len(core.take_ecs()) == 6
    # a frame delayed on the way: its edge (50 ms on the ECU timer) lies before the 60 ms horizon
    core.on_message_received(_pulse(enc, 'WHEEL_PULSES', count + 1, 50_000, 0.061))
    core.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                        timestamp=0.0611))
    late = core.take_batches('wheel')[0]
    assert late.edges[0].stamp_ns == heads[-1] + 1 and late.stamp_ns > heads[-1]
    v, problems = core.health()
    assert v['edges_behind_horizon_wheel'] == 1 and any(p.startswith('edges_behind_horizon_wheel') for p in problems)
    # without batch_on_ecs the batches keep their own beat
    off = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0, batch_frames=20, batch_on_ecs=False)
    for ms in range(1, 41):
        off.on_message_received(_pulse(enc, 'WHEEL_PULSES', ms, 1000 * ms - 100, ms * 1e-3))
        if ms % 10 == 0:
            off.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                               timestamp=ms * 1e-3 + 1e-5))
    assert [b.frames for b in off.take_batches('wheel')] == [20, 20]


def test_a_burst_of_held_frames_keeps_the_horizon_at_their_send_ticks(db):
    """Frames held up 30 ms and delivered in a burst (a stalled relay or vehicle side): the batch
    stamps follow the ECU's send ticks, not the late receive times, so no edge of the held frames
    lies before a published horizon."""
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0, batch_frames=10)
    for ms in range(1, 301):                          # 300 ms on time, one edge per frame
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', ms, 1000 * ms - 100, ms * 1e-3))
    core.take_batches('wheel')
    for ms in range(301, 341):                        # 40 frames sent 301..340 ms, received at 331..340.4
        t_rx = 0.331 + (ms - 301) * 1e-5 if ms <= 330 else ms * 1e-3 + 0.0004
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', ms, 1000 * ms - 100, t_rx))
    batches = core.take_batches('wheel')
    v, _ = core.health()
    assert v['edges_behind_horizon_wheel'] == 0 and v['stream_resyncs_wheel'] == 0
    heads = [b.stamp_ns for b in batches]
    assert [round(h / 1e6) for h in heads] == [310, 320, 330, 340], heads   # the send ticks, not 331
    edges = [e.stamp_ns for b in batches for e in b.edges]
    assert all(b.edges[-1].stamp_ns <= b.stamp_ns for b in batches)
    assert np.all(np.diff(edges) > 0)


def test_held_frames_of_a_slow_wheel_keep_the_horizon_at_their_send_ticks(db):
    """A slow wheel (an edge every 9 ms) and a 30 ms stall of the vehicle side: the frames without a
    new edge come in the burst, the ECS frames cut batches inside it. The horizon is the counted send
    tick of the batch's last frame; whole counter periods from the receive time step (before) put
    it 16-32 ms ahead, and the next edges of the burst were moved after it (a loaded HIL run: 204 of
    1759 wheel edges, up to 50 ms, and the bag's replay gave 0 rad for 0.029)."""
    enc = FrameEncoder(db)
    core = CanBridgeCore(db, default_vehicle(), now_ns=lambda: 0, batch_frames=10)
    sent = {}                                          # batch -> the send tick of its last pulse frame (ns)
    count, edge_us, last_tick = 0, 0, 0
    for ms in range(1, 1001):
        if ms % 9 == 0:
            count, edge_us = count + 1, 1000 * ms - 100
        t_rx = 0.5253 + (ms - 496) * 1e-5 if 496 <= ms <= 525 else ms * 1e-3 + 0.0002
        core.on_message_received(_pulse(enc, 'WHEEL_PULSES', count, edge_us, t_rx))
        last_tick = ms
        if ms % 10 == 0:
            core.on_message_received(enc.encode('ECS_TORQUE', {'TorqueRequest': 1.0, 'EngineTorque': 2.0},
                                                timestamp=t_rx + 1e-6))
            sent[len(sent)] = last_tick * 1_000_000
    batches = core.take_batches('wheel')
    v, _ = core.health()
    assert v['edges_behind_horizon_wheel'] == 0 and v['stream_resyncs_wheel'] == 0
    assert len(batches) == 100
    heads = np.array([b.stamp_ns for b in batches])
    ticks = np.array([sent[i] for i in range(100)])
    # never past the send tick of the batch's last frame (the bus delay of the grid, 0.2 ms, on top)
    assert np.all(heads <= ticks + 250_000), (heads - ticks)[heads > ticks + 250_000]
    assert np.all(heads[10:] >= ticks[10:] - 1_000_000)                 # and not behind it either, settled
    edges = np.array([e.stamp_ns for b in batches for e in b.edges])
    assert np.all(np.diff(edges) > 0) and len(edges) == 111
    assert np.all(np.abs(edges - (np.arange(1, 112) * 9_000_000 - 100_000)) < 400_000)


def _timed(core, frames) -> float:
    t0 = time.perf_counter()
    for msg in frames:
        core.on_message_received(msg)
    return (time.perf_counter() - t0) / len(frames) * 1e6


def test_cost_per_frame(db):
    """us per frame in on_message_received (pulse and ECS frames); loose bound, the figure is printed."""
    enc = FrameEncoder(db)
    n = 20_000
    engine = [_pulse(enc, 'ENGINE_PULSES', 1000 + 2 * k, 1000 * k + 300, 1e-3 * (k + 1)) for k in range(n)]
    wheel = [_pulse(enc, 'WHEEL_PULSES', k // 4, 1000 * k + 300, 1e-3 * (k + 1)) for k in range(n)]
    wheel2 = [_pulse(enc, 'WHEEL2_PULSES', k, 1000 * k + 300, 1e-3 * (k + 1)) for k in range(n)]
    ecs = [enc.encode('ECS_TORQUE', {'TorqueRequest': 10.0, 'EngineTorque': 9.5}, timestamp=1e-2 * (k + 1))
           for k in range(n // 10)]
    core = CanBridgeCore(db, default_vehicle(), queue_size=n)
    core.on_message_received(engine[0])
    us_engine = _timed(core, engine[1:])              # two edges per frame, every frame an edge (unsynced 60-2)
    us_wheel = _timed(core, wheel)                     # an edge every 4th frame: the decoder emits
    us_wheel2 = _timed(core, wheel2)                   # an edge in every frame: the worst case
    us_ecs = _timed(core, ecs)
    assert len(core.take_ecs()) == len(ecs) and len(core.take_edges('wheel2')) == n - 1
    worst = max(us_engine, us_wheel, us_wheel2)
    cores = (2000 * worst + 200 * us_ecs) * 1e-6
    print(f'\ncan_bridge_core: us per pulse frame: engine (unsynced, 2 edges) {us_engine:.1f}, wheel (edge every '
          f'4th frame) {us_wheel:.1f}, wheel2 (edge every frame) {us_wheel2:.1f}; ECS frame {us_ecs:.1f}; '
          f'nominal load (2000 pulse + 200 other frames/s, worst pulse case) {cores:.4f} core; '
          f'{1e6 / max(worst, us_ecs):.0f} frames/s on one core')
    assert core.health()[0]['handler_errors'] == 0
    assert max(worst, us_ecs) < 200.0
