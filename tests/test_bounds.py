"""Plausibility bounds on every number that enters, and clear errors.

- vehicle files: every key has a physical range (backlash_common.vehicle.VEHICLE_KEYS),
  absurd values are refused naming file, key and range; several missing or unknown
  keys are reported at once; offline loading fills in the keys a replay does not use;
  docs/vehicle.md carries the same table;
- data sets: every cell of a known column is range-checked (CELL_RANGES), comment
  lines are accepted anywhere, a wrong delimiter gets a hint;
- YAML parameter files: a parse error is a ValueError naming file, line and column;
- the sensor model's edge search stops on a diverged plant instead of looping.
"""
from __future__ import annotations

import math
import shutil
import signal
import threading
from contextlib import contextmanager

import numpy as np
import pytest
import yaml

from backlash_common.cli import run_main
from backlash_common.vehicle import (OFFLINE_OPTIONAL, REQUIRED_KEYS, VEHICLE_KEYS, VehicleError,
                                     default_vehicle, keys_markdown, load_vehicle, reference_vehicle_path,
                                     vehicle_from_mapping)
from backlash_common.yamlio import YamlError, load_yaml_file, safe_load
from backlash_estimator.dataset_io import CELL_RANGES, DatasetError, load_dataset, read_table

from conftest import REPO_ROOT


def _ref() -> dict:
    return yaml.safe_load(reference_vehicle_path().read_text())


def _write_vehicle(tmp_path, data, name='car.yaml'):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _refusal(path, **kw) -> str:
    with pytest.raises(VehicleError) as info:
        load_vehicle(path, **kw)
    return str(info.value)


