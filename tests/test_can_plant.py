"""``powertrain_sim.can_plant``: the simulated vehicle side on a (python-can virtual) CAN bus.

One process, two bus objects on the same virtual channel: the plant's and a
fake controller's that answers every ECS_TORQUE frame with a TORQUE_REQUEST.
The plant is stepped one 1 ms step at a time as fast as possible and the
controller drains its bus in between, so the run is deterministic.
"""
from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
import uuid

import can
import numpy as np
import pytest

from backlash_common.can_codec import FrameDecoder, FrameEncoder, load_dbc
from backlash_common.dataset_format import TRUTH_COLUMNS
from backlash_common.vehicle import default_vehicle
from powertrain_sim.can_plant import CanPlant, EcuTimer

SECONDS = 2.0
OFFSET_US = 2 ** 32 - 300_000      # the ECU timer wraps 0.3 s into the run
DRIFT_PPM = 80.0
COUNTS = (65536 - 400, 65536 - 100)  # engine (~1400 edges/s) and wheel (~115 edges/s) counts wrap too
BAD_CRC_K, DUPLICATE_K, HIGH_K, LOW_K = 50, 60, 70, 80


def _bus(channel: str) -> can.BusABC:
    return can.Bus(interface='virtual', channel=channel, receive_own_messages=False)


@pytest.fixture(scope='module')
def run():
    """2 s of plant with the fake controller; everything the controller saw."""
    channel = f'test-can-plant-{uuid.uuid4().hex[:8]}'
    plant_bus, ctrl_bus = _bus(channel), _bus(channel)
    vehicle = default_vehicle()
    db = load_dbc()
    plant = CanPlant(plant_bus, vehicle, engine_timer=EcuTimer(OFFSET_US, DRIFT_PPM), count_offset=COUNTS,
                     keep_edges=True)
    decoder, encoder = FrameDecoder(db), FrameEncoder(db)
    frames = {'ENGINE_PULSES': [], 'WHEEL_PULSES': [], 'ECS_TORQUE': []}   # (plant t ns, DecodedFrame)
    replies = {}                                                          # ECS index k -> request sent (Nm)
    received = 0
    try:
        plant.start()
        n = int(round(SECONDS * 1e9 / plant.step_ns))
        for _ in range(n + 1):
            while (msg := ctrl_bus.recv(timeout=0)) is not None:
                received += 1
                msg.timestamp = plant.t_ns * 1e-9     # stamp on simulated time: no wall-clock hiccup resyncs
                frame = decoder.decode(msg)
                assert frame is not None, f'frame {msg} rejected: {decoder.counters}'
                frames[frame.name].append((plant.t_ns, frame))
                if frame.name == 'ECS_TORQUE':
                    k = len(frames['ECS_TORQUE']) - 1
                    u = _request(k, frames['ECS_TORQUE'][0][1].signals['TorqueRequest'])
                    replies[k] = u
                    reply = encoder.encode('TORQUE_REQUEST', {'TorqueRequest': u, 'ControllerMode': 1})
                    ctrl_bus.send(reply)
                    if k == BAD_CRC_K:       # a corrupted frame after the valid reply: ignored
                        bad = encoder.encode('TORQUE_REQUEST', {'TorqueRequest': 100.0, 'ControllerMode': 1})
                        bad.data[7] ^= 0x5A
                        ctrl_bus.send(bad)
                    if k == DUPLICATE_K:     # the same AliveCounter again: ignored
                        dup = encoder.encode('TORQUE_REQUEST', {'TorqueRequest': 111.0, 'ControllerMode': 1},
                                             alive_counter=reply.data[6] & 0x0F)
                        ctrl_bus.send(dup)
            if plant.t_ns >= SECONDS * 1e9 - 1:
                break
            plant.step()
    finally:
        plant_bus.shutdown()
        ctrl_bus.shutdown()
    return plant, vehicle, frames, replies, decoder, received


def _request(k: int, u0: float) -> float:
    """The controller's answer to ECS sample k (Nm, on the 0.1 Nm grid)."""
    if k == HIGH_K:
        return 1000.0
    if k == LOW_K:
        return -1000.0
    return round(u0 + 2.0 * (k % 5), 1)


