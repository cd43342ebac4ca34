"""Offline replay of a raw pulse data set through the estimators (backlash_estimator.replay).

Outputs (module docstring of replay.py, SPEC sections 3 and 5): estimates.csv with
t, alpha_hat, alpha_hat_filtered, theta_o_pos, theta_o_neg, size_mode, theta_b_hat,
theta_d_hat, omega_m_hat, omega_l_hat, state_mode at 1 kHz; summary.json; PNGs.
Bad input: exit code 2, a message naming file, row and column, nothing written.
"""
from __future__ import annotations

import csv
import json
import math
import shutil

import numpy as np
import pytest

from backlash_estimator import replay as replay_mod
from backlash_estimator.dataset_io import load_dataset
from powertrain_sim import generate
from backlash_common.cli import run_main

COLUMNS = ['t', 'alpha_hat', 'alpha_hat_filtered', 'theta_o_pos', 'theta_o_neg', 'size_mode',
           'theta_b_hat', 'theta_d_hat', 'omega_m_hat', 'omega_l_hat', 'state_mode']
METRIC_KEYS = ('alpha_error', 'traverses_to_converge', 'theta_b_rms_error',
               'contact_time_error_median', 'contact_time_error_max')
PNGS = ('alpha.png', 'startup.png', 'switching.png', 'theta_b.png', 'theta_d.png')


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    """20 s estimation drive, wheel tooth error 1.5 mrad, true alpha 0.029, guess 0.0145."""
    out = tmp_path_factory.mktemp('replay') / 'drive20'
    assert generate.main([str(out), '--seconds', '20', '--seed', '3', '--tooth-error', '0.0015',
                          '--guess-alpha', '0.0145', '--quiet']) == 0
    return out


@pytest.fixture(scope='module')
def replayed(drive, tmp_path_factory):
    out = tmp_path_factory.mktemp('replay_out') / 'out'
    rc = replay_mod.main([str(drive), '--out', str(out), '--quiet'])
    with open(out / 'estimates.csv', newline='') as f:
        rows = list(csv.reader(f))
    summary = json.loads((out / 'summary.json').read_text())
    return rc, out, rows, summary


# ----------------------------------------------------------------- outputs
def test_exit_code_zero(replayed):
    assert replayed[0] == 0


def test_estimates_csv_columns(replayed):
    _, _, rows, _ = replayed
    assert rows[0] == COLUMNS


def test_estimates_csv_rate_and_span(replayed, drive):
    _, _, rows, _ = replayed
    t = np.array([float(r[0]) for r in rows[1:]])
    dt = np.diff(t)
    # 1 kHz, written with %.6f: every step 1 ms to the microsecond
    assert np.all(np.abs(dt - 1e-3) < 1.5e-6)
    # the whole drive: from the third edge of each sensor to the last one (20 s)
    assert t[0] < 0.1 and t[-1] > 19.9
    assert len(t) == pytest.approx(20000, abs=100)
    assert all(len(r) == len(COLUMNS) for r in rows[1:])


def test_estimates_csv_modes(replayed):
    _, _, rows, _ = replayed
    size_mode = {r[5] for r in rows[1:]}
    state_mode = {r[10] for r in rows[1:]}
    assert size_mode <= {'wait+', 'wait-', 'est+', 'est-'}
    assert {'est+', 'est-'} <= size_mode          # both sides were estimated
    assert state_mode == {'contact', 'backlash'}


def test_estimates_csv_numbers(replayed):
    _, _, rows, summary = replayed
    num = np.array([[float(r[k]) for k in (1, 2, 3, 4, 6, 7, 8, 9)] for r in rows[1:]])
    assert np.all(np.isfinite(num))
    a, tp, tn = num[:, 0], num[:, 2], num[:, 3]
    # alpha_hat = (theta_o+ - theta_o-)/2 (Paper V eq. 21), to the CSV's 9 digits
    np.testing.assert_allclose(a, (tp - tn) / 2, rtol=0, atol=1e-8)
    # theta_b_hat stays within the (filtered) gap the state estimator uses
    assert np.all(np.abs(num[:, 4]) <= num[:, 1] * (1 + 1e-8) + 1e-12)
    assert summary['alpha_hat'] == pytest.approx(a[-1], rel=1e-8)


def test_summary_keys(replayed):
    _, _, _, s = replayed
    for key in ('alpha_hat', 'traverses_detected') + METRIC_KEYS:
        assert key in s, key
    assert s['alpha_initial_guess'] == 0.0145
    assert s['traverses_detected'] >= 6


