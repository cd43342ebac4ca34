"""Reading and validating raw pulse data sets (SPEC section 3): backlash_estimator.dataset_io."""
from __future__ import annotations

import shutil

import numpy as np
import pytest

from backlash_estimator.dataset_io import (DatasetError, load_dataset, read_table,
                                           validate_dataset)
from powertrain_sim.generate import main as generate
from backlash_common.vehicle import reference_vehicle_path

TRUTH_HEADER = 't,theta_m,omega_m,theta_l,omega_l,T_m,theta_b,theta_d,alpha'


@pytest.fixture(scope='module')
def generated(tmp_path_factory):
    """A 2 s tip-in data set written by powertrain_sim.generate."""
    out = tmp_path_factory.mktemp('gen') / 'tip'
    assert generate([str(out), '--scenario', 'tip_in', '--seconds', '2', '--seed', '3',
                     '--quiet']) == 0
    return out


@pytest.fixture
def small(small_dataset):
    """conftest's hand-written data set: 5 edges per sensor, 4 ECS rows, 3 truth rows."""
    return small_dataset


def error_of(folder, **kwargs) -> str:
    """Message of the DatasetError, with the folder prefix of the paths removed."""
    with pytest.raises(DatasetError) as info:
        load_dataset(folder, **kwargs)
    msg = str(info.value)
    assert msg.startswith(str(folder)), msg
    return msg.replace(f'{folder}/', '')


# ----------------------------------------------------------------- good data
def test_load_generated(generated):
    ds = load_dataset(generated)
    assert ds.name == 'tip' and ds.folder == generated
    lines = (generated / 'engine_pulses.csv').read_text().split()
    assert len(ds.engine_t) == len(lines) - 1
    assert ds.engine_t[0] == float(lines[1]) and ds.engine_t[-1] == float(lines[-1])
    for t in (ds.engine_t, ds.wheel_t, ds.ecs['t'], ds.truth['t']):
        assert t.dtype == np.float64 and t.flags.c_contiguous and np.all(np.diff(t) > 0)
    assert set(ds.ecs) == {'t', 'torque_request', 'engine_torque', 'engine_speed'}
    assert ds.has_engine_speed and np.all(np.isfinite(ds.ecs['engine_speed']))
    assert list(ds.truth) == TRUTH_HEADER.split(',')
    assert len(ds.truth['t']) == 2000 and ds.vehicle.engine_teeth == 60
    assert ds.ignored_columns == {}
    info = validate_dataset(generated)
    assert info.engine_edges == len(ds.engine_t) and info.truth_samples == 2000
    assert 'tip:' in str(info) and 'engine edges' in str(info)


def test_small_values_and_optional_parts(small):
    ds = load_dataset(small)
    assert ds.engine_t.tolist() == [0.001, 0.002, 0.003, 0.004, 0.005]
    assert ds.ecs['engine_torque'].tolist() == [0.5, 1.5, 2.5, 3.5]
    assert ds.truth['theta_b'].tolist() == [-0.029] * 3
    (small / 'truth.csv').unlink()
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.0,1,2\n0.01,1,2\n')
    ds = load_dataset(small)
    assert ds.truth is None and not ds.has_truth
    assert not ds.has_engine_speed and np.all(np.isnan(ds.ecs['engine_speed']))
    assert len(ds.ecs['engine_speed']) == 2


def test_vehicle_file_overrides(small, tmp_path):
    other = tmp_path / 'car.yaml'
    other.write_text(reference_vehicle_path().read_text().replace('alpha: 0.029',
                                                                  'alpha: 0.02'))
    (small / 'vehicle.yaml').unlink()
    assert error_of(small) == 'vehicle.yaml: missing vehicle.yaml'
    ds = load_dataset(small, vehicle_file=other)
    assert ds.vehicle.alpha == 0.02 and ds.vehicle_path == other
    with pytest.raises(DatasetError, match='nope.yaml: missing vehicle file'):
        load_dataset(small, vehicle_file=tmp_path / 'nope.yaml')


def test_unknown_columns_tolerated_and_listed(small):
    (small / 'ecs.csv').write_text('counter,t,torque_request,engine_torque,status\n'
                                   '7,0.0,1,2,0\n8,0.01,1,2,0\n')
    ds = load_dataset(small)
    assert ds.ecs['t'].tolist() == [0.0, 0.01] and ds.ecs['torque_request'].tolist() == [1, 1]
    assert ds.ignored_columns == {'ecs.csv': ('counter', 'status')}


def test_crlf_blank_lines_and_bom(small):
    (small / 'wheel_pulses.csv').write_bytes(b'\xef\xbb\xbft\r\n0.1\r\n\r\n0.2\r\n')
    assert load_dataset(small).wheel_t.tolist() == [0.1, 0.2]


# ----------------------------------------------------------------- errors name file, row, column
def test_missing_folder_and_files(small, tmp_path):
    assert error_of(tmp_path / 'nothing') == f'{tmp_path}/nothing: missing data-set folder'
    assert 'ecs.csv: not a folder' in error_of(small / 'ecs.csv')
    for name in ('engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv'):
        folder = tmp_path / name.split('.')[0]
        shutil.copytree(small, folder)
        (folder / name).unlink()
        assert error_of(folder).startswith(f'{name}: missing file')


def test_missing_and_near_miss_columns(small):
    (small / 'ecs.csv').write_text('t,torque_request\n0.0,1\n')
    msg = error_of(small)
    assert msg.startswith("ecs.csv: file line 1, column 'engine_torque': missing column")
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque,Engine_Speed\n0,1,2,3\n')
    msg = error_of(small)
    assert "column 'Engine_Speed': unknown column; did you mean 'engine_speed'?" in msg
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_sped\n0,1,2,3\n')
    assert "did you mean 'engine_speed'" in error_of(small)
    (small / 'ecs.csv').write_text('t,t,torque_request,engine_torque\n0,0,1,2\n')
    assert "column 't': column appears twice" in error_of(small)
    (small / 'ecs.csv').write_text('t,,torque_request,engine_torque\n0,0,1,2\n')
    assert 'header cell 2 is empty' in error_of(small)