def _unwrap(raw, modulus: int, start: int) -> np.ndarray:
    raw = np.asarray(raw, dtype=np.int64)
    steps = np.diff(np.concatenate([[start % modulus], raw])) % modulus
    return start + np.cumsum(steps)


def test_frame_rates_counters_and_crc(run):
    plant, _, frames, _, decoder, received = run
    assert sum(decoder.counters.values()) == 0                    # every frame had a valid CRC and counter
    for name in ('ENGINE_PULSES', 'WHEEL_PULSES'):
        assert len(frames[name]) == 1000 * SECONDS                # 1 per ms of simulated time
        assert decoder.lost_frames[name] == 0
        counters = [f.alive_counter for _, f in frames[name]]
        assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
        times = [t for t, _ in frames[name]]
        assert np.all(np.diff(times) == plant.step_ns)
    assert len(frames['ECS_TORQUE']) == 100 * SECONDS + 1         # t = 0, 10 ms, ..., 2 s
    assert np.all(np.diff([t for t, _ in frames['ECS_TORQUE']]) == 10 * plant.step_ns)
    assert received == 2 * 2000 + 201
    c = plant.counters
    assert (c['sent_ENGINE_PULSES'], c['sent_WHEEL_PULSES'], c['sent_ECS_TORQUE']) == (2000, 2000, 201)
    assert c['sent_DRIVER_PEDAL'] == 0 and c['send_errors'] == 0


def test_edge_counts_follow_the_wheel_angles(run):
    plant, vehicle, frames, _, _, _ = run
    header, rows = plant.truth()
    assert header == TRUTH_COLUMNS + ('accel',) and len(rows) == 1000 * SECONDS
    truth = np.array(rows)
    assert np.allclose(truth[:, 0], np.arange(1, len(rows) + 1) * 1e-3)
    assert np.all(truth[:, TRUTH_COLUMNS.index('alpha')] == vehicle.alpha)
    # the acceleration column is the wheel speed's derivative times the wheel radius
    a_num = np.gradient(truth[:, TRUTH_COLUMNS.index('omega_l')], 1e-3) * vehicle.r_wheel
    assert np.allclose(truth[5:-5, -1], a_num[5:-5], atol=0.05 + 0.05 * np.abs(a_num[5:-5]).max())
    for name, start, col, per_rev in (('ENGINE_PULSES', COUNTS[0], 1, 58), ('WHEEL_PULSES', COUNTS[1], 3, 48)):
        raw = [f.signals['EdgeCount'] for _, f in frames[name]]
        assert min(np.diff(raw)) < 0                                # the 16-bit count wrapped
        count = _unwrap(raw, 65536, start)
        angle = truth[:, col]                                      # frame j follows truth row j (same step)
        expected = (angle - angle[0]) * per_rev / (2 * math.pi)
        # a 60-2 wheel is 2 edges off a linear count at most within a revolution
        tol = 2.5 if per_rev == 58 else 1.01
        assert np.max(np.abs((count - count[0]) - expected)) <= tol
        assert count[-1] - count[0] > (0.9 * expected[-1])
        assert count[-1] - start == len(plant.edges[name])          # every simulated edge counted


def test_last_edge_time_maps_back_to_the_plant_edge_times(run):
    plant, vehicle, frames, _, _, _ = run
    res_ns = round(vehicle.pulse_timer_resolution * 1e9)
    for name, start in (('ENGINE_PULSES', COUNTS[0]), ('WHEEL_PULSES', COUNTS[1])):
        edges = np.asarray(plant.edges[name], dtype=np.int64)
        raw = [f.signals['LastEdgeTime'] for _, f in frames[name]]
        assert min(np.diff(raw)) < 0                                # the 32-bit us timer wrapped
        ticks = _unwrap(raw, 2 ** 32, OFFSET_US)
        count = _unwrap([f.signals['EdgeCount'] for _, f in frames[name]], 65536, start)
        t_frame = np.array([t for t, _ in frames[name]])
        idx = count - start - 1                                    # the frame's latest edge
        have = idx >= 0
        assert have.mean() > 0.9
        latest = edges[idx[have]]
        # the latest counted edge is the last one simulated up to the frame's step (stamps floor to the
        # sensor's timer resolution, so one just after the step end may carry the step end's stamp)
        assert np.all(latest <= t_frame[have])
        nxt = np.minimum(idx[have] + 1, len(edges) - 1)
        assert np.all((edges[nxt] >= t_frame[have] - res_ns) | (idx[have] + 1 == len(edges)))
        mapped_ns = (ticks[have] - OFFSET_US) * 1000.0 / (1 + DRIFT_PPM * 1e-6)
        err = mapped_ns - latest
        assert np.all(err <= 1.0) and np.all(err > -1000.0 - 1.0)  # the ECU timer floors to 1 us
        # without the drift the error would reach 80 ppm * 2 s = 160 us
        assert np.max(np.abs((ticks[have] - OFFSET_US) * 1000.0 - latest)) > 50_000


