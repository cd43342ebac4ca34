"""Quality verdicts of the replay on data that parses but is wrong (issue 10, section 1).

Each case the issue found is here: spurious wheel edges, a wrong tooth
count in vehicle.yaml, engine stamps in milliseconds, the ECS log on
another clock, ECS speed in rpm, logs whose spans do not overlap. The gates
are also tested one by one against hand-computed figures.
"""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from backlash_estimator import quality as Q
from backlash_estimator import replay as replay_mod
from backlash_estimator.size_estimator import SizeEstimator, SizeParams
from backlash_common.vehicle import default_vehicle
from powertrain_sim import generate

HEADER_ECS = 't,torque_request,engine_torque,engine_speed'


@pytest.fixture(scope='module')
def good(tmp_path_factory):
    """20 s estimation drive, true alpha 0.029, guess 0.0145 (as tests/test_replay.py)."""
    out = tmp_path_factory.mktemp('quality') / 'good'
    assert generate.main([str(out), '--seconds', '20', '--seed', '3', '--tooth-error', '0.0015',
                          '--guess-alpha', '0.0145', '--quiet']) == 0
    return out


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    (dst / '.backlash-result.json').unlink(missing_ok=True)
    return dst


def _read(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=',', skiprows=1, ndmin=2)


def _write(path: Path, header: str, data: np.ndarray, fmt: str = '%.9f') -> None:
    np.savetxt(path, data, delimiter=',', header=header, comments='', fmt=fmt)


def _run(folder: Path, out: Path, capsys, *extra) -> tuple:
    rc = replay_mod.main([str(folder), '--out', str(out), '--no-plots', *extra])
    text = capsys.readouterr().out
    summary = json.loads((out / 'summary.json').read_text()) if (out / 'summary.json').exists() else None
    return rc, text, summary


def _gates(summary: dict) -> dict:
    return {c['gate']: c['level'] for c in summary['quality_checks']}


# ----------------------------------------------------------------- whole replays
def test_good_drive_is_ok_with_its_uncertainty(good, tmp_path, capsys):
    rc, text, s = _run(good, tmp_path / 'out', capsys)
    assert rc == 0 and s['quality'] == 'ok', s['quality_reasons']
    assert s['quality_reasons'] == []
    u = s['alpha_uncertainty']
    assert s['alpha_is_estimate'] and s['alpha_hat'] == pytest.approx(u['alpha_hat_rad'])
    assert abs(s['alpha_hat'] - 0.029) / 0.029 < 0.03
    # the filter's sigma: a few per cent of alpha, well below the guess's 100 %
    assert 0 < u['alpha_sigma_filter_rad'] < 0.2 * s['alpha_hat']
    assert u['alpha_traverses'] == s['traverses_detected'] >= 3
    assert len(u['alpha_per_traverse']) >= 3
    assert u['alpha_spread_rad'] is not None and u['alpha_spread_rad'] < 0.1 * s['alpha_hat']
    # a stiffer shaft twists less: the offsets need a larger gap to match (and vice versa)
    shift = u['alpha_stiffness_shift_rad']
    assert shift['k_minus_10pct'] < 0 < shift['k_plus_10pct']
    assert 0.02 < abs(shift['k_plus_10pct']) / s['alpha_hat'] < 0.3
    # the console states alpha as the load-side half gap in rad and degrees
    assert f"= {s['alpha_hat']:.5f} rad = {math.degrees(s['alpha_hat']):.3f} deg" in text
    assert 'half the backlash gap, load side' in text and 'quality: OK' in text
    assert s['units']['alpha_hat'].startswith('rad')
    first = (tmp_path / 'out' / 'estimates.csv').read_text().splitlines()[0]
    assert first.startswith('t,alpha_hat')