def test_non_numeric_cell_row_and_column(small):
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_speed\n'
                                   '0.00,1,2,3\n0.01,1,2,3\n0.02,1,2,3\n0.03,1,2,3\n'
                                   '0.04,1,abc,3\n')
    assert error_of(small) == ("ecs.csv: data row 5 (file line 6), column 'engine_torque': "
                               "'abc' is not a number")


def test_blank_lines_make_rows_and_lines_differ(small):
    (small / 'engine_pulses.csv').write_text('t\n0.1\n\n\n0.2\n0.3x\n')
    assert error_of(small) == ("engine_pulses.csv: data row 3 (file line 6), column 't': "
                               "'0.3x' is not a number")


def test_empty_cell_ragged_row_and_underscore(small):
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.0,1,2\n0.01,,2\n')
    assert error_of(small) == ("ecs.csv: data row 2 (file line 3), column 'torque_request': "
                               'empty cell')
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.0,1,2\n0.01,1\n')
    assert error_of(small).startswith('ecs.csv: data row 2 (file line 3): 2 cells, the header '
                                      'has 3')
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.0,1,2,4\n0.01,1,2,4\n')
    assert error_of(small).startswith('ecs.csv: data row 1 (file line 2): 4 cells')
    (small / 'wheel_pulses.csv').write_text('t\n1_0\n')
    assert error_of(small) == ("wheel_pulses.csv: data row 1 (file line 2), column 't': '1_0' "
                               'is not a number')


@pytest.mark.parametrize('cell', ['nan', 'inf', '-inf', 'NaN'])
def test_non_finite_cells(small, cell):
    text = (small / 'truth.csv').read_text().splitlines()
    row = text[2].split(',')
    row[6] = cell
    text[2] = ','.join(row)
    (small / 'truth.csv').write_text('\n'.join(text) + '\n')
    msg = error_of(small)
    assert msg.startswith("truth.csv: data row 2 (file line 3), column 'theta_b': ")
    assert msg.endswith('is not finite')


def test_times_not_increasing(small):
    (small / 'engine_pulses.csv').write_text('t\n0.1\n0.2\n0.15\n0.3\n')
    assert error_of(small) == ("engine_pulses.csv: data row 3 (file line 4), column 't': "
                               "time 0.15 s is before the previous row's 0.2 s; times must "
                               "strictly increase")
    (small / 'engine_pulses.csv').write_text('t\n0.1\n0.2\n0.3\n0.3\n')
    assert error_of(small) == ("engine_pulses.csv: data row 4 (file line 5), column 't': "
                               "duplicate time 0.3 s (same as data row 3); times must "
                               "strictly increase")
    (small / 'engine_pulses.csv').write_text('t\n0.1\n0.2\n')
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.02,1,2\n0.01,1,2\n')
    assert error_of(small).startswith("ecs.csv: data row 2 (file line 3), column 't': time 0.01")
    (small / 'ecs.csv').write_text('t,torque_request,engine_torque\n0.02,1,2\n')
    text = (small / 'truth.csv').read_text().replace('\n0.002,', '\n0.001,')
    (small / 'truth.csv').write_text(text)
    assert error_of(small).startswith("truth.csv: data row 2 (file line 3), column 't': "
                                      'duplicate time 0.001 s')


def test_empty_file_and_header_only(small):
    (small / 'wheel_pulses.csv').write_text('')
    assert error_of(small).startswith('wheel_pulses.csv: file line 1: no header')
    (small / 'wheel_pulses.csv').write_text('t\n')
    assert error_of(small) == 'wheel_pulses.csv: no data rows after the header'
    (small / 'wheel_pulses.csv').write_text('t\n\n\n')
    assert error_of(small) == 'wheel_pulses.csv: no data rows after the header'


def test_bad_vehicle_file_names_key(small):
    text = (small / 'vehicle.yaml').read_text().replace('k: 10000.0', 'k: -1.0')
    (small / 'vehicle.yaml').write_text(text)
    msg = error_of(small)
    assert 'vehicle.yaml' in msg and "key 'k'" in msg
    assert isinstance(DatasetError('x'), ValueError)


def test_read_table_direct(tmp_path):
    path = tmp_path / 'x.csv'
    path.write_text('b,a,c\n1,2,3\n4,5,6\n')
    cols, ignored = read_table(path, ('a',), ('b',))
    assert cols['a'].tolist() == [2, 5] and cols['b'].tolist() == [1, 4] and ignored == ('c',)


# ----------------------------------------------------------------- the external data set
def test_external_drive_loads(external_drive_a):
    """Every row of the shared drive is read (row counts of its CSV files, without the header).

    (How fast it loads is not a unit test's business: the estimation benchmark,
    ``make bench``, times the chain on the drives.)"""
    ds = load_dataset(external_drive_a)
    assert len(ds.engine_t) == 93_010 and len(ds.wheel_t) == 6_414
    assert len(ds.ecs['t']) == 4_000 and len(ds.truth['t']) == 40_000
    assert np.all(np.diff(ds.engine_t) > 0) and np.all(np.diff(ds.wheel_t) > 0)
    assert ds.has_engine_speed and ds.vehicle.alpha == 0.015       # vehicle.yaml's guess
    assert np.all(ds.truth['alpha'] == pytest.approx(0.031))        # the drive's true alpha