def test_request_after_sample_k_applies_from_k_plus_1(run):
    plant, vehicle, frames, replies, _, _ = run
    ecs = [f.signals['TorqueRequest'] for _, f in frames['ECS_TORQUE']]
    log = [u for _, _, u, _, _ in plant.ecs_log]
    for k in range(len(ecs) - 1):
        want = min(max(replies[k], vehicle.u_min), vehicle.T_m_max)
        assert ecs[k + 1] == pytest.approx(want, abs=0.051), k     # the frame carries 0.1 Nm
        assert log[k + 1] == pytest.approx(want, abs=1e-9), k      # the plant applied the decoded request
    # not before: sample k still carries the answer to k-1 (the pattern changes every period)
    assert all(abs(ecs[k] - replies[k]) > 0.5 for k in range(1, 40))
    assert plant.counters['requests_applied'] == len(ecs) - 1


def test_engine_torque_follows_the_request_after_the_delay(run):
    plant, vehicle, frames, _, _, _ = run
    torque = np.array([f.signals['EngineTorque'] for _, f in frames['ECS_TORQUE']])
    assert np.allclose(torque, [s[3] for s in plant.ecs_log], atol=0.051)
    # the 200 Nm answer to sample HIGH_K is in force over [t_k+1, t_k+2); the engine delay (L_e = 10 ms on
    # the reference car) shifts it to [t_k+2, t_k+3): the ECS torque moves at sample k+3, not before
    assert vehicle.L_e == pytest.approx(0.01)
    k = HIGH_K
    assert abs(torque[k + 2] - torque[k + 1]) < 2.0
    assert torque[k + 3] - torque[k + 2] > 10.0


def test_bad_frames_counted_and_ignored_out_of_range_saturated(run):
    plant, vehicle, frames, _, _, _ = run
    ecs = [f.signals['TorqueRequest'] for _, f in frames['ECS_TORQUE']]
    assert plant.decoder.counters['bad_crc'] == 1 and plant.decoder.counters['duplicate'] == 1
    assert plant.counters['frames_rejected'] == 2
    assert ecs[BAD_CRC_K + 1] != pytest.approx(100.0) and ecs[DUPLICATE_K + 1] != pytest.approx(111.0)
    assert ecs[HIGH_K + 1] == pytest.approx(vehicle.T_m_max, abs=0.05)
    assert ecs[LOW_K + 1] == pytest.approx(vehicle.u_min, abs=0.05)
    assert plant.counters['requests_saturated'] == 2
    assert plant.counters['requests_received'] == len(ecs) - 1      # every valid reply (the last one after the
    #                                                                 run ended), the bad ones not
    assert plant.stats()['rejected_bad_crc'] == 1


def test_save_writes_the_truth_columns(run, tmp_path):
    plant, _, _, _, _, _ = run
    plant.save(tmp_path)
    lines = (tmp_path / 'truth.csv').read_text().splitlines()
    assert lines[0] == ','.join(TRUTH_COLUMNS + ('accel',)) and len(lines) == 1 + 1000 * SECONDS
    data = np.loadtxt(tmp_path / 'truth.csv', delimiter=',', skiprows=1)
    assert data.shape == (1000 * SECONDS, len(TRUTH_COLUMNS) + 1) and np.all(np.isfinite(data))
    assert (tmp_path / 'ecs.csv').read_text().startswith('t,torque_request,engine_torque')
    assert not list(tmp_path.glob('*.part'))