def test_spurious_wheel_edges_are_invalid_and_no_estimate_is_printed(good, tmp_path, capsys):
    """10 % spurious wheel edges (issue: alpha_hat printed five times the truth, exit 0)."""
    bad = _copy(good, tmp_path / 'spurious')
    w = _read(bad / 'wheel_pulses.csv')[:, 0]
    rng = np.random.default_rng(0)
    extra = rng.uniform(w[0], w[-1], int(0.1 * len(w)))
    _write(bad / 'wheel_pulses.csv', 't', np.unique(np.r_[w, extra])[:, None])
    rc, text, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 3 and s['quality'] == 'invalid'
    assert _gates(s)['edges_wheel'] == 'invalid'
    check = next(c for c in s['quality_checks'] if c['gate'] == 'edges_wheel')
    assert check['value'] > 0.05
    if not s['alpha_is_estimate']:
        assert s['alpha_hat'] is None and 'NO ESTIMATE' in text
        assert 'alpha (half the backlash gap' not in text
    assert 'quality: INVALID' in text
    # the estimates are written, and marked
    first = (tmp_path / 'out' / 'estimates.csv').read_text().splitlines()[0]
    assert first.startswith('# quality: invalid')


def test_few_spurious_edges_degrade(good, tmp_path, capsys):
    bad = _copy(good, tmp_path / 'spurious2')
    w = _read(bad / 'wheel_pulses.csv')[:, 0]
    extra = np.random.default_rng(1).uniform(w[0], w[-1], int(0.02 * len(w)))
    _write(bad / 'wheel_pulses.csv', 't', np.unique(np.r_[w, extra])[:, None])
    rc, _, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 0 and s['quality'] == 'degraded', s['quality_reasons']
    assert _gates(s)['edges_wheel'] == 'degraded'
    assert abs(s['alpha_hat'] - 0.029) / 0.029 < 0.05


@pytest.mark.parametrize('key,value', [('wheel_teeth', 44), ('engine_teeth', 36)])
def test_wrong_tooth_count_is_invalid(good, tmp_path, capsys, key, value):
    """Issue: the initial guess printed as if it were an estimate."""
    bad = _copy(good, tmp_path / key)
    v = yaml.safe_load((bad / 'vehicle.yaml').read_text())
    v[key] = value
    (bad / 'vehicle.yaml').write_text(yaml.safe_dump(v, sort_keys=False))
    rc, text, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 3 and s['quality'] == 'invalid'
    assert _gates(s)['gear_ratio'] == 'invalid'
    assert any('wheel_teeth' in r for r in s['quality_reasons'])
    if key == 'engine_teeth':
        assert _gates(s)['gap_pattern'] == 'invalid'
    assert s['alpha_hat'] is None and 'NO ESTIMATE' in text


def test_engine_stamps_in_milliseconds_are_invalid(good, tmp_path, capsys):
    bad = _copy(good, tmp_path / 'ms')
    e = _read(bad / 'engine_pulses.csv')[:, 0]
    _write(bad / 'engine_pulses.csv', 't', (e * 1e3)[:, None], '%.6f')
    rc, _, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 3 and _gates(s)['overlap'] == 'invalid'
    assert any('milliseconds' in r for r in s['quality_reasons'])


def test_ecs_log_on_another_clock_is_invalid(good, tmp_path, capsys):
    """ECS stamps 8 s ahead of the pulse timer, beyond the alignment's search range."""
    bad = _copy(good, tmp_path / 'clock')
    a = _read(bad / 'ecs.csv')
    a[:, 0] += 8.0
    _write(bad / 'ecs.csv', HEADER_ECS, a)
    rc, _, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 3 and s['quality'] == 'invalid', s['quality_reasons']
    gates = _gates(s)
    assert gates['ecs_speed'] != 'ok' and gates['overlap'] != 'ok'


