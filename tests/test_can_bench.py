"""``backlash_estimator.can_bench``: the ``can`` benchmark suite, run short (not a timed test).

A 3 s run at the nominal load (the CAN plant in real time) and one 2 s step at 2200 frames/s on
python-can's virtual bus, the bridge node in this process: the suite returns the issue's keys, no
frame is lost, the latencies are finite and the CPU figure is a plausible fraction of a core. The
figures themselves are the benchmark's (``make bench``), not asserted here; the result must be
JSON as ``make bench`` writes it. Also the load generator's frames (counters, CRC, counts) through
a fresh decoder, and the nominal load's vehicle side over a long run (stepped, not in real time).
"""
from __future__ import annotations

import json
import math
import uuid

import pytest

pytest.importorskip('rclpy')
from backlash_common.can_codec import FrameDecoder, load_dbc  # noqa: E402
from backlash_estimator.can_bench import KEYS, PulseLoad, bench_can  # noqa: E402
from backlash_estimator.can_load import nominal_plant  # noqa: E402
from graph_util import domain_fixture  # noqa: E402

domain = domain_fixture('can_bench')


def test_pulse_load_sends_valid_frames_at_its_rate():
    load = PulseLoad(4000)
    frames = load.due(1_000_000_000)                       # the first second
    assert 3990 <= len(frames) <= 4000
    dec = FrameDecoder(load_dbc())
    decoded = [dec.decode(m) for m in frames]
    assert all(f is not None for f in decoded), dec.counters
    assert sum(dec.counters.values()) == 0 and sum(dec.lost_frames.values()) == 0
    names = [f.name for f in decoded]
    assert names.count('ECS_TORQUE') == names.count('DRIVER_PEDAL') == 100
    for name in ('ENGINE_PULSES', 'WHEEL_PULSES', 'WHEEL2_PULSES'):
        counts = [f.signals['EdgeCount'] for f in decoded if f.name == name]
        steps = [(b - a) % 65536 for a, b in zip(counts, counts[1:])]
        assert 1200 <= len(counts) <= 1270 and max(steps) <= 2 and 0.7 < sum(steps) / len(steps) < 0.9


def test_nominal_load_stays_a_drive_for_a_minute():
    """The nominal load's plant, stepped for 60 s (a long ``--nominal-seconds``): every frame decodes and
    the engine stays in a car's range. (Its run-long tip-in passed 16 000 rpm at 29 s, and the bridge
    rightly rejected every further engine frame as an edge jump.)"""
    import can
    channel = f'test-nominal-{uuid.uuid4().hex[:8]}'
    tx = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    rx = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    seconds = 60
    plant = nominal_plant(tx, seconds, record_truth=True)
    dec = FrameDecoder(load_dbc())
    frames = 0
    try:
        plant.start()
        for _ in range(seconds * 1000):
            plant.step()
            while (msg := rx.recv(timeout=0)) is not None:
                msg.timestamp = plant.t_ns * 1e-9               # received on the plant's time
                frames += 1
                assert dec.decode(msg) is not None, (plant.t_ns * 1e-9, dec.counters)
    finally:
        tx.shutdown()
        rx.shutdown()
    names, rows = plant.truth()
    omega_m = [r[names.index('omega_m')] for r in rows]
    rpm = max(omega_m) * 60 / (2 * math.pi)
    assert frames >= 2 * seconds * 1000 and sum(dec.counters.values()) == 0
    assert 1500 < rpm < 6000, rpm                           # (measured: 3112 rpm at most)


def test_bench_on_the_virtual_bus_returns_the_figures(domain):
    res = bench_can(seconds=0, nominal_seconds=3, step_seconds=2, rates=(2200,), buses=('virtual',),
                    log=lambda line: None)
    assert set(KEYS) <= set(res) and set(KEYS) <= set(res['virtual'])
    assert res['lost_frames'] == 0
    nominal = res['virtual']['nominal']
    assert nominal['lost_frames'] == 0 and nominal['rejected_frames'] == 0
    assert sum(nominal['seq_gaps'].values()) == 0
    assert nominal['frames_sent'] > 2000 and nominal['messages'] > 100
    for key in ('latency_p50_ms', 'latency_p99_ms'):
        assert math.isfinite(res[key]) and 0 < res[key] < 1000, (key, res[key])
    assert 0 < res['cpu_cores_nominal'] < 2.0
    step = res['virtual']['steps'][0]
    assert step['rate'] == 2200 and step['run']['lost_frames'] == 0
    assert {f['figure'].split(':')[0] for f in res['figures']} == {'virtual'}
    assert all('target' in f and 'ok' in f for f in res['figures'])
    json.dumps(res)                                        # what make bench writes (no default=)