def test_realtime_pacing_and_pedal_frames():
    from powertrain_sim.scenarios import tip_in
    channel = f'test-can-plant-rt-{uuid.uuid4().hex[:8]}'
    plant_bus, listener = _bus(channel), _bus(channel)
    try:
        plant = CanPlant(plant_bus, default_vehicle(), profile=tip_in(t0=0.2), record_truth=False)
        stats = plant.run(0.5, realtime=True)
        names = {}
        decoder = FrameDecoder(load_dbc())
        while (msg := listener.recv(timeout=0)) is not None:
            frame = decoder.decode(msg)
            names[frame.name] = names.get(frame.name, 0) + 1
    finally:
        plant_bus.shutdown()
        listener.shutdown()
    assert stats['wall_s'] >= 0.49 and stats['sim_time_s'] == pytest.approx(0.5)
    # every step paced and its lag measured; how large the lag gets is the machine's (a CI run had a 158 ms
    # stall of a shared 2-core VM): a figure for the benchmarks (can_plant's summary line), not a test bound
    assert stats['lag_ms_count'] == 500 and math.isfinite(stats['lag_ms_max']) and stats['lag_ms_max'] >= 0.0
    assert names == {'ENGINE_PULSES': 500, 'WHEEL_PULSES': 500, 'ECS_TORQUE': 51, 'DRIVER_PEDAL': 51}


def test_a_silent_controller_gets_the_driver_demand_after_the_request_timeout():
    """No TORQUE_REQUEST for request_timeout (50 ms: five ECS periods): the ECS applies the driver's own
    demand (the profile's feed-forward torque) every period until a request comes; then the request
    rules again, and a new silence falls back again. request_timeout 0: the last request is held."""
    from powertrain_sim.scenarios import OpenLoopTorque, tip_in
    from powertrain_sim.plant import PlantConfig
    vehicle = default_vehicle()
    profile = tip_in(t0=0.05)
    driver = OpenLoopTorque(vehicle, PlantConfig().road, profile)
    channel = f'test-can-plant-fb-{uuid.uuid4().hex[:8]}'
    plant_bus, ctrl_bus = _bus(channel), _bus(channel)
    enc = FrameEncoder(load_dbc())
    answer = set(range(20, 30))                      # the controller answers ECS samples 20-29 only
    try:
        plant = CanPlant(plant_bus, vehicle, profile=profile, record_truth=False)
        held = CanPlant(_bus(channel + '-held'), vehicle, profile=profile, record_truth=False,
                        request_timeout=0.0)
        plant.start()
        held.start()
        for _ in range(600):
            k = plant.counters['ecs_periods'] - 1
            while ctrl_bus.recv(timeout=0) is not None:
                pass
            if k in answer:
                answer.discard(k)
                ctrl_bus.send(enc.encode('TORQUE_REQUEST', {'TorqueRequest': 42.0, 'ControllerMode': 1}))
            plant.step()
            held.step()
    finally:
        for b in (plant_bus, ctrl_bus, held.bus):
            b.shutdown()
    log = {round(t * 100): u for t, _, u, _, _ in plant.ecs_log}      # ECS sample k -> torque request (Nm)
    want = {k: min(max(driver.target(k / 100), vehicle.u_min), vehicle.T_m_max) for k in log}
    # samples 0-4: the initial request (the timeout counts from t = 0); 5-20: the driver's demand (its
    # tip-in at 50 ms); 21-30: the answers (to 20-29); 31-34 hold the last one; 35-60: the driver again
    assert all(log[k] == pytest.approx(log[0]) for k in range(5))
    assert all(log[k] == pytest.approx(want[k]) for k in range(5, 21)) and want[20] - log[0] > 50.0
    assert all(log[k] == pytest.approx(42.0) for k in range(21, 35))
    assert all(log[k] == pytest.approx(want[k]) for k in range(35, 61))
    assert plant.counters['requests_applied'] == 10
    assert plant.counters['fallback_periods'] == 16 + 26
    assert held.counters['fallback_periods'] == 0 and len({u for _, _, u, _, _ in held.ecs_log}) == 1
    with pytest.raises(ValueError, match='request_timeout'):
        CanPlant(plant_bus, vehicle, request_timeout=-1.0)


