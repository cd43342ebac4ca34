"""The replay of a data-set folder streams (issue 12, 4b): the same results in bounded memory.

``replay INPUT`` reads the folder block by block into files on disk
(:func:`~backlash_estimator.drive_input.spill_dataset`), runs the chain on the
blocks and keeps the 1 kHz estimates in a column store. These tests run a
short drive with blocks shrunk so that every stream, the RMS error, the CSV
and the plots go through many pieces, and compare with the in-memory replay
of the loaded data set.
"""
from __future__ import annotations

import json
import math

import pytest

from backlash_estimator import column_store, drive_input, replay as replay_mod, replay_output, replay_truth, table_io
from backlash_estimator.dataset_io import load_dataset
from powertrain_sim import generate


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    out = tmp_path_factory.mktemp('stream') / 'drive'
    assert generate.main([str(out), '--seconds', '16', '--seed', '5', '--guess-alpha', '0.0145', '--quiet']) == 0
    return out


def _close(a, b, path=''):
    """Equal, floats within 1e-12 relative (a sum over blocks rounds differently from one over all)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _close(a[k], b[k], f'{path}.{k}')
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for k, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f'{path}[{k}]')
    elif isinstance(a, float) and isinstance(b, float) and math.isfinite(a):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-300), path
    else:
        assert a == b, path


def _without_runtime(s: dict) -> dict:
    return {k: v for k, v in s.items() if k not in ('wall_time_s', 'speed_vs_realtime', 'input')}


def test_the_folder_replay_is_the_in_memory_replay(drive, tmp_path):
    """Blocks as large as the files: the very same summary and estimates.csv as the replay of the loaded
    data set (what the replay did before it streamed)."""
    res = replay_mod.replay_input(drive, tmp_path / 'out', quiet=True)
    mem = replay_mod.replay(load_dataset(drive))
    try:
        def as_json(s):
            return _without_runtime(json.loads(json.dumps(s, default=float)))
        assert as_json(res['summary']) == as_json(mem['summary'])
        ref = tmp_path / 'mem.csv'
        replay_output.write_csv(ref, mem['columns'], mem['summary']['quality'])
        assert (tmp_path / 'out' / 'estimates.csv').read_bytes() == ref.read_bytes()
    finally:
        mem['columns'].close()


def test_small_blocks_give_the_same_results(drive, tmp_path, monkeypatch):
    """Files read 1000 lines at a time, edges fed 700 at a time, the RMS error over 999-row truth
    blocks, the plots decimated: estimates.csv identical, every figure of summary.json within 1e-12."""
    whole = replay_mod.replay_input(drive, tmp_path / 'whole', quiet=True)
    monkeypatch.setattr(table_io, 'BLOCK_LINES', 1000)
    monkeypatch.setattr(drive_input, 'EDGE_BLOCK', 700)
    monkeypatch.setattr(replay_truth, 'RMS_BLOCK', 999)
    monkeypatch.setattr(column_store, 'PLOT_POINTS', 3000)
    spilled = drive_input.spill_dataset(drive)
    try:
        assert spilled.engine.count > 20_000 and len(list(spilled.engine.blocks())) > 20
    finally:
        spilled.close()
    small = replay_mod.replay_input(drive, tmp_path / 'small', quiet=True)
    assert (tmp_path / 'small' / 'estimates.csv').read_bytes() == (tmp_path / 'whole' / 'estimates.csv').read_bytes()
    _close(_without_runtime(whole['summary']), _without_runtime(small['summary']))
    assert small['summary']['theta_b_rms_error'] is not None
    assert set(small['pngs']) == set(whole['pngs']) >= {'alpha.png', 'theta_b.png', 'theta_d.png'}


def test_the_spilled_files_are_deleted(drive, tmp_path, monkeypatch):
    """The stores of the inputs and the estimates live in the temporary folder until the replay ends."""
    import tempfile
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path / 'tmp'))
    (tmp_path / 'tmp').mkdir()
    replay_mod.replay_input(drive, tmp_path / 'out', quiet=True, plots=False)
    assert list((tmp_path / 'tmp').iterdir()) == []


def test_a_bad_row_late_in_a_file_writes_nothing(drive, tmp_path):
    """The check reads the whole file before the chain starts: a bad row in the last block is refused
    with its row and line, nothing is written, no spilled file stays."""
    import shutil
    bad = tmp_path / 'bad'
    shutil.copytree(drive, bad)
    f = bad / 'engine_pulses.csv'
    lines = f.read_text().splitlines()
    lines[-3] = lines[-3] + 'x'
    f.write_text('\n'.join(lines) + '\n')
    with pytest.raises(table_io.DatasetError, match=rf'engine_pulses.csv: data row {len(lines) - 3} '
                                                    rf'\(file line {len(lines) - 2}\), column .t.: .* is not a number'):
        replay_mod.replay_input(bad, tmp_path / 'out', quiet=True)
    assert not (tmp_path / 'out').exists()


def test_a_can_log_replays_the_same_in_small_blocks(drive, tmp_path, monkeypatch):
    """A CAN log's decoded edges are spilled at each drain and fed back in blocks: 300-edge blocks give
    the estimates.csv of one block, and the spilled files are gone afterwards."""
    import tempfile
    from backlash_estimator.can_log import write_log
    log = tmp_path / 'drive.blf'
    write_log(drive, log, time_offset=100.0)
    vehicle = drive / 'vehicle.yaml'
    whole = replay_mod.replay_input(log, tmp_path / 'whole', vehicle=vehicle, quiet=True, plots=False)
    monkeypatch.setattr(drive_input, 'EDGE_BLOCK', 300)
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path / 'tmp'))
    (tmp_path / 'tmp').mkdir()
    small = replay_mod.replay_input(log, tmp_path / 'small', vehicle=vehicle, quiet=True, plots=False)
    assert (tmp_path / 'small' / 'estimates.csv').read_bytes() == (tmp_path / 'whole' / 'estimates.csv').read_bytes()
    assert small['summary']['can_log']['edges']['engine'] > 3000
    assert small['summary']['alpha_hat'] == whole['summary']['alpha_hat']
    assert list((tmp_path / 'tmp').iterdir()) == []