def test_ecs_speed_in_rpm_is_named(good, tmp_path, capsys):
    """An ECS speed in rpm: the data-set reader refuses it when it leaves the
    plausible rad/s range (this drive reaches 2002 rpm); within it the verdict
    is degraded (the clock cannot be checked) and names rpm."""
    bad = _copy(good, tmp_path / 'rpm')
    a = _read(bad / 'ecs.csv')
    a[:, 3] *= 60 / (2 * math.pi)
    _write(bad / 'ecs.csv', HEADER_ECS, a)
    with pytest.raises(replay_mod.DatasetError, match=r"engine_speed.*rpm"):
        replay_mod.main([str(bad), '--out', str(tmp_path / 'out'), '--quiet'])
    a[:, 3] = np.minimum(a[:, 3], 1900.0)  # within the range: the replay runs
    _write(bad / 'ecs.csv', HEADER_ECS, a)
    rc, _, s = _run(bad, tmp_path / 'out', capsys)
    assert rc == 0 and s['quality'] == 'degraded', s['quality_reasons']
    assert any('rpm' in r for r in s['quality_reasons'])
    assert abs(s['alpha_hat'] - 0.029) / 0.029 < 0.03  # the estimate itself is fine


def test_logs_without_common_time_are_bad_input(good, tmp_path, capsys):
    """Issue: an IndexError traceback."""
    bad = _copy(good, tmp_path / 'apart')
    a = _read(bad / 'ecs.csv')
    a[:, 0] += 100.0
    _write(bad / 'ecs.csv', HEADER_ECS, a)
    with pytest.raises(replay_mod.DatasetError, match=r'ecs\.csv shares no time'):
        replay_mod.main([str(bad), '--out', str(tmp_path / 'out'), '--quiet'])
    assert not (tmp_path / 'out').exists()
    assert replay_mod.run_main(replay_mod.main, [str(bad), '--out', str(tmp_path / 'out'),
                                                 '--quiet']) == 2


def test_thresholds_file_changes_the_verdict(good, tmp_path, capsys):
    strict = tmp_path / 'strict.yaml'
    strict.write_text('quality:\n  min_traverses: 1000\n')
    rc, _, s = _run(good, tmp_path / 'out', capsys, '--quality', str(strict))
    assert rc == 0 and s['quality'] == 'degraded'
    assert _gates(s)['traverses'] == 'degraded'


# ----------------------------------------------------------------- gates, by hand
def test_edge_share_by_hand():
    c = {'wheel_accepted': 900, 'wheel_spurious': 60, 'wheel_duplicates': 30, 'wheel_lost': 10,
         'wheel_backwards': 0, 'wheel_invalid': 10}
    rejected, inserted, share = Q.edge_shares(c, 'wheel')
    assert (rejected, inserted) == (100, 10)
    assert share == pytest.approx(110 / 1000)
    th = Q.QualityThresholds()
    assert Q.check_edges(c, 'wheel', th).level == 'invalid'
    c['wheel_spurious'] = c['wheel_duplicates'] = c['wheel_invalid'] = 0
    assert Q.check_edges(c, 'wheel', th).level == 'degraded'   # 10 / 910 = 1.1 %
    c['wheel_lost'] = 0
    assert Q.check_edges(c, 'wheel', th).level == 'ok'


def test_overlap_by_hand():
    th = Q.QualityThresholds()
    full = {'a': (0.0, 60.0), 'b': (0.0, 60.0), 'c': (0.0, 60.0)}
    assert Q.check_overlap(full, th).level == 'ok'
    part = {'a': (0.0, 60.0), 'b': (0.0, 60.0), 'c': (20.0, 80.0)}
    chk = Q.check_overlap(part, th)
    assert chk.level == 'degraded' and chk.value == pytest.approx(40 / 60)
    short = {'a': (0.0, 60.0), 'b': (0.0, 60.0), 'c': (55.0, 115.0)}
    assert Q.check_overlap(short, th).level == 'invalid'   # 5 s < min_common_s