def test_summary_metrics_consistent(replayed):
    """alpha_error is |alpha_hat - alpha|/alpha (SPEC section 5) with alpha = 0.029."""
    _, _, _, s = replayed
    assert s['alpha_true'] == 0.029
    assert s['alpha_error'] == pytest.approx(abs(s['alpha_hat'] - 0.029) / 0.029, rel=1e-9)
    assert s['alpha_error'] <= 0.03
    # measured on this 20 s drive: converged after 3 of 9 traverses, theta_b RMS
    # error 14 % of alpha (over the whole drive, the first traverses on the guess)
    assert isinstance(s['traverses_to_converge'], int) and 1 <= s['traverses_to_converge'] <= 6
    assert 0 <= s['contact_time_error_median'] <= s['contact_time_error_max']
    assert 0 < s['theta_b_rms_error'] < 0.25
    assert s['quality'] == 'ok', s['quality_reasons']


def test_pngs_written(replayed):
    _, out, _, _ = replayed
    for name in PNGS:
        data = (out / name).read_bytes()
        assert len(data) > 1000, name
        assert data[:8] == b'\x89PNG\r\n\x1a\n', name
    # no temporary file left behind
    assert not list(out.glob('*.part'))


# ----------------------------------------------------------------- bad input
def _copy(drive, tmp_path):
    bad = tmp_path / 'bad'
    shutil.copytree(drive, bad)
    return bad


def _edit_lines(path, fn):
    lines = path.read_text().splitlines()
    fn(lines)
    path.write_text('\n'.join(lines) + '\n')


def _swap_rows(lines):
    # data row r is lines[r] (line 0 the header): swap data rows 10 and 11
    lines[10], lines[11] = lines[11], lines[10]


def _duplicate_row(lines):
    lines[21] = lines[20]


def _nan_in_ecs(lines):
    header = lines[0].split(',')
    cells = lines[5].split(',')
    cells[header.index('torque_request')] = 'nan'
    lines[5] = ','.join(cells)


def _nan_in_truth(lines):
    header = lines[0].split(',')
    cells = lines[5].split(',')
    cells[header.index('theta_b')] = 'nan'
    lines[5] = ','.join(cells)


def _drop_engine_torque(lines):
    header = lines[0].split(',')
    k = header.index('engine_torque')
    for n, line in enumerate(lines):
        cells = line.split(',')
        del cells[k]
        lines[n] = ','.join(cells)


def _bad_vehicle_key(lines):
    lines.append('stiffness: 10000.0')


def _negative_k(lines):
    for n, line in enumerate(lines):
        if line.startswith('k:'):
            lines[n] = 'k: -10000.0'


@pytest.mark.parametrize('file,edit,words', [
    ('engine_pulses.csv', _swap_rows, ['data row 11 (file line 12)', "column 't'", 'before']),
    ('wheel_pulses.csv', _duplicate_row, ['data row 21 (file line 22)', "column 't'", 'duplicate']),
    ('ecs.csv', _nan_in_ecs, ['data row 5 (file line 6)', "column 'torque_request'", 'not finite']),
    ('ecs.csv', _drop_engine_torque, ['file line 1', "column 'engine_torque'", 'missing']),
    ('vehicle.yaml', _bad_vehicle_key, ["key 'stiffness'", 'unknown']),
    ('vehicle.yaml', _negative_k, ["key 'k'"]),
    ('wheel_pulses.csv', None, ['missing']),
    # (read after the prefilter worker started: refused all the same, nothing written)
    ('truth.csv', _nan_in_truth, ['data row 5 (file line 6)', "column 'theta_b'", 'not finite']),
], ids=['not-increasing', 'duplicate', 'nan', 'missing-column', 'vehicle-key', 'vehicle-value',
        'missing-file', 'truth-nan'])