def test_ecu_timer_and_bus_type_checks():
    with pytest.raises(ValueError, match='offset'):
        EcuTimer(2 ** 32)
    with pytest.raises(ValueError, match='drift'):
        EcuTimer(0, math.nan)
    assert EcuTimer(10, 0.0).ticks(5_999) == 15
    with pytest.raises(TypeError, match='can.BusABC'):
        CanPlant(object(), default_vehicle())


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, '-m', 'powertrain_sim.can_plant', *args], capture_output=True,
                          text=True, timeout=120, cwd=cwd)


def test_cli_warns_that_a_run_without_a_driver_stops_the_car():
    """No --scenario and nobody sending requests: the held engine braking (-0.5 m/s^2 from 5 m/s) takes the
    engine below 300 rpm (0.864 m/s) at (5 - 0.864) / 0.5 = 8.27 s."""
    res = _cli('--interface', 'virtual', '--channel', f'nd-{uuid.uuid4().hex[:8]}', '--seconds', '12', '--fast')
    assert res.returncode == 0, res.stderr
    assert 'warning: no --scenario' in res.stderr and '-19.4 Nm of engine braking' in res.stderr
    assert 'falls below 0.9 m/s at 8.3 s' in res.stderr
    res = _cli('--interface', 'virtual', '--channel', f'nd-{uuid.uuid4().hex[:8]}', '--seconds', '8', '--fast')
    assert res.returncode == 0 and 'warning' not in res.stderr, res.stderr
    res = _cli('--interface', 'virtual', '--channel', f'nd-{uuid.uuid4().hex[:8]}', '--seconds', '12', '--fast',
               '--scenario', 'estimation_drive')
    assert res.returncode == 0 and 'warning' not in res.stderr, res.stderr
    res = _cli('--interface', 'virtual', '--channel', f'nd-{uuid.uuid4().hex[:8]}', '--seconds', '12', '--fast',
               '--scenario', 'tip_in')
    assert res.returncode == 2 and 'scenario tip_in for 12 s' in res.stderr and 'at most 11.4 s' in res.stderr


def test_cli_bad_option_exit_2():
    res = _cli('--interface', 'virtual', '--channel', 'x', '--seconds', '-1')
    assert res.returncode == 2 and '--seconds must be a number within (0, 86400] s' in res.stderr
    res = _cli('--interface', 'kvaser', '--channel', 'x')
    assert res.returncode == 2 and 'invalid choice' in res.stderr
    res = _cli('--interface', 'virtual', '--channel', 'x', '--ecu-drift-ppm', 'nan')
    assert res.returncode == 2 and '--ecu-drift-ppm' in res.stderr


def test_cli_runs_one_second_and_writes_truth(tmp_path):
    out = tmp_path / 'out'
    res = _cli('--seconds', '1', '--interface', 'virtual', '--channel', f'cli-{uuid.uuid4().hex[:8]}',
               '--scenario', 'tip_in', '--out', str(out))
    assert res.returncode == 0, res.stderr
    assert 'can_plant: sim_time_s 1' in res.stdout
    lines = (out / 'truth.csv').read_text().splitlines()
    assert lines[0] == ','.join(TRUTH_COLUMNS + ('accel',)) and len(lines) == 1001
    import json
    stats = json.loads((out / 'can_plant.json').read_text())
    assert stats['sent_ENGINE_PULSES'] == 1000 and stats['sent_DRIVER_PEDAL'] == 101 and stats['realtime']
    # the system time at simulated t = 0 (real time): within the run's wall window
    import time
    assert 0 < time.time_ns() - stats['epoch_ns'] < 60e9


@pytest.mark.parametrize('signum, code', [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_cli_signal_shuts_down_and_writes_nothing(tmp_path, signum, code):
    out = tmp_path / 'out'
    proc = subprocess.Popen([sys.executable, '-m', 'powertrain_sim.can_plant', '--interface', 'virtual',
                             '--channel', f'sig-{uuid.uuid4().hex[:8]}', '--seconds', '60', '--out', str(out),
                             '--scenario', 'estimation_drive'],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stderr.readline()                 # printed once the bus is open and the run starts
        assert line.startswith('can_plant: running 60 s on virtual:'), line
        time.sleep(0.5)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, err
    assert 'Traceback' not in err
    assert not out.exists() and not list(tmp_path.iterdir())     # whole or nothing: no partial folder left