def test_traverse_estimates_one_per_side_change():
    # modes at the size rate: wait+, est+ (paused once), wait-, est-, wait+, est+
    mode = np.array([0, 2, 2, 0, 2, 1, 3, 3, 0, 2, 2])
    alpha = np.arange(len(mode), dtype=float)
    t = 0.01 * np.arange(len(mode))
    per = Q.per_traverse_estimates(t, alpha, mode)
    # est+ phases end at 2 and 4 (same side: only 4 counts, and only once both
    # sides are known), est- ends at 7, est+ at 10
    assert [a for _, a in per] == [7.0, 10.0]


def test_filter_sigma_fixed_point_and_growth():
    v = default_vehicle()
    est = SizeEstimator(v, SizeParams())
    p_oo = float(est.P[6, 6])
    qdt = est.params.q_theta_o * est.dt
    prior = 2 * v.alpha ** 2 + p_oo
    # theta_o+ estimated for a long time: its variance reaches the DARE value
    # p_oo (the fixed point); theta_o- only random-walks from its prior
    long_est = np.full(5000, 2)
    sig = Q.filter_sigma(long_est, est, v.alpha)
    assert sig == pytest.approx(0.5 * math.sqrt(p_oo + prior + 5000 * qdt), rel=1e-3)
    # never estimated: the prior (sigma = the guess) plus the random walk
    never = np.zeros(100, dtype=int)
    expected = 0.5 * math.sqrt(2 * (2 * v.alpha ** 2 + p_oo + 100 * qdt))
    assert Q.filter_sigma(never, est, v.alpha) == pytest.approx(expected, rel=1e-9)


def test_innovation_ratio_limits():
    th = Q.QualityThresholds()
    inn = {'size': {'nis_ratio': 0.3}, 'state': {'contact': {'nis_ratio': 0.1},
                                                 'backlash': {'nis_ratio': None}}}
    assert Q.check_innovations(inn, th).level == 'ok'
    inn['state']['contact']['nis_ratio'] = 5.0
    assert Q.check_innovations(inn, th).level == 'degraded'
    inn['size']['nis_ratio'] = 40.0
    chk = Q.check_innovations(inn, th)
    assert chk.level == 'invalid' and 'size estimator' in chk.text


def test_innovation_ratio_is_one_for_white_noise_of_the_expected_size():
    """Innovations drawn from N(0, S) give a NIS ratio of 1 (mean i' S^-1 i = 2)."""
    v = default_vehicle()
    est = SizeEstimator(v, SizeParams())
    s = est._s_expected
    rng = np.random.default_rng(0)
    innov = rng.multivariate_normal([0, 0], s, size=20000)
    est._isum = [np.sum(innov[:, 0] ** 2), np.sum(innov[:, 1] ** 2),
                    np.sum(innov[:, 0] * innov[:, 1]), len(innov)]
    assert est.innovation_consistency()['nis_ratio'] == pytest.approx(1.0, abs=0.03)


def test_thresholds_file_errors_name_the_file_and_key(tmp_path):
    f = tmp_path / 'q.yaml'
    f.write_text('quality:\n  edge_share_invalid: 2.0\n')
    with pytest.raises(ValueError, match=r"q\.yaml.*edge_share_invalid"):
        Q.load_thresholds(f)
    f.write_text('quality:\n  no_such_gate: 1\n')
    with pytest.raises(ValueError, match=r"q\.yaml.*no_such_gate"):
        Q.load_thresholds(f)
    f.write_text('quality:\n  nis_degraded: 50\n  nis_invalid: 30\n')
    with pytest.raises(ValueError, match=r"nis_degraded"):
        Q.load_thresholds(f)
    f.write_text('quality: [1, 2\n')
    with pytest.raises(ValueError, match=r"q\.yaml.*YAML"):
        Q.load_thresholds(f)
    assert Q.load_thresholds() == Q.QualityThresholds()  # the shipped file holds the defaults