def test_bad_input_exit_2_nothing_written(drive, tmp_path, capsys, file, edit, words):
    bad = _copy(drive, tmp_path)
    if edit is None:
        (bad / file).unlink()
    else:
        _edit_lines(bad / file, edit)
    out = tmp_path / 'out'
    rc = run_main(replay_mod.main, [str(bad), '--out', str(out), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2
    assert file in err, err
    for w in words:
        assert w in err, (w, err)
    assert 'Traceback' not in err
    assert not out.exists() or not any(out.iterdir())


def test_bad_input_into_existing_folder_leaves_it_alone(drive, tmp_path, capsys):
    """A previous result in OUT survives a refused input untouched."""
    bad = _copy(drive, tmp_path)
    _edit_lines(bad / 'ecs.csv', _nan_in_ecs)
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'summary.json').write_text('{"old": true}\n')
    rc = run_main(replay_mod.main, [str(bad), '--out', str(out), '--quiet'])
    capsys.readouterr()
    assert rc == 2
    assert sorted(p.name for p in out.iterdir()) == ['summary.json']
    assert (out / 'summary.json').read_text() == '{"old": true}\n'


def test_missing_input_folder(tmp_path, capsys):
    out = tmp_path / 'out'
    rc = run_main(replay_mod.main, [str(tmp_path / 'nowhere'), '--out', str(out), '--quiet'])
    err = capsys.readouterr().err
    assert rc == 2 and 'nowhere' in err
    assert not out.exists()


# ----------------------------------------------------------------- external drive
def test_external_drive(tmp_path, external_drive_a):
    """Truth alpha 0.031 rad, vehicle.yaml's guess 0.015 rad (measured here: 0.03123)."""
    out = tmp_path / 'ext'
    assert replay_mod.main([str(external_drive_a), '--out', str(out), '--quiet']) == 0
    s = json.loads((out / 'summary.json').read_text())
    assert s['alpha_initial_guess'] == 0.015
    assert abs(s['alpha_hat'] - 0.031) / 0.031 <= 0.03
    assert s['traverses_detected'] >= 6


# ----------------------------------------------------------------- prefilter (thesis Figs. 6-7)
def test_prefilter_lowers_theta_b_error(drive, replayed):
    """Without the prefilters the estimators see the raw count angle (0.13 rad wheel teeth,
    coarser than the 0.058 rad gap): theta_b must be much worse."""
    _, _, _, with_pf = replayed
    ds = load_dataset(drive)
    without = replay_mod.replay(ds, use_prefilter=False)['summary']
    assert without['prefilter'] is False and with_pf['prefilter'] is True
    e_with, e_without = with_pf['theta_b_rms_error'], without['theta_b_rms_error']
    assert math.isfinite(e_with) and math.isfinite(e_without)
    assert e_with < 0.5 * e_without


def test_standstill_is_counted_and_direction_flagged(replayed, drive, tmp_path):
    """Without edges for 1 s on both wheels (as at a standstill, the only way to
    reverse), the decoders restart and the summary counts it and says that the
    direction is assumed forward; the drive without a pause has none.

    The car did not stop here: the edges of 1 s of driving are cut out, so the
    angles jump when they resume. The quality verdict must call that invalid
    (exit 3; measured: the size estimator's innovations 1000 x the expected).
    """
    assert replayed[3]['standstills'] == 0
    cut = _copy(drive, tmp_path)

    def pause(lines):
        keep = [lines[0]] + [x for x in lines[1:] if not 10.0 <= float(x) < 11.0]
        lines[:] = keep
    _edit_lines(cut / 'engine_pulses.csv', pause)
    _edit_lines(cut / 'wheel_pulses.csv', pause)
    out = tmp_path / 'out'
    assert replay_mod.main([str(cut), '--out', str(out), '--quiet', '--no-plots']) == 3
    s = json.loads((out / 'summary.json').read_text())
    assert s['quality'] == 'invalid'
    assert any(r.startswith('innovations:') for r in s['quality_reasons']), s['quality_reasons']
    assert s['standstills'] >= 2, s['decoder_counters']
    assert 'forward' in s['direction']


def test_the_chain_decodes_the_edges_in_chunks_as_in_one_call(drive, monkeypatch):
    """The offline chain decodes a drive's edges in chunks (bounded memory): the same estimates and
    counters, to the bit, as one call of the decoder over all of them (20 s of drive, more than 20 000
    engine edges, decoded 997 at a time)."""
    from backlash_estimator import chain as chain_mod
    ds = load_dataset(drive)
    ecs_t, ecs_u = np.asarray(ds.ecs['t']), np.asarray(ds.ecs['torque_request'])
    assert len(ds.engine_t) > 20_000

    from backlash_estimator import chain_samples

    def run(chunk):
        monkeypatch.setattr(chain_samples, '_DECODE_CHUNK', chunk)
        return chain_mod.EstimatorChain(ds.vehicle).run(ds.engine_t, ds.wheel_t, ecs_t, ecs_u)
    whole, chunked = run(10 ** 9), run(997)
    assert whole.counters == chunked.counters and whole.traverses == chunked.traverses > 0
    for k, v in whole.columns.items():
        assert np.array_equal(v, chunked.columns[k]), k
    assert np.array_equal(whole.size_inputs, chunked.size_inputs)
