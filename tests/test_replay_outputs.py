"""The replay's output folder is whole or nothing, and bad input is a clear exit 2 (issue 10).

Cases the issue found: a reused --out kept old PNGs beside new results; a
replay killed while writing left estimates.csv without summary.json; --out
naming an existing file gave a FileExistsError traceback after the whole
computation; a malformed YAML parameter file gave a yaml traceback; a
single 1e300 in an ECS cell gave estimates of 1e280; alpha: 1e300 printed a
300-digit alpha_hat; J_l or k of 1e300 blamed config/estimator.yaml.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from backlash_common.outdir import MARKER
from powertrain_sim import generate

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    out = tmp_path_factory.mktemp('rout') / 'drive'
    assert generate.main([str(out), '--seconds', '20', '--seed', '3', '--guess-alpha', '0.0145',
                          '--quiet']) == 0
    return out


def _replay(*args, timeout=120):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    return subprocess.run([sys.executable, '-m', 'backlash_estimator.replay', *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=env)


def _snapshot(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): p.read_bytes()
            for p in sorted(folder.rglob('*')) if p.is_file()}


def _partials(parent: Path, name: str) -> list:
    return [p for p in parent.iterdir() if p.name.startswith(f'.{name}.partial-')]


def test_reused_out_is_replaced_as_a_whole(drive, tmp_path):
    out = tmp_path / 'out'
    assert _replay(drive, '--out', out, '--quiet').returncode == 0
    assert (out / 'alpha.png').is_file() and (out / MARKER).is_file()
    (out / 'stale_from_another_run.png').write_bytes(b'x')
    p = _replay(drive, '--out', out, '--quiet', '--no-plots')
    assert p.returncode == 0, p.stderr
    assert sorted(f.name for f in out.iterdir()) == [MARKER, 'estimates.csv', 'summary.json']


def test_out_naming_a_file_fails_before_the_work(drive, tmp_path):
    target = tmp_path / 'a_file'
    target.write_text('keep me')
    t0 = time.monotonic()
    p = _replay(drive, '--out', target, '--quiet')
    assert p.returncode == 2 and 'Traceback' not in p.stderr
    assert str(target) in p.stderr and 'not a folder' in p.stderr
    assert target.read_text() == 'keep me'
    # refused before the replay (which takes over a second here); the bound is loose
    assert time.monotonic() - t0 < 30


def test_foreign_folder_needs_force(drive, tmp_path):
    mine = tmp_path / 'mine'
    mine.mkdir()
    (mine / 'thesis.tex').write_text('precious')
    p = _replay(drive, '--out', mine, '--quiet', '--no-plots')
    assert p.returncode == 2 and '--force' in p.stderr
    assert (mine / 'thesis.tex').read_text() == 'precious'
    p = _replay(drive, '--out', mine, '--quiet', '--no-plots', '--force')
    assert p.returncode == 0 and not (mine / 'thesis.tex').exists()


@pytest.mark.parametrize('when', ['computing', 'writing'])
def test_interrupted_replay_leaves_the_previous_result(drive, tmp_path, when):
    out = tmp_path / 'out'
    assert _replay(drive, '--out', out, '--quiet').returncode == 0
    before = _snapshot(out)
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    proc = subprocess.Popen([sys.executable, '-m', 'backlash_estimator.replay', str(drive), '--out',
                             str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env)
    deadline = time.monotonic() + 60
    try:
        if when == 'computing':
            # the progress line says it is replaying; the result folder is not made yet
            line = ''
            while 'replaying' not in line and time.monotonic() < deadline:
                line = proc.stderr.readline()
            assert 'replaying' in line
        else:
            while not _partials(tmp_path, 'out') and time.monotonic() < deadline:
                time.sleep(0.002)
            assert _partials(tmp_path, 'out'), 'the replay never started writing'
        proc.send_signal(signal.SIGTERM)
        rc = proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert rc == 143, proc.stderr.read()
    assert _snapshot(out) == before
    assert _partials(tmp_path, 'out') == []


def test_malformed_params_yaml_is_a_clear_error(drive, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('size:\n  rate: [100\n')
    p = _replay(drive, '--out', tmp_path / 'out', '--params', bad, '--quiet')
    assert p.returncode == 2 and 'Traceback' not in p.stderr
    assert str(bad) in p.stderr and 'line' in p.stderr
    assert not (tmp_path / 'out').exists()


def test_absurd_ecs_cell_is_named(drive, tmp_path):
    bad = tmp_path / 'bad'
    bad.mkdir()
    for f in drive.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    lines = (bad / 'ecs.csv').read_text().splitlines()
    cells = lines[5].split(',')
    cells[1] = '1e300'
    lines[5] = ','.join(cells)
    (bad / 'ecs.csv').write_text('\n'.join(lines) + '\n')
    p = _replay(bad, '--out', tmp_path / 'out', '--quiet')
    assert p.returncode == 2 and 'Traceback' not in p.stderr
    assert 'ecs.csv: data row 5 (file line 6)' in p.stderr and "'torque_request'" in p.stderr


@pytest.mark.parametrize('key', ['alpha', 'J_l', 'k'])
def test_absurd_vehicle_value_names_the_vehicle_file(drive, tmp_path, key):
    bad = tmp_path / 'bad'
    bad.mkdir()
    for f in drive.iterdir():
        (bad / f.name).write_bytes(f.read_bytes())
    v = yaml.safe_load((bad / 'vehicle.yaml').read_text())
    v[key] = 1e300
    (bad / 'vehicle.yaml').write_text(yaml.safe_dump(v))
    p = _replay(bad, '--out', tmp_path / 'out', '--quiet')
    assert p.returncode == 2 and 'Traceback' not in p.stderr
    assert 'vehicle.yaml' in p.stderr and repr(key) in p.stderr
    assert 'estimator.yaml' not in p.stderr
    assert len(p.stderr) < 2000  # no 300-digit numbers


def test_topics_doc_is_current():
    p = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'topics_doc.py'), '--check'],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    text = (ROOT / 'docs' / 'topics.md').read_text()
    for msg in (ROOT / 'src' / 'backlash_msgs' / 'msg').glob('*.msg'):
        assert f'backlash_msgs/{msg.stem}' in text


def test_replay_plots_label_every_axis_with_a_unit(drive, tmp_path, monkeypatch):
    """alpha.png, startup.png, switching.png, theta_b.png, theta_d.png: units on the axes,
    a title naming the window, the error of theta_b/theta_d on its own axes."""
    import re

    from backlash_estimator import plots
    from backlash_estimator import replay as replay_mod
    figs = {}
    real_save = plots._save

    def keep(fig, path):
        figs[Path(path).name] = {
            'ylabels': [a.get_ylabel() for a in fig.axes],
            'xlabel': fig.axes[-1].get_xlabel(),
            'title': (fig.axes[0].get_title() or (fig._suptitle.get_text() if fig._suptitle else ''))}
        return real_save(fig, path)
    monkeypatch.setattr(plots, '_save', keep)
    assert replay_mod.main([str(drive), '--out', str(tmp_path / 'out'), '--quiet']) == 0
    assert set(figs) == {'alpha.png', 'startup.png', 'switching.png', 'theta_b.png', 'theta_d.png'}
    unit = re.compile(r'\[[^\]]+\]')
    for name, f in figs.items():
        assert all(unit.search(y) for y in f['ylabels']), (name, f['ylabels'])
        assert unit.search(f['xlabel']), (name, f['xlabel'])
        assert re.search(r'\d+\.\d+-\d+\.\d+ s', f['title']), (name, f['title'])
    for name in ('theta_b.png', 'theta_d.png'):
        assert len(figs[name]['ylabels']) == 2 and 'error' in figs[name]['ylabels'][1]


def test_estimates_csv_written_in_chunks_is_the_same_file(tmp_path, monkeypatch):
    """estimates.csv is formatted CSV_CHUNK rows at a time (a one-hour drive's rows are not held as text at
    once): cut into 37-row chunks it is byte for byte the file of one chunk, invalid marker included."""
    import numpy as np
    from backlash_estimator import replay_output as rp
    from backlash_estimator.chain import OUTPUT_COLUMNS
    from backlash_estimator.quality import INVALID
    rng = np.random.default_rng(3)
    n = 1000
    cols = {c: rng.normal(size=n) for c in OUTPUT_COLUMNS}
    cols['t'] = np.arange(n) * 1e-3
    cols['size_mode'] = rng.integers(0, 4, n).astype(float)
    cols['state_mode'] = rng.integers(0, 2, n).astype(float)
    for quality in ('ok', INVALID):
        rp.write_csv(tmp_path / f'one_{quality}.csv', cols, quality)
        monkeypatch.setattr(rp, 'CSV_CHUNK', 37)
        rp.write_csv(tmp_path / f'many_{quality}.csv', cols, quality)
        monkeypatch.setattr(rp, 'CSV_CHUNK', 10 ** 6)
        one, many = (tmp_path / f'one_{quality}.csv').read_bytes(), (tmp_path / f'many_{quality}.csv').read_bytes()
        assert one == many and one.count(b'\n') == n + (2 if quality == INVALID else 1)
    assert not list(tmp_path.glob('*.part'))