@contextmanager
def time_limit(seconds: float):
    """Fail (instead of hanging) if the block takes longer than ``seconds`` (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _alarm(signum, frame):
        raise TimeoutError(f'took longer than {seconds} s')
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ================================================================= vehicle files
def test_every_key_has_a_range_holding_the_reference_car():
    ref = _ref()
    assert set(VEHICLE_KEYS) == set(REQUIRED_KEYS)
    for key, spec in VEHICLE_KEYS.items():
        assert spec.unit and spec.meaning and spec.why, key
        assert spec.lo <= ref[key] <= spec.hi, key
        assert math.isfinite(spec.lo) and math.isfinite(spec.hi) and spec.lo < spec.hi, key


@pytest.mark.parametrize('key', ['J_l', 'k', 'alpha', 'J_m', 'c', 'i', 'tau_eng', 'T_m_max',
                                 'pulse_timer_resolution', 'engine_teeth'])
def test_absurd_value_names_file_key_and_range(tmp_path, key):
    path = _write_vehicle(tmp_path, dict(_ref(), **{key: 10 ** 300 if VEHICLE_KEYS[key].whole else 1e300}))
    msg = _refusal(path)
    spec = VEHICLE_KEYS[key]
    assert msg.startswith(f"{path}: key '{key}': "), msg
    assert 'not physical' in msg and spec.range_text() in msg, msg
    assert 'estimator.yaml' not in msg
    assert len(msg) < 400, msg   # no 300-digit number, no estimate


@pytest.mark.parametrize('key', sorted(VEHICLE_KEYS))
def test_range_bounds_accepted_and_just_outside_refused(tmp_path, key):
    spec = VEHICLE_KEYS[key]
    base = _ref()
    for value in (spec.lo, spec.hi):
        data = dict(base, **{key: value})
        if key == 'engine_missing_teeth':
            data['engine_teeth'] = max(data['engine_teeth'], int(value) + 3)
        if key == 'engine_teeth' and value < 5:
            data['engine_missing_teeth'] = 0
        if key == 'T_m_min':
            data['u_min'] = min(data['u_min'], value)
        if key == 'u_min':
            data['T_m_min'] = max(data['T_m_min'], value)
        vehicle_from_mapping(data, source='x.yaml')
    step = 1 if spec.whole else max(abs(spec.hi), 1.0) * 1e-6
    for value in (spec.lo - step, spec.hi + step):
        with pytest.raises(VehicleError, match=f"key '{key}'.*not physical"):
            vehicle_from_mapping(dict(base, **{key: value}), source='x.yaml')


def test_several_missing_and_unknown_keys_reported_at_once(tmp_path):
    data = _ref()
    for key in ('k', 'c', 'alpha'):
        del data[key]
    data.update({'alfa': 0.029, 'stiffnes': 1e4, 'J_L': 140.0})
    path = _write_vehicle(tmp_path, data)
    msg = _refusal(path)
    first, *lines = msg.split('\n')
    assert first.startswith(f'{path}: 3 unknown and 3 missing keys')
    assert 'config/vehicles/reference_car.yaml' in first
    assert len(lines) == 6, msg
    for key in ('k', 'c', 'alpha'):
        line = next(ln for ln in lines if ln.startswith(f"  key '{key}': missing"))
        spec = VEHICLE_KEYS[key]
        assert spec.meaning in line and spec.unit in line and f'[{spec.range_text().split("]")[0][1:]}]' in line
    assert "key 'alfa': unknown key; did you mean 'alpha'?" in msg
    assert "key 'J_L': unknown key; did you mean 'J_l'?" in msg
    assert "key 'stiffnes': unknown key" in msg


def test_several_bad_values_reported_at_once(tmp_path):
    path = _write_vehicle(tmp_path, dict(_ref(), k='stiff', J_l=1e300, wheel_teeth=47.5, c=float('nan')))
    msg = _refusal(path)
    assert msg.startswith(f'{path}: 4 invalid keys')
    for key in ('k', 'J_l', 'wheel_teeth', 'c'):
        assert f"  key '{key}': " in msg, msg


def test_huge_integer_is_refused_not_an_overflow(tmp_path):
    path = tmp_path / 'car.yaml'
    text = reference_vehicle_path().read_text().replace('k: 10000.0', 'k: 1' + '0' * 400)
    path.write_text(text)
    msg = _refusal(path)
    assert "key 'k'" in msg and 'not physical' in msg and len(msg) < 300, msg


def test_offline_purpose_fills_the_keys_a_replay_does_not_use(tmp_path):
    assert set(OFFLINE_OPTIONAL) == {'r_wheel', 'T_m_min', 'T_m_max', 'u_min'}
    data = _ref()
    for key in OFFLINE_OPTIONAL:
        del data[key]
    path = _write_vehicle(tmp_path, data)
    msg = _refusal(path)                       # full purpose: all four missing, at once
    assert all(f"key '{k}': missing" in msg for k in OFFLINE_OPTIONAL), msg
    v = load_vehicle(path, purpose='offline')
    ref = default_vehicle()
    assert v.defaulted == OFFLINE_OPTIONAL
    assert all(getattr(v, k) == getattr(ref, k) for k in OFFLINE_OPTIONAL)
    assert v == ref                            # defaulted does not take part in ==
    assert 'defaulted' not in v.as_dict()
    w = v.replace(alpha=0.02)                  # keeps the record of what was filled in
    assert w.alpha == 0.02 and w.defaulted == OFFLINE_OPTIONAL
    # keys needed offline stay required
    del data['k']
    assert "key 'k': missing" in _refusal(_write_vehicle(tmp_path, data), purpose='offline')
    with pytest.raises(ValueError, match='purpose'):
        load_vehicle(path, purpose='sometimes')


def test_offline_defaults_that_conflict_are_named(tmp_path):
    data = _ref()
    del data['u_min']
    data['T_m_min'] = -600.0                   # the reference u_min (-500) is above it
    msg = _refusal(_write_vehicle(tmp_path, data), purpose='offline')
    assert "key 'u_min'" in msg and 'not in the file' in msg and 'reference' in msg, msg


def test_dataset_vehicle_loaded_for_offline_use(tmp_path, small_dataset):
    data = _ref()
    for key in OFFLINE_OPTIONAL:
        del data[key]
    _write_vehicle(small_dataset, data, 'vehicle.yaml')
    ds = load_dataset(small_dataset)
    assert ds.vehicle.defaulted == OFFLINE_OPTIONAL


def test_docs_vehicle_md_matches_the_table():
    doc = (REPO_ROOT / 'docs' / 'vehicle.md').read_text()
    begin = doc.index('<!-- BEGIN KEYS TABLE')
    table = doc[doc.index('-->\n', begin) + 4:doc.index('<!-- END KEYS TABLE -->')]
    assert table == keys_markdown(), 'docs/vehicle.md: regenerate the table from keys_markdown()'
    for key in VEHICLE_KEYS:
        assert f'| `{key}` |' in table


def test_vehicle_yaml_errors_name_line_and_column(tmp_path):
    path = tmp_path / 'car.yaml'
    path.write_text('J_m: 0.3\nJ_l: [140.0\nk: 1\n')
    msg = _refusal(path)
    assert msg.startswith(f'{path}: line ') and 'column' in msg and 'not valid YAML' in msg, msg
    path.write_text(reference_vehicle_path().read_text() + 'alpha: 0.05\n')
    msg = _refusal(path)
    assert "the key 'alpha' appears twice" in msg and 'line' in msg, msg
    path.write_bytes(b'\x89PNG\r\n\x1a\n\x00\x00\xff\xfe')
    msg = _refusal(path)
    assert str(path) in msg, msg


def test_vehicle_error_through_closed_loop_alpha_scale():
    """alpha x 1e300 (evaluate --alpha-scale) is a VehicleError naming alpha, at once."""
    with time_limit(10):
        with pytest.raises(VehicleError, match=r"key 'alpha'.*\[0, 0.5\] rad"):
            default_vehicle().replace(alpha=0.029 * 1e300)


# ================================================================= data sets
def _dataset_error(folder) -> str:
    with pytest.raises(DatasetError) as info:
        load_dataset(folder)
    return str(info.value).replace(f'{folder}/', '')


def test_huge_ecs_cell_is_refused_with_row_line_column_and_range(small_dataset):
    (small_dataset / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_speed\n'
                                           '0.00,1.0,0.5,200.0\n0.01,2.0,1e300,201.0\n0.02,3.0,2.5,202.0\n')
    assert _dataset_error(small_dataset) == (
        "ecs.csv: data row 2 (file line 3), column 'engine_torque': 1e+300 Nm is outside the plausible "
        'range [-5000, 5000] Nm of the calculated delivered engine torque')


@pytest.mark.parametrize('file,column,value,words', [
    ('engine_pulses.csv', 't', '1e11', '[-1e10, 1e10] s'),
    ('wheel_pulses.csv', 't', '-2e10', '[-1e10, 1e10] s'),
    ('ecs.csv', 't', '1e300', '[-1e10, 1e10] s'),
    ('ecs.csv', 'torque_request', '-5001', '[-5000, 5000] Nm'),
    ('ecs.csv', 'engine_speed', '2500', '[-100, 2000] rad/s'),
    ('ecs.csv', 'engine_speed', '-150', '[-100, 2000] rad/s'),
    ('truth.csv', 'omega_m', '1e300', '[-2000, 2000] rad/s'),
    ('truth.csv', 'omega_l', '600', '[-500, 500] rad/s'),
    ('truth.csv', 'theta_b', '0.6', '[-0.5, 0.5] rad'),
    ('truth.csv', 'alpha', '-0.01', '[0, 0.5] rad'),
    ('truth.csv', 'T_m', '9e9', '[-5000, 5000] Nm'),
    ('truth.csv', 'theta_m', '1e12', '[-1e9, 1e9] rad'),
])
def test_every_column_is_range_checked(small_dataset, file, column, value, words):
    path = small_dataset / file
    lines = path.read_text().splitlines()
    k = lines[0].split(',').index(column)
    cells = lines[-1].split(',')   # the last row: no ordering rule fires first
    cells[k] = value
    lines[-1] = ','.join(cells)
    path.write_text('\n'.join(lines) + '\n')
    n = len(lines) - 1
    msg = _dataset_error(small_dataset)
    assert msg.startswith(f"{file}: data row {n} (file line {n + 1}), column '{column}': "), msg
    assert 'outside the plausible range' in msg and words in msg, msg


def test_cell_ranges_cover_every_column():
    from backlash_common.dataset_format import ECS_COLUMNS, TRUTH_COLUMNS
    assert set(CELL_RANGES['ecs.csv']) == set(ECS_COLUMNS)
    assert set(CELL_RANGES['truth.csv']) == set(TRUTH_COLUMNS)
    assert set(CELL_RANGES['engine_pulses.csv']) == set(CELL_RANGES['wheel_pulses.csv']) == {'t'}


def test_range_boundaries_are_inside(small_dataset):
    (small_dataset / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_speed\n'
                                           '0.00,-5000,5000,-100\n0.01,5000,-5000,2000\n')
    ds = load_dataset(small_dataset)
    assert ds.ecs['torque_request'].tolist() == [-5000.0, 5000.0]


def test_comment_lines_anywhere_keep_row_and_line_numbers(small_dataset):
    (small_dataset / 'ecs.csv').write_text(
        '# logger v2.1, recorded 2024-05-01\n'   # line 1
        '   # channel list follows\n'            # line 2
        't,torque_request,engine_torque,engine_speed\n'   # line 3: header
        '0.00,1.0,0.5,200.0\n'                    # line 4: row 1
        '# a comment between rows\n'              # line 5
        '\n'                                      # line 6
        '0.01,2.0,1.5,201.0\n'                    # line 7: row 2
        '  \t \n'                                 # line 8: whitespace only
        '0.02,3.0,abc,202.0\n')                   # line 9: row 3
    assert _dataset_error(small_dataset) == ("ecs.csv: data row 3 (file line 9), column 'engine_torque': "
                                             "'abc' is not a number")
    text = (small_dataset / 'ecs.csv').read_text().replace('abc', '2.5')
    (small_dataset / 'ecs.csv').write_text(text)
    ds = load_dataset(small_dataset)
    assert ds.ecs['engine_torque'].tolist() == [0.5, 1.5, 2.5]
    # the range and ordering checks count rows the same way
    (small_dataset / 'ecs.csv').write_text(text.replace('0.02,3.0,2.5', '0.02,3.0,1e9'))
    assert _dataset_error(small_dataset).startswith("ecs.csv: data row 3 (file line 9), column 'engine_torque'")
    (small_dataset / 'ecs.csv').write_text(text.replace('0.02,3.0,2.5', '0.005,3.0,2.5'))
    assert _dataset_error(small_dataset).startswith("ecs.csv: data row 3 (file line 9), column 't': time 0.005")


def test_comment_only_file_and_inline_hash(small_dataset):
    (small_dataset / 'wheel_pulses.csv').write_text('# nothing recorded\n\n')
    assert _dataset_error(small_dataset).startswith('wheel_pulses.csv: file line 1: no header')
    (small_dataset / 'wheel_pulses.csv').write_text('# header next\nt\n# no rows\n')
    assert _dataset_error(small_dataset) == 'wheel_pulses.csv: no data rows after the header'
    (small_dataset / 'wheel_pulses.csv').write_text('t\n0.01\n0.02 # late\n')
    assert _dataset_error(small_dataset) == ("wheel_pulses.csv: data row 2 (file line 3), column 't': "
                                             "'0.02 # late' is not a number")


def test_whitespace_only_line_is_blank(small_dataset):
    (small_dataset / 'engine_pulses.csv').write_text('t\n0.001\n   \n0.002\n')
    assert load_dataset(small_dataset).engine_t.tolist() == [0.001, 0.002]


@pytest.mark.parametrize('text,name', [
    ('t;torque_request;engine_torque\n0.0;1;2\n', "';'"),
    ('t\ttorque_request\tengine_torque\n0.0\t1\t2\n', 'a tab'),
    ('# exported\nt;torque_request;engine_torque;engine_speed\n0,0;1;2;3\n', "';'"),
])
def test_wrong_delimiter_hint(small_dataset, text, name):
    (small_dataset / 'ecs.csv').write_text(text)
    msg = _dataset_error(small_dataset)
    assert msg.startswith('ecs.csv: file line ') and f'seems to use {name} as delimiter' in msg, msg
    assert 'comma-separated' in msg


def test_single_column_with_semicolon_header(small_dataset):
    (small_dataset / 'engine_pulses.csv').write_text('t;count\n0.001;1\n')
    msg = _dataset_error(small_dataset)
    assert "seems to use ';' as delimiter" in msg, msg


def test_missing_header_hint(small_dataset):
    (small_dataset / 'ecs.csv').write_text('0.0,1,2,3\n0.01,1,2,3\n')
    msg = _dataset_error(small_dataset)
    assert msg.startswith("ecs.csv: file line 1, column 't': missing column") and 'header line' in msg, msg


def test_unicode_line_separator_is_a_bad_cell_not_a_blank_line(small_dataset):
    (small_dataset / 'wheel_pulses.csv').write_text('t\n0.01\n\u2028\n0.02\n')
    assert _dataset_error(small_dataset) == ("wheel_pulses.csv: data row 2 (file line 3), column 't': "
                                             "'\\u2028' is not a number")


def test_decimal_comma_hint(small_dataset):
    (small_dataset / 'engine_pulses.csv').write_text('t\n0,001\n0,002\n')
    msg = _dataset_error(small_dataset)
    assert msg.startswith('engine_pulses.csv: data row 1 (file line 2): 2 cells') and 'decimal comma' in msg


def test_read_table_with_comments_is_as_fast_path(tmp_path):
    rng = np.random.default_rng(0)
    x = rng.standard_normal((2000, 3))
    plain = tmp_path / 'a.csv'
    plain.write_text('a,b,c\n' + '\n'.join(','.join(f'{v:.17g}' for v in row) for row in x) + '\n')
    commented = tmp_path / 'b.csv'
    commented.write_text('# a comment\na,b,c\n# another\n' + '\n'.join(
        ','.join(f'{v:.17g}' for v in row) for row in x) + '\n# tail\n')
    a, _ = read_table(plain, ('a', 'b', 'c'))
    b, _ = read_table(commented, ('a', 'b', 'c'))
    for k in 'abc':
        assert np.array_equal(a[k], b[k])


# ================================================================= YAML parameter files
BAD_YAML = 'size:\n  rate: [100.0\n  q_t_l: 1.0\n'


def test_safe_load_error_is_value_error_with_line_and_column():
    with pytest.raises(YamlError) as info:
        safe_load(BAD_YAML, 'x.yaml')
    err = info.value
    assert isinstance(err, ValueError) and isinstance(err, yaml.YAMLError)
    assert str(err).startswith('x.yaml: line 3, column ') and err.line == 3 and err.column
    assert safe_load('a: 1e4') == {'a': 1e4}


def test_load_estimator_config_names_file_line_column(tmp_path):
    from backlash_estimator.params import load_estimator_config
    path = tmp_path / 'bad.yaml'
    path.write_text(BAD_YAML)
    with pytest.raises(ValueError, match=rf'^{path}: line 3, column \d+: not valid YAML'):
        load_estimator_config(path)
    path.write_text('size: [1, 2]\n')
    with pytest.raises(ValueError, match=rf"^{path}: section 'size' must be a mapping"):
        load_estimator_config(path)
    path.write_bytes(b'\xff\xfe\x00garbage')
    with pytest.raises(ValueError, match=rf'^{path}: not a UTF-8 text file'):
        load_estimator_config(path)
    with pytest.raises(ValueError, match='cannot read'):
        load_estimator_config(tmp_path / 'missing.yaml')


def test_load_law_params_names_file_line_column(tmp_path):
    from backlash_controller.config import load_law_params
    path = tmp_path / 'lq.yaml'
    path.write_text('/**:\n  ros__parameters:\n    laws:\n      lq: {q_theta: 1.0,\n')
    with pytest.raises(ValueError, match=rf'^{path}: line \d+, column \d+: not valid YAML'):
        load_law_params(path)
    path.write_text('/**:\n  ros__parameters:\n    laws:\n      lq: 3\n')
    with pytest.raises(ValueError, match=rf'^{path}: laws.lq must be a mapping'):
        load_law_params(path)


def test_load_graph_names_graph_and_parameter_file(tmp_path):
    from powertrain_sim.graph import GraphError, load_graph
    graph = tmp_path / 'g.yaml'
    graph.write_text('graph: g\nnodes:\n  - name: plant\n    package: powertrain_sim\n  executable: x: y\n')
    with pytest.raises(GraphError, match=rf'^{graph}: line 5, column \d+: not valid YAML'):
        load_graph(graph)
    params = tmp_path / 'plant.yaml'
    params.write_text('/**:\n  ros__parameters:\n    duration: [1\n')
    graph.write_text(f'graph: g\nnodes:\n  - name: plant\n    package: powertrain_sim\n    executable: plant\n'
                     f'    params: [{params}]\n')
    with pytest.raises(GraphError, match=rf'nodes\[0\]: parameter file {params}: line 4, column \d+'):
        load_graph(graph)


def test_load_yaml_file_errors(tmp_path):
    with pytest.raises(YamlError, match='cannot read'):
        load_yaml_file(tmp_path)
    (tmp_path / 'deep.yaml').write_text('[' * 5000)
    with pytest.raises(YamlError, match='deep.yaml'):
        load_yaml_file(tmp_path / 'deep.yaml')


@pytest.fixture(scope='module')
def tip_dataset(tmp_path_factory):
    from powertrain_sim.generate import main as generate
    out = tmp_path_factory.mktemp('bounds') / 'tip'
    assert generate([str(out), '--scenario', 'tip_in', '--seconds', '2', '--seed', '3', '--quiet']) == 0
    return out


def test_replay_bad_params_file_is_one_line_error(tip_dataset, tmp_path, capsys):
    from backlash_estimator import replay as replay_mod
    bad = tmp_path / 'bad.yaml'
    bad.write_text(BAD_YAML)
    out = tmp_path / 'out'
    rc = run_main(replay_mod.main, [str(tip_dataset), '--out', str(out), '--params', str(bad), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f'{bad}: line 3, column' in err and 'Traceback' not in err, err
    assert not out.exists() or not any(out.iterdir())


def test_replay_huge_ecs_cell_exit_2(tip_dataset, tmp_path, capsys):
    from backlash_estimator import replay as replay_mod
    bad = tmp_path / 'tip'
    shutil.copytree(tip_dataset, bad)
    lines = (bad / 'ecs.csv').read_text().splitlines()
    cells = lines[7].split(',')
    cells[1] = '1e300'
    lines[7] = ','.join(cells)
    (bad / 'ecs.csv').write_text('\n'.join(lines) + '\n')
    rc = run_main(replay_mod.main, [str(bad), '--out', str(tmp_path / 'out'), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "data row 7 (file line 8), column 'torque_request'" in err and '[-5000, 5000] Nm' in err, err


@pytest.mark.parametrize('key', ['J_l', 'k', 'alpha'])
def test_replay_absurd_vehicle_value_names_vehicle_file(tip_dataset, tmp_path, capsys, key):
    """Before: alpha 1e300 gave a 300-digit estimate, J_l or k 1e300 an error blaming estimator.yaml."""
    from backlash_estimator import replay as replay_mod
    bad = tmp_path / 'tip'
    shutil.copytree(tip_dataset, bad)
    _write_vehicle(bad, dict(_ref(), **{key: 1e300}), 'vehicle.yaml')
    rc = run_main(replay_mod.main, [str(bad), '--out', str(tmp_path / 'out'), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"vehicle.yaml: key '{key}'" in err and VEHICLE_KEYS[key].range_text() in err, err
    assert 'estimator.yaml' not in err and 'Traceback' not in err, err


# ================================================================= sensor edge search
def test_sensor_refuses_a_diverged_trajectory_quickly():
    from powertrain_sim.plant import Segment
    from powertrain_sim.sensors import MAX_SENSOR_SPEED, SensorError, ToothWheel
    wheel = ToothWheel('wheel', 48, 0, 2e-6, 2)
    engine = ToothWheel('engine', 60, 2, 2e-6, 0)
    x0 = [0.0, 180.0, 0.0, 15.0]
    with time_limit(5):
        # the wheel jumping 4.9e283 rad in one step (evaluate --alpha-scale 1e300 before the fix)
        with pytest.raises(SensorError, match=r'wheel sensor: the wheel turns 4\.9e\+283 rad in 0\.001 s'):
            wheel.on_segment(Segment(0, 0.001, x0, [0.0, 180.0, -4.9e283, 0.0]))
        with pytest.raises(SensorError, match='engine sensor: .*faster than'):
            engine.on_segment(Segment(0, 0.001, x0, [1e6, 1e9, 0.0, 15.0]))
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(SensorError, match='not finite'):
                wheel.on_segment(Segment(0, 0.001, x0, [0.0, 180.0, bad, 15.0]))
            with pytest.raises(SensorError, match='not finite'):
                engine.on_segment(Segment(0, 0.001, x0, [0.0, bad, 0.0, 15.0]))
    # just below the bound the edges are found (and in order)
    speed = 0.9 * MAX_SENSOR_SPEED
    engine.on_segment(Segment(0, 0.001, [0.0, speed, 0.0, 15.0], [speed * 0.001, speed, 0.0, 15.0]))
    stamps = engine.drain()
    assert len(stamps) > 100 and stamps == sorted(stamps)


def test_cubic_solver_is_iteration_bounded():
    from powertrain_sim.sensors import _solve_cubic
    with time_limit(5):
        for args in ((math.nan, 1.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 1.0),
                     (0.0, 1e300, -1e300, 1e300, 0.5, 0.0, 1.0, 0.0, 1.0),
                     (0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 1.0, 0.0, 0.0)):
            tau = _solve_cubic(*args)
            assert 0.0 <= tau <= 1.0, (args, tau)
