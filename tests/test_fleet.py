"""Fleet generator (powertrain_sim.fleet), drive.yaml (backlash_common.drive_meta) and the batch
replay (backlash_estimator.batch, ``replay INPUT [INPUT ...]``), locally and on a Dask LocalCluster."""
from __future__ import annotations

import csv
import datetime
import io
import json
import shutil
from pathlib import Path

import pytest
import yaml

from backlash_common.cli import run_main
from backlash_common.drive_meta import DriveMeta, DriveMetaError, drive_meta_text, load_drive_meta
from backlash_estimator import batch
from backlash_estimator import replay as replay_mod
from powertrain_sim import fleet

REPO = Path(__file__).resolve().parents[1]
SECONDS = '12'   # short drives: 2 vehicles x 3 drives generate in seconds, still 4-6 traverses each


def _files(folder: Path) -> dict:
    """Relative path -> bytes of every file below ``folder`` but the result markers (they hold the time)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob('*'))
            if p.is_file() and p.name != '.backlash-result.json'}


def _csv_rows(path: Path) -> list:
    with open(path, newline='') as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope='module')
def fleet_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp('fleet') / 'fleet'
    assert fleet.main([str(out), '--vehicles', '2', '--drives', '3', '--seconds', SECONDS, '--seed', '5',
                       '--quiet']) == 0
    return out


@pytest.fixture(scope='module')
def fleet_index(fleet_dir) -> dict:
    return yaml.safe_load((fleet_dir / 'fleet.yaml').read_text())


@pytest.fixture(scope='module')
def local_batch(fleet_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp('batch') / 'out'
    rc = replay_mod.main([str(fleet_dir), '--out', str(out), '--workers', '2', '--no-plots', '--quiet'])
    return rc, out, _csv_rows(out / 'fleet_summary.csv')


# ------------------------------------------------------------------ wear model and generator
def test_plan_follows_the_documented_linear_wear_model():
    plan = fleet.plan_fleet(3, 4, seed=9, alpha_ref=0.029, growth=0.006, spread=0.1, span_days=400,
                            start_date=datetime.date(2024, 3, 1))
    assert [v['vehicle_id'] for v in plan] == ['veh001', 'veh002', 'veh003']
    for v in plan:
        assert abs(v['alpha0'] / 0.029 - 1) <= 0.2 + 1e-12          # spread * clip(z, -2, 2)
        assert 0.003 <= v['rate_rad_per_year'] <= 0.009              # growth * U(0.5, 1.5)
        days = [d['day'] for d in v['drives']]
        for j, day in enumerate(days):                               # drive j on a day of the j-th bin of 100
            assert 100 * j <= day < 100 * (j + 1)
        for d in v['drives']:
            assert d['alpha_true'] == pytest.approx(v['alpha0'] + v['rate_rad_per_year'] * d['day'] / 365.25,
                                                    rel=1e-12)
            assert d['date'] == (datetime.date(2024, 3, 1) + datetime.timedelta(days=d['day'])).isoformat()
            assert d['odometer_km'] == pytest.approx(v['odometer0_km'] + v['km_per_day'] * d['day'], abs=0.06)
        alphas = [d['alpha_true'] for d in v['drives']]
        assert all(b > a for a, b in zip(alphas, alphas[1:]))        # grows strictly with the date
    assert plan == fleet.plan_fleet(3, 4, seed=9, alpha_ref=0.029, growth=0.006, spread=0.1, span_days=400,
                                    start_date=datetime.date(2024, 3, 1))
    assert plan != fleet.plan_fleet(3, 4, seed=10, alpha_ref=0.029, growth=0.006, spread=0.1, span_days=400,
                                    start_date=datetime.date(2024, 3, 1))


def test_plan_refuses_alpha_beyond_range():
    # alpha0 >= 0.8 * 0.4, rate >= 0.05 rad/year, drive 2 on day >= 1825: alpha_true >= 0.57 rad
    with pytest.raises(ValueError, match=r'veh001 drive [12]: alpha_true .* leaves \(0, 0.5\] rad.*--growth'):
        fleet.plan_fleet(1, 2, seed=0, alpha_ref=0.4, growth=0.1, span_days=3650)


def test_fleet_layout_drive_yaml_and_truth_agree(fleet_dir, fleet_index):
    vehicles = fleet_index['vehicles']
    assert [v['vehicle_id'] for v in vehicles] == ['veh001', 'veh002']
    assert fleet_index['wear_model']['alpha_ref'] == 0.029
    for v in vehicles:
        assert len(v['drives']) == 3
        dates = [d['date'] for d in v['drives']]
        assert dates == sorted(dates) and len(set(dates)) == 3
        alphas = []
        for n, d in enumerate(v['drives'], 1):
            folder = fleet_dir / d['path']
            assert folder.name == f"{d['date']}_{n}" and folder.parent.name == v['vehicle_id']
            meta = load_drive_meta(folder)
            assert meta == DriveMeta(v['vehicle_id'], datetime.date.fromisoformat(d['date']), d['alpha_true'],
                                     d['odometer_km'])
            truth_alpha = float(_csv_rows(folder / 'truth.csv')[0]['alpha'])
            assert truth_alpha == pytest.approx(meta.alpha_true, rel=1e-8)   # truth.csv has 9 digits
            gen = json.loads((folder / 'generation.json').read_text())
            assert gen['alpha_true'] == meta.alpha_true and gen['seconds'] == float(SECONDS)
            assert gen['seed'] == d['seed']
            # vehicle.yaml holds the nominal alpha: the estimator's guess, not the worn truth
            assert yaml.safe_load((folder / 'vehicle.yaml').read_text())['alpha'] == 0.029
            alphas.append(meta.alpha_true)
        assert alphas[0] < alphas[1] < alphas[2]


def test_fleet_is_deterministic_per_seed(tmp_path):
    args = ['--vehicles', '1', '--drives', '2', '--seconds', '5', '--quiet']
    assert fleet.main([str(tmp_path / 'a'), '--seed', '3'] + args) == 0
    assert fleet.main([str(tmp_path / 'b'), '--seed', '3'] + args) == 0
    assert fleet.main([str(tmp_path / 'c'), '--seed', '4'] + args) == 0
    a, b, c = (_files(tmp_path / x) for x in 'abc')
    assert len(a) == 1 + 2 * 7 and a == b                  # fleet.yaml + 2 x (6 data-set files + drive.yaml)
    assert a['fleet.yaml'] != c['fleet.yaml']
    assert not any(p.name.startswith('.') and 'partial' in p.name for p in tmp_path.iterdir())


def test_fleet_bad_options_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        fleet.main([str(tmp_path / 'x'), '--start-date', '2025-02-30'])
    assert exc.value.code == 2
    assert "--start-date must be an ISO 8601 date YYYY-MM-DD, got '2025-02-30'" in capsys.readouterr().err
    assert run_main(fleet.main, [str(tmp_path / 'y'), '--growth', '0.1', '--span-days', '3650', '--drives', '2',
                                 '--quiet']) == 2
    assert 'leaves (0, 0.5] rad' in capsys.readouterr().err
    assert not (tmp_path / 'y').exists()


# ------------------------------------------------------------------ drive.yaml validation
GOOD_META = 'vehicle_id: veh007\ndate: 2025-03-14\nalpha_true: 0.031\nodometer_km: 1200\n'


@pytest.mark.parametrize('text, pattern', [
    ('date: 2025-03-14\n', r"key 'vehicle_id': missing"),
    ('vehicle_id: 7\ndate: 2025-03-14\n', r"key 'vehicle_id': must be a string, got 7 \(int; quote it"),
    ('vehicle_id: "a b"\ndate: 2025-03-14\n', r"key 'vehicle_id': 'a b' is not 1-64 letters"),
    ('vehicle_id: v\ndate: 2025-13-01\n', r"key 'date': '2025-13-01' is not an ISO 8601 date"),
    ('vehicle_id: v\ndate: 14.03.2025\n', r"key 'date': '14.03.2025' is not an ISO 8601 date"),
    ('vehicle_id: v\ndate: 1900-01-01\n', r"key 'date': year 1900 is outside \[1990, 2100\]"),
    ('vehicle_id: v\ndate: 2025-03-14\nalpha_true: 0.8\n', r"key 'alpha_true': must be a finite number within "
                                                          r"\(0, 0.5\] rad, got 0.8"),
    ('vehicle_id: v\ndate: 2025-03-14\nalpha_true: .nan\n', r"key 'alpha_true': must be a finite number"),
    ('vehicle_id: v\ndate: 2025-03-14\nalpha_true: "0.03"\n', r"key 'alpha_true': must be a number \(rad\)"),
    ('vehicle_id: v\ndate: 2025-03-14\nalpha_true: true\n', r"key 'alpha_true': must be a number"),
    ('vehicle_id: v\ndate: 2025-03-14\nodometer_km: -5\n', r"key 'odometer_km': must be a finite number within "
                                                          r"\[0, 5e\+06\] km"),
    ('vehicle_id: v\ndate: 2025-03-14\nodometer: 5\n', r"key 'odometer': unknown key .*did you mean 'odometer_km'"),
    ('- vehicle_id\n', r'must be a mapping of vehicle_id, date, alpha_true, odometer_km, got list'),
    ('vehicle_id: [v\n', r'line 2, column 1: not valid YAML'),
])
def test_drive_yaml_errors_name_file_and_key(tmp_path, text, pattern):
    path = tmp_path / 'drive.yaml'
    path.write_text(text)
    with pytest.raises(DriveMetaError, match=pattern) as exc:
        load_drive_meta(tmp_path)
    assert str(exc.value).startswith(str(path) + ':')


def test_drive_yaml_good_and_round_trip(tmp_path):
    (tmp_path / 'drive.yaml').write_text(GOOD_META)
    m = load_drive_meta(tmp_path / 'drive.yaml')
    assert (m.vehicle_id, m.date, m.alpha_true, m.odometer_km) == ('veh007', datetime.date(2025, 3, 14), 0.031, 1200.0)
    (tmp_path / 'drive.yaml').write_text('vehicle_id: v1\ndate: "2025-03-14T08:30:00"\n')
    t = load_drive_meta(tmp_path)
    assert t.date_iso == '2025-03-14T08:30:00' and t.alpha_true is None and t.when.hour == 8
    (tmp_path / 'drive.yaml').write_text(drive_meta_text(m))
    assert load_drive_meta(tmp_path) == m
    with pytest.raises(DriveMetaError, match='missing drive metadata file'):
        load_drive_meta(tmp_path / 'nope')


# ------------------------------------------------------------------ batch: inputs, progress
def test_inputs_expand_to_every_dataset_with_names(fleet_dir, fleet_index, tmp_path):
    paths = sorted(d['path'] for v in fleet_index['vehicles'] for d in v['drives'])
    assert [t.name for t in batch.expand_inputs([str(fleet_dir)], tmp_path)] == paths
    glob_tasks = batch.expand_inputs([str(fleet_dir / 'veh002' / '2025-*'), str(fleet_dir / paths[0])], tmp_path)
    assert sorted(t.name for t in glob_tasks) == [paths[0]] + [p for p in paths if p.startswith('veh002')]
    assert batch.is_batch([str(fleet_dir)]) and batch.is_batch([str(fleet_dir / '**' / '*_1')])
    assert not batch.is_batch([str(fleet_dir / paths[0])])         # one data set: today's single replay
    with pytest.raises(ValueError, match='the glob matches nothing'):
        batch.expand_inputs([str(fleet_dir / 'veh9*')], tmp_path)
    with pytest.raises(ValueError, match='no such data set folder, CAN log or bag'):
        batch.expand_inputs([str(fleet_dir / 'missing'), str(fleet_dir)], tmp_path)


def test_drive_progress_line_has_count_rate_and_eta():
    now = [100.0]
    stream = io.StringIO()
    p = batch.DriveProgress(6, stream=stream, clock=lambda: now[0])
    now[0] = 110.0
    p(3)       # 3 drives in 10 s: 18 drives/min, 3 left at 0.3/s: 10 s
    now[0] = 120.0
    p(6)
    assert stream.getvalue().splitlines() == [
        'replaying: 3/6 drives ( 50 %, 18.0 drives/min, 10 s, ETA 10 s)',
        'replaying: 6/6 drives (100 %, 18.0 drives/min, 20 s, done)']


# ------------------------------------------------------------------ batch on the fleet
def test_batch_table_rows_and_estimates(local_batch, fleet_index):
    rc, out, rows = local_batch
    assert rc == 0
    assert list(rows[0]) == list(batch.COLUMNS) + ['alpha_true']
    want = [(v['vehicle_id'], d['date'], d['path'], d['alpha_true']) for v in fleet_index['vehicles']
            for d in v['drives']]
    assert [(r['vehicle_id'], r['date'], r['drive']) for r in rows] == [w[:3] for w in want]
    for r, w in zip(rows, want):
        assert r['input_kind'] == 'dataset' and r['error'] == '' and r['quality'] in ('ok', 'degraded')
        assert float(r['alpha_true']) == w[3]
        if r['quality'] == 'ok':
            assert abs(float(r['alpha_hat']) / w[3] - 1) < 0.03, r
        assert 0 < float(r['alpha_sigma']) < 0.2 * float(r['alpha_hat'])
        assert int(r['traverses']) >= 3
        assert float(r['duration_s']) == pytest.approx(float(SECONDS), abs=0.05)
        summary = json.loads((out / 'drives' / r['drive'] / 'summary.json').read_text())
        assert summary['alpha_hat'] == float(r['alpha_hat']) and summary['quality'] == r['quality']
        assert not list((out / 'drives' / r['drive']).glob('*.png'))      # --no-plots
    assert sum(r['quality'] == 'ok' for r in rows) >= 4


def test_parquet_equals_csv_and_trend_png(local_batch):
    import pyarrow.parquet as pq
    _, out, rows = local_batch
    table = pq.read_table(out / 'fleet_summary.parquet')
    assert table.column_names == list(rows[0])
    assert str(table.schema.field('alpha_hat').type) == 'double'
    assert str(table.schema.field('traverses').type) == 'int64'
    for r, p in zip(rows, table.to_pylist()):
        for k, v in r.items():
            if isinstance(p[k], float):
                assert float(v) == p[k], k
            elif isinstance(p[k], int):
                assert int(v) == p[k], k
            else:
                assert v == ('' if p[k] is None else p[k]), k
    png = (out / 'alpha_trend.png').read_bytes()
    assert png[:8] == b'\x89PNG\r\n\x1a\n' and len(png) > 20_000


def test_batch_survives_bad_drives(fleet_dir, fleet_index, tmp_path):
    good = fleet_dir / fleet_index['vehicles'][0]['drives'][0]['path']
    bad = tmp_path / 'in' / 'bad_row'
    shutil.copytree(good, bad)
    lines = (bad / 'engine_pulses.csv').read_text().splitlines(keepends=True)
    lines[50] = '0.12x\n'                                                      # data row 50, file line 51
    (bad / 'engine_pulses.csv').write_text(''.join(lines[:200]))              # and truncated
    meta = tmp_path / 'in' / 'bad_meta'
    shutil.copytree(good, meta)
    (meta / 'drive.yaml').write_text('vehicle_id: veh001\ndate: yesterday\n')
    out = tmp_path / 'out'
    rc = replay_mod.main([str(good), str(bad), str(meta), '--out', str(out), '--workers', '2', '--no-plots',
                          '--quiet'])
    assert rc == 3
    rows = {Path(r['input']).name: r for r in _csv_rows(out / 'fleet_summary.csv')}
    assert len(rows) == 3
    assert rows[good.name]['quality'] == 'ok' and rows[good.name]['error'] == ''
    r = rows['bad_row']
    assert r['quality'] == 'error' and r['alpha_hat'] == '' and r['vehicle_id'] == 'veh001'
    assert 'engine_pulses.csv' in r['error'] and 'data row 50 (file line 51)' in r['error'], r['error']
    m = rows['bad_meta']
    assert m['quality'] == 'error' and "drive.yaml: key 'date': 'yesterday' is not an ISO 8601 date" in m['error']
    assert sorted(p.name for p in (out / 'drives').rglob('summary.json')) == ['summary.json']   # only the good one
    assert (out / 'alpha_trend.png').is_file()


def test_batch_bad_options_exit_2_nothing_written(fleet_dir, tmp_path, capsys):
    out = tmp_path / 'o'
    one = next(fleet_dir.glob('veh001/*_1'))
    assert run_main(replay_mod.main, [str(fleet_dir / 'nothing*'), '--out', str(out)]) == 2
    assert 'the glob matches nothing' in capsys.readouterr().err
    assert run_main(replay_mod.main, [str(one), '--out', str(out), '--workers', '2']) == 2
    assert '--workers/--scheduler: only for a batch' in capsys.readouterr().err
    assert run_main(replay_mod.main, [str(fleet_dir), '--out', str(out), '--workers', '1',
                                      '--scheduler', 'tcp://127.0.0.1:9']) == 2
    assert '--workers: not with --scheduler' in capsys.readouterr().err
    assert not out.exists()


def test_dask_local_cluster_gives_the_same_table(local_batch, fleet_dir, tmp_path):
    """The drives of veh001 (3 of the 6, to keep the test short) on a LocalCluster: the local pool's rows."""
    from dask.distributed import LocalCluster
    _, _, rows = local_batch
    local = {(r['vehicle_id'], r['date']): r for r in rows if r['vehicle_id'] == 'veh001'}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address=None) as cluster:
        res = batch.run_batch([str(fleet_dir / 'veh001' / '*')], tmp_path / 'dask', batch.ReplayOptions(plots=False),
                              scheduler=cluster.scheduler_address, quiet=True)
    assert res.exit_code == 0 and res.backend.startswith('dask tcp://127.0.0.1:')
    dask_rows = _csv_rows(tmp_path / 'dask' / 'fleet_summary.csv')
    assert sorted((r['vehicle_id'], r['date']) for r in dask_rows) == sorted(local) and len(local) == 3
    for b in dask_rows:
        a = local[(b['vehicle_id'], b['date'])]
        assert a['alpha_hat'] == b['alpha_hat'] and a['alpha_sigma'] == b['alpha_sigma']   # bit for bit
        assert a['drive'].endswith('/' + b['drive'])          # names below the inputs' common folder
        same = [k for k in a if k not in ('wall_s', 'drive')]
        assert {k: a[k] for k in same} == {k: b[k] for k in same}
    assert all(float(r['wall_s']) > 0 for r in dask_rows)
