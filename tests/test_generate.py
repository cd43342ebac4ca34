"""Data-set generator (SPEC section 3): powertrain_sim.generate."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from backlash_common.cli import run_main
from powertrain_sim.dataset import write_dataset
from powertrain_sim.generate import main
from powertrain_sim.plant import steady_state
from backlash_common.road import RoadLoad, RoadParams
from backlash_common.vehicle import load_vehicle

SPEC_FILES = ('engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv', 'vehicle.yaml', 'truth.csv')
TRUTH_COLS = ['t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 'T_m', 'theta_b', 'theta_d', 'alpha']


def read_csv(path):
    lines = path.read_text().splitlines()
    header = lines[0].split(',')
    rows = np.array([[float(x) for x in line.split(',')] for line in lines[1:]]).reshape(
        -1, len(header))
    return header, {h: rows[:, k] for k, h in enumerate(header)}


def gen(out, *args):
    assert main([str(out), '--quiet', *args]) == 0
    return out


@pytest.fixture(scope='module')
def tip_in_set(tmp_path_factory):
    return gen(tmp_path_factory.mktemp('gen') / 'tip', '--scenario', 'tip_in', '--seconds',
               '2.0', '--seed', '3')


def test_files_and_columns(tip_in_set, ref_vehicle):
    out = tip_in_set
    for name in SPEC_FILES:
        assert (out / name).is_file(), name
    assert not list(out.glob('*.part'))
    h, eng = read_csv(out / 'engine_pulses.csv')
    assert h == ['t']
    h, whl = read_csv(out / 'wheel_pulses.csv')
    assert h == ['t']
    h, ecs = read_csv(out / 'ecs.csv')
    assert h == ['t', 'torque_request', 'engine_torque', 'engine_speed']
    h, tr = read_csv(out / 'truth.csv')
    assert h == TRUTH_COLS
    # pulse times: absolute (s), ascending; the 2 us timer gives multiples of 2e-6 s
    for t in (eng['t'], whl['t']):
        assert len(t) > 10 and np.all(np.diff(t) > 0) and t[0] >= 0 and t[-1] <= 2.0
        assert np.allclose(np.round(t / 2e-6) * 2e-6, t, atol=1e-10, rtol=0)
    # truth at 1 kHz over the 2 s, ECS at 10 ms
    assert len(tr['t']) == 2000
    assert np.allclose(np.diff(tr['t']), 1e-3, atol=1e-9)
    assert tr['t'][0] == pytest.approx(1e-3) and tr['t'][-1] == pytest.approx(2.0)
    assert len(ecs['t']) == 200 and np.allclose(np.diff(ecs['t']), 0.01, atol=1e-9)
    # truth is self-consistent: theta_d = theta_m / i - theta_l, alpha = the file's
    assert np.allclose(tr['theta_d'], tr['theta_m'] / 12 - tr['theta_l'], atol=1e-6)
    assert np.all(tr['alpha'] == 0.029)
    assert np.max(np.abs(tr['theta_b'])) <= 0.029 + 1e-9
    # vehicle.yaml is a valid vehicle file: the reference car
    assert load_vehicle(out / 'vehicle.yaml') == ref_vehicle


def test_contents_consistent(tip_in_set, ref_vehicle):
    """ECS = the plant's T_m at its sample instants and the mean omega_m over the last 10 ms
    period, (theta_m(t) - theta_m(t - 10 ms)) / 10 ms (no ECS errors by default);
    engine edge count = 58/(2 pi) * (theta_m(end) - theta_m(0)) +- 3."""
    v = ref_vehicle
    _, tr = read_csv(tip_in_set / 'truth.csv')
    _, ecs = read_csv(tip_in_set / 'ecs.csv')
    _, eng = read_csv(tip_in_set / 'engine_pulses.csv')
    _, whl = read_csv(tip_in_set / 'wheel_pulses.csv')
    k = np.rint(ecs['t'][1:] * 1000).astype(int) - 1   # truth row at the same instant
    assert np.allclose(tr['t'][k], ecs['t'][1:], atol=1e-9)
    assert np.allclose(ecs['engine_torque'][1:], tr['T_m'][k], atol=2e-6, rtol=1e-7)
    k1 = k[1:]
    mean_speed = (tr['theta_m'][k1] - tr['theta_m'][k1 - 10]) / 0.01
    assert np.allclose(ecs['engine_speed'][2:], mean_speed, atol=2e-5, rtol=1e-6)
    # and that differs from the instantaneous speed while the engine accelerates
    assert np.max(np.abs(ecs['engine_speed'][1:] - tr['omega_m'][k])) > 0.05
    x0, u0 = steady_state(v, RoadLoad(RoadParams(), v.r_wheel, v.J_l), 5.0, -0.5)
    assert ecs['torque_request'][0] == pytest.approx(u0, abs=1e-5)
    assert ecs['engine_speed'][0] == pytest.approx(x0[1], abs=1e-5)
    d_m = tr['theta_m'][-1] - x0[0]
    d_l = tr['theta_l'][-1] - x0[2]
    assert abs(len(eng['t']) - 58 / (2 * math.pi) * d_m) <= 3
    assert abs(len(whl['t']) - 48 / (2 * math.pi) * d_l) <= 1


def test_same_seed_byte_identical(tmp_path):
    args = ('--scenario', 'estimation_drive', '--seconds', '3', '--seed', '5',
            '--tooth-error', '0.002', '--jitter', '1e-6', '--ecs-torque-noise', '0.5',
            '--ecs-jitter', '1e-4')
    a = gen(tmp_path / 'a', *args)
    b = gen(tmp_path / 'b', *args)
    for name in SPEC_FILES + ('generation.json',):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_different_seed_differs(tmp_path):
    a = gen(tmp_path / 'a', '--scenario', 'estimation_drive', '--seconds', '4', '--seed', '1')
    b = gen(tmp_path / 'b', '--scenario', 'estimation_drive', '--seconds', '4', '--seed', '2')
    assert (a / 'truth.csv').read_bytes() != (b / 'truth.csv').read_bytes()
    assert (a / 'engine_pulses.csv').read_bytes() != (b / 'engine_pulses.csv').read_bytes()
    # a tip-in is not seeded, but the sensor error pattern is
    c = gen(tmp_path / 'c', '--scenario', 'tip_in', '--seconds', '1', '--seed', '1',
            '--tooth-error', '0.002')
    d = gen(tmp_path / 'd', '--scenario', 'tip_in', '--seconds', '1', '--seed', '2',
            '--tooth-error', '0.002')
    assert (c / 'wheel_pulses.csv').read_bytes() != (d / 'wheel_pulses.csv').read_bytes()


def test_alpha_sets_truth_not_guess(tmp_path):
    out = gen(tmp_path / 'a', '--scenario', 'tip_in', '--seconds', '2', '--alpha', '0.05')
    _, tr = read_csv(out / 'truth.csv')
    assert np.all(tr['alpha'] == 0.05)
    # the plant really has the larger gap: the tip-in crosses it from -0.05 to +0.05
    assert tr['theta_b'].min() == pytest.approx(-0.05, abs=1e-9)
    assert tr['theta_b'].max() == pytest.approx(0.05, abs=1e-9)
    assert yaml.safe_load((out / 'vehicle.yaml').read_text())['alpha'] == 0.029
    meta = json.loads((out / 'generation.json').read_text())
    assert meta['alpha_true'] == 0.05 and meta['alpha_guess'] == 0.029
    out2 = gen(tmp_path / 'b', '--scenario', 'tip_in', '--seconds', '1', '--guess-alpha', '0.02')
    assert load_vehicle(out2 / 'vehicle.yaml').alpha == 0.02
    _, tr2 = read_csv(out2 / 'truth.csv')
    assert np.all(tr2['alpha'] == 0.029)


def test_no_truth_option(tmp_path):
    out = gen(tmp_path / 'a', '--scenario', 'tip_in', '--seconds', '0.5', '--no-truth')
    assert not (out / 'truth.csv').exists() and (out / 'engine_pulses.csv').exists()


def test_bad_vehicle_file_exit_code_2(tmp_path, capsys, ref_yaml_text):
    bad = tmp_path / 'bad.yaml'
    bad.write_text(ref_yaml_text.replace('k: 10000.0', 'k: -10000.0'))
    out = tmp_path / 'out'
    assert run_main(main, [str(out), '--quiet', '--vehicle', str(bad)]) == 2
    err = capsys.readouterr().err
    assert "'k'" in err and str(bad) in err
    assert 'Traceback' not in err
    assert not out.exists()
    missing = tmp_path / 'missing.yaml'
    assert run_main(main, [str(out), '--quiet', '--vehicle', str(missing)]) == 2
    assert str(missing) in capsys.readouterr().err


def test_bad_option_refused():
    with pytest.raises(SystemExit) as info:
        main(['/nonexistent/never', '--alpha', '-0.01'])
    assert info.value.code == 2


# ----------------------------------------------------------------- time format
def test_edge_stamps_written_exactly(tmp_path, ref_vehicle):
    """Stamps are integer ns; the file holds them in seconds with 9 decimals:
    1 ns -> 0.000000001, 61.5 s -> 61.500000000, and a negative stamp (edge jittered
    before t = 0) -4 us -> -0.000004000."""
    ecs = {c: np.zeros(1) for c in ('t', 'torque_request', 'engine_torque', 'engine_speed')}
    stamps = np.array([-4000, 1, 61_500_000_000], dtype=np.int64)
    write_dataset(tmp_path, stamps, np.array([], dtype=np.int64), ecs, ref_vehicle)
    lines = (tmp_path / 'engine_pulses.csv').read_text().split()
    assert lines[0] == 't'
    assert lines[2:] == ['0.000000001', '61.500000000']
    assert float(lines[1]) == pytest.approx(-4e-6, abs=1e-12), lines[1]
    assert (tmp_path / 'wheel_pulses.csv').read_text() == 't\n'


def test_large_jitter_first_edge_time(tmp_path):
    # --jitter 2e-4 and seed 1: the first engine edge (true time ~0.14 ms) is jittered to
    # about -50 us; the file must still hold a time near 0, ascending.
    out = gen(tmp_path / 'j', '--scenario', 'tip_in', '--seconds', '0.05', '--seed', '1',
              '--jitter', '2e-4')
    _, eng = read_csv(out / 'engine_pulses.csv')
    assert np.all(np.diff(eng['t']) >= 0)
    assert eng['t'][0] > -5 * 2e-4, eng['t'][:3]


def test_a_drive_streamed_in_chunks_writes_the_same_bytes(tmp_path, monkeypatch, ref_vehicle):
    """issue 12, 4b: generate streams the drive into the files (CHUNK_SECONDS of simulated time at a
    time, memory independent of --seconds). Cut into 0.37 s chunks (ragged: not a multiple of the
    10 ms period, chunks ending inside a period) the files are byte-identical to one chunk of the
    whole record (write_dataset of simulate() without a sink), and the chunks cover the drive."""
    from powertrain_sim import generate
    from powertrain_sim.scenarios import OpenLoopTorque, make_profile
    from powertrain_sim.simulate import simulate
    from powertrain_sim.sensors import EcsConfig, ToothWheelConfig
    one = gen(tmp_path / 'one', '--scenario', 'tip_in', '--seconds', '2.0', '--seed', '5', '--tooth-error', '0.001')
    monkeypatch.setattr(generate, 'CHUNK_SECONDS', 0.37)
    many = gen(tmp_path / 'many', '--scenario', 'tip_in', '--seconds', '2.0', '--seed', '5', '--tooth-error',
               '0.001')
    for name in SPEC_FILES + ('generation.json',):
        assert (one / name).read_bytes() == (many / name).read_bytes(), name
    # and against the whole record written at once
    profile = make_profile('tip_in', 2.0, seed=5)
    driver = OpenLoopTorque(ref_vehicle, RoadParams(), profile)
    # generate's seeds (7 seed + k)
    kw = dict(engine_sensor=ToothWheelConfig(0.001 / 3, 0.0, seed=36), ecs=EcsConfig(seed=38),
              wheel_sensor=ToothWheelConfig(0.001, 0.0, seed=37), v0=profile.v0, a0=profile.accels[0], seed=39)
    whole = simulate(ref_vehicle, lambda t, s: driver(t), profile.duration, **kw)
    chunks = []
    rest = simulate(ref_vehicle, lambda t, s: driver(t), profile.duration, sink=chunks.append, chunk_seconds=0.37,
                    **kw)
    assert len(chunks) == 6 and rest.events == whole.events and len(rest.truth['t']) == 0
    assert np.array_equal(np.concatenate([c.engine_edges_ns for c in chunks]), whole.engine_edges_ns)
    assert np.array_equal(np.concatenate([c.truth['theta_d'] for c in chunks]), whole.truth['theta_d'])
    assert np.array_equal(np.concatenate([c.ecs['torque_request'] for c in chunks]), whole.ecs['torque_request'])
    write_dataset(tmp_path / 'whole', whole.engine_edges_ns, whole.wheel_edges_ns, whole.ecs, ref_vehicle,
                  whole.truth)
    for name in ('engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv', 'truth.csv'):
        assert (tmp_path / 'whole' / name).read_bytes() == (many / name).read_bytes(), name
