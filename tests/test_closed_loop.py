"""Closed-loop figures of issue 4 on the ROS-free core, with the shipped tuned parameters.

Estimated runs drive 20 s of warm-up (tip-ins and tip-outs under
``industrial``) so that alpha_hat has converged, then the evaluated tip-in;
the warm-up is shared between the laws (it does not depend on them).
"""
import json
import math

import numpy as np
import pytest

from backlash_controller import evaluate as evaluate_mod
from backlash_controller.bench import ACTIVE, CHATTER_LIMIT
from backlash_controller.closed_loop import (drive_summary, finish_loop, prepare_loop, request_chatter,
                                             run_closed_loop, run_drive, scenario_profile)
from powertrain_sim.scenarios import DriverProfile
from backlash_controller.config import load_law_params, write_law_params
from backlash_common.vehicle import default_vehicle

V = default_vehicle()
LAWS = load_law_params()


@pytest.fixture(scope='module')
def estimated_runs():
    """industrial and the active laws on estimated states, true alpha x {0.5, 1, 2}."""
    out = {}
    for scale in (1.0, 0.5, 2.0):
        loop, _, t0, a_ref = prepare_loop(V, estimated=True, alpha_scale=scale)
        names = ('industrial',) + ACTIVE if scale == 1.0 else ACTIVE
        for name in names:
            out[(name, scale)] = finish_loop(loop, name, LAWS, t0, a_ref)
    return out


@pytest.fixture(scope='module')
def true_runs():
    return {name: run_closed_loop(V, name, LAWS) for name in ('industrial', 'pid', 'pid_comp', 'switching',
                                                              'switching_mod', 'lq')}


def _best(runs):
    ind = runs[('industrial', 1.0)].metrics
    ok = [(runs[(n, 1.0)].metrics['rise_time'], n) for n in ACTIVE
          if runs[(n, 1.0)].metrics['rise_time'] is not None
          and runs[(n, 1.0)].metrics['contact_jerk'] <= ind['contact_jerk']]
    assert ok, 'no active controller reaches industrial contact jerk with estimated states'
    return min(ok)[1], ind


def test_best_active_controller_30_percent_faster_than_industrial(estimated_runs):
    best, ind = _best(estimated_runs)
    m = estimated_runs[(best, 1.0)].metrics
    assert m['rise_time'] <= 0.7 * ind['rise_time']
    assert m['contact_jerk'] <= ind['contact_jerk']


def _robust(estimated_runs, scale):
    best, ind = _best(estimated_runs)
    nominal = estimated_runs[(best, 1.0)].metrics['contact_jerk']
    m = estimated_runs[(best, scale)].metrics
    # still faster than industrial at the nominal gap (measured, lq: rise 0.306 s at 0.5 x alpha,
    # 0.362 s at 2 x, 0.250 s at 1 x; industrial 0.412 s): a law that waits out a wrong alpha misses it
    assert m['rise_time'] is not None and m['rise_time'] < ind['rise_time'], (scale, m['rise_time'], ind)
    assert m['contact_jerk'] is not None and m['contact_jerk'] <= 1.3 * nominal, (scale, m)


def test_best_controller_robust_to_alpha_double(estimated_runs):
    """The online alpha_hat keeps the switching law usable when the true gap is larger
    than the vehicle file's (Paper I found an overestimated alpha made them unusable)."""
    _robust(estimated_runs, 2.0)


def test_best_controller_robust_to_alpha_half(estimated_runs):
    """A smaller true gap than the file's: the law still lands softly."""
    _robust(estimated_runs, 0.5)


def test_estimated_runs_never_fall_back_after_the_warm_up(estimated_runs):
    for (name, scale), res in estimated_runs.items():
        st = res.status
        after = st['t'] >= res.t0 - 0.5 + 0.25   # the law took over 0.5 s before t0 (+ recovery)
        assert not np.any(st['fallback'][after] > 0), (name, scale)


def test_pid_comp_beats_pid_and_switching_traverse_faster(true_runs):
    pid, pc = true_runs['pid'].metrics, true_runs['pid_comp'].metrics
    assert pc['rise_time'] < pid['rise_time']
    assert pc['contact_jerk'] <= 1.05 * pid['contact_jerk']
    linear = min(pid['traverse_time'], pc['traverse_time'])
    for name in ('switching', 'switching_mod'):
        assert true_runs[name].metrics['traverse_time'] < linear, name


def test_request_within_limits_and_truth_consistent(true_runs):
    for name, res in true_runs.items():
        u = res.status['u']
        assert np.all((u >= V.u_min - 1e-9) & (u <= V.T_m_max + 1e-9)), name
        assert np.all(np.isfinite(res.truth['accel']))


def test_tip_out_has_no_limit_cycle():
    """Tuned on tip-ins, checked on tip-outs: no sustained oscillation after a tip-out.
    (``switching``, Tao's rigid-shaft design, is the exception and is not tested here:
    on this plant it falls into a limit cycle after tip-outs -- see BENCHMARKS.md.)"""
    for name in ('pid', 'pid_comp', 'switching_mod', 'lq'):
        res = run_closed_loop(V, name, LAWS, scenario='tip_out', after=5.0)
        amp = []
        for lo in (3.0, 4.0):        # oscillation left in two late windows, trend removed
            w = (res.truth['t'] > res.t0 + lo) & (res.truth['t'] <= res.t0 + lo + 1.0)
            t, a = res.truth['t'][w], res.truth['accel'][w]
            amp.append(np.std(a - np.polyval(np.polyfit(t - t[0], a, 2), t - t[0])))
        # small, or dying out (a limit cycle keeps its amplitude)
        assert amp[1] < 0.05 or amp[1] < 0.7 * amp[0], (name, amp)
        assert res.metrics['max_jerk'] < 60.0, name


def test_drive_tip_ins_and_tip_outs_free_of_shunt():
    """make demo's drive on the core: estimated states, alpha_hat starting from half the
    true gap, lq from the moment alpha_hat has seen 3 traverses. Every tip-in and every
    tip-out lq runs lands no harder than industrial's worst of that kind on the same
    drive and reaches its a_ref sooner on average; the request is smooth in steady
    driving. (Measured before the fix: 5 of 6 tip-outs of the demo at 60-88 m/s^3,
    and +-36 Nm of request chatter.)"""
    guess = V.replace(alpha=0.5 * V.alpha)
    runs = {n: run_drive(guess, n, LAWS, estimated=True, alpha_scale=2.0, seed=0) for n in ('lq', 'industrial')}
    a, b = runs['lq'].summary, runs['industrial'].summary
    for kind in ('tip_in', 'tip_out'):
        assert a[kind]['manoeuvres'] >= 4, (kind, a)
        assert a[kind]['not_risen'] == 0, (kind, a)
        assert a[kind]['contact_jerk_max'] <= b[kind]['contact_jerk_max'], (kind, a[kind], b[kind])
        # measured on the bench's drives: 0.60-0.69 (tip-ins) and 0.82-0.85 (tip-outs) of industrial's
        faster = {'tip_in': 0.75, 'tip_out': 0.95}[kind]
        assert a[kind]['rise_time_mean'] < faster * b[kind]['rise_time_mean'], (kind, a[kind], b[kind])
    assert a['request_chatter'] <= CHATTER_LIMIT
    u = runs['lq'].status['u']
    assert np.all((u >= V.u_min) & (u <= V.T_m_max))


def test_request_chatter_and_drive_summary_hand_values():
    """Chatter: std of the per-period change in steady driving only (a +-1 Nm
    alternation gives changes of +-2 Nm, std 2); the steps at the driver's request
    changes (and the second after each) do not count."""
    prof = DriverProfile('x', (0.0, 2.0), (-0.4, 1.0), 5.0, 5.0)
    t = np.arange(0, 5.0, 0.01)
    u = 20.0 + np.where(np.arange(len(t)) % 2 == 0, 1.0, -1.0) + np.where(t >= 2.0, 300.0, 0.0)
    u[(t >= 2.0) & (t < 2.5)] += np.linspace(0, 200, np.count_nonzero((t >= 2.0) & (t < 2.5)))
    assert request_chatter({'t': t, 'u': u}, prof) == pytest.approx(2.0, rel=1e-4)
    rows = [{'kind': 'tip_in', 'contact_jerk': 20.0, 'rise_time': 0.3, 'controller': 'lq'},
            {'kind': 'tip_in', 'contact_jerk': 30.0, 'rise_time': None, 'controller': 'lq'},
            {'kind': 'tip_out', 'contact_jerk': 50.0, 'rise_time': 0.2, 'controller': 'industrial'}]
    s = drive_summary(rows, law='lq')
    assert s['tip_in'] == {'manoeuvres': 2, 'contact_jerk_max': 30.0, 'contact_jerk_mean': 25.0,
                           'rise_time_mean': 0.3, 'rise_time_max': 0.3, 'not_risen': 1}
    assert s['tip_out']['manoeuvres'] == 0 and s['tip_out']['contact_jerk_max'] is None


def test_evaluate_cli_drive(tmp_path):
    out = tmp_path / 'drive.json'
    assert evaluate_mod.main(['--controller', 'pid_comp', '--scenario', 'drive', '--seconds', '12',
                              '--out', str(out), '--plot', str(tmp_path / 'd.png')]) == 0
    d = json.loads(out.read_text())
    assert d['scenario'] == 'drive' and len(d['manoeuvres']) >= 3
    assert {r['kind'] for r in d['manoeuvres']} == {'tip_in', 'tip_out'}
    # pid_comp is slow on tip-outs: the last one (1.1 s of data) has not landed yet
    assert all(r['contact_jerk'] is not None for r in d['manoeuvres'][:-1])
    assert d['summary']['tip_in']['manoeuvres'] >= 1 and (tmp_path / 'd.png').stat().st_size > 10_000


def test_scenario_profile_shapes():
    prof, t0, a_ref = scenario_profile('tip_in', 0.0)
    assert prof.accels == (-0.5, 1.5) and t0 == 1.0 and a_ref == 1.5
    prof, t0, a_ref = scenario_profile('tip_out', 20.0)
    assert prof.accels[-2:] == (1.5, -0.5) and t0 > 20.0 and len(prof.manoeuvres) >= 16
    with pytest.raises(ValueError, match='unknown scenario'):
        scenario_profile('hill_start', 0.0)


@pytest.mark.parametrize('name', ['switching_mod', 'lq'])
def test_1_khz_control_rate_runs(name):
    res = run_closed_loop(V, name, LAWS, rate=1000.0)
    st = res.status
    assert np.median(np.diff(st['t'])) == pytest.approx(0.001)
    assert res.metrics['rise_time'] is not None and math.isfinite(res.metrics['contact_jerk'])
    if name == 'lq':   # its gains are designed for the period: as fast and as soft as at 100 Hz
        m100 = run_closed_loop(V, name, LAWS).metrics
        assert res.metrics['rise_time'] <= 1.1 * m100['rise_time']
        assert res.metrics['contact_jerk'] <= 1.1 * m100['contact_jerk']


def test_evaluate_cli_writes_spec_metrics(tmp_path):
    out = tmp_path / 'ev.json'
    png = tmp_path / 'ev.png'
    assert evaluate_mod.main(['--controller', 'pid_comp', '--out', str(out), '--plot', str(png),
                              '--scenario', 'tip_out', '--noise', '0.05']) == 0
    d = json.loads(out.read_text())
    for key in ('t_enter', 't_contact', 'traverse_time', 'time_to_contact', 'impact_speed', 'contact_jerk',
                'rise_time', 'settling_time', 'max_jerk'):
        assert key in d['metrics']
    assert d['controller'] == 'pid_comp' and d['scenario'] == 'tip_out' and d['noise'] == 0.05
    assert png.stat().st_size > 10_000


def test_evaluate_cli_bad_input(tmp_path, capsys):
    from backlash_common.cli import run_main
    with pytest.raises(SystemExit) as info:   # argparse: the option's range, before any run
        run_main(evaluate_mod.main, ['--controller', 'pid', '--out', str(tmp_path / 'x.json'),
                                     '--alpha-scale', '-1'])
    assert info.value.code == 2
    assert '--alpha-scale must be a number within [0.1, 10]' in capsys.readouterr().err
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    laws:\n      pid: {kp: .nan}\n')
    assert run_main(evaluate_mod.main, ['--controller', 'pid', '--out', str(tmp_path / 'x.json'),
                                        '--params', str(bad)]) == 2
    err = capsys.readouterr().err
    assert 'bad.yaml' in err and "'kp'" in err


def test_write_and_read_law_params(tmp_path):
    p = write_law_params(tmp_path / 'pid.yaml', 'pid', {'kp': 12.5, 'ki': 80.0}, 'header line')
    got = load_law_params(p)
    assert got['pid'].kp == 12.5 and got['pid'].ki == 80.0
    with pytest.raises(ValueError, match='kp'):
        write_law_params(tmp_path / 'x.yaml', 'pid', {'kp': -1.0})


def test_demo_manoeuvre_table_from_a_core_drive():
    """The demo's per-manoeuvre table on recorded-like data: control columns as
    drive_metrics, alpha_hat at the end of each manoeuvre, and the contact-time
    error of a state estimate that switches exactly at the true contacts (0 to
    the 1 ms truth step)."""
    from backlash_controller.demo import manoeuvre_table
    res = run_drive(V, 'pid_comp', LAWS, estimated=False, seconds=12.0, seed=0)
    tr = res.truth
    status = [(t, c, 'contact', 0.0, u, False, '') for t, c, u in
              zip(res.status['t'], res.status['controller'], res.status['u'])]
    size = [(t, 0.03, 0.03) for t in np.arange(0.0, 12.0, 0.5)]
    mode = np.where(np.abs(tr['theta_b']) >= V.alpha - 1e-9, 0, 1)
    state = list(zip(tr['t'], tr['theta_d'], tr['theta_b'], mode, tr['alpha']))
    rows = manoeuvre_table(tr, res.profile, status, size, state, V.i)
    assert [r['k'] for r in rows] == [r['k'] for r in res.manoeuvres]
    checked = 0
    for r, m in zip(rows, res.manoeuvres):
        assert r['contact_jerk'] == m['contact_jerk'] and r['controller'] == 'pid_comp'
        assert r['alpha_hat'] == 0.03 and r['alpha_error'] == pytest.approx(0.001 / V.alpha)
        if m['t_contact'] is not None:
            assert r['contact_time_error'] <= 0.0011
            checked += 1
    assert checked >= 5, checked     # measured: 5 of the 6 manoeuvres reach a contact


def test_tune_cli_checks_the_drive_and_writes_a_file_the_loop_reads(tmp_path, capsys):
    """A short tune from the shipped pid (tuned on the tip-in alone): on the tip-in alone it keeps
    every limit (measured: rise 0.715 s, contact jerk 35.70 vs industrial's 35.71 m/s^3) and the
    file it writes gives the loop that result; checked also on the tip-out and the drive, the
    pid cannot keep the limits in 4 runs (measured: the tip-out overshoots, does not settle and
    rises 1.69 s slower than industrial), and the tuner says so, naming the tip-out."""
    from backlash_controller import tune as tune_mod
    out = tmp_path / 'pid.yaml'
    assert tune_mod.main(['--controller', 'pid', '--iterations', '4', '--restarts', '0',
                          '--check', 'none', '--out', str(out)]) == 0
    err = capsys.readouterr().err
    assert 'tune pid:' in err and 'all limits met' in err and 'NOT ALL MET' not in err, err
    got = load_law_params(out)['pid']
    m = run_closed_loop(V, 'pid', {'pid': got}).metrics
    ind = run_closed_loop(V, 'industrial', LAWS).metrics
    assert m['contact_jerk'] <= ind['contact_jerk'], (m['contact_jerk'], ind['contact_jerk'])
    # no slower than the shipped pid it started from (0.715 s; the tuner keeps the best run)
    assert m['rise_time'] <= run_closed_loop(V, 'pid', LAWS).metrics['rise_time'] + 1e-9
    assert 'all limits met' in out.read_text()

    out2 = tmp_path / 'pid_checked.yaml'
    assert tune_mod.main(['--controller', 'pid', '--iterations', '4', '--restarts', '0',
                          '--check', 'tip_out,drive', '--out', str(out2)]) == 0
    err = capsys.readouterr().err
    text = out2.read_text()
    assert 'limits also on tip_out, drive' in text and 'drive: worst contact jerk' in text
    violations = err.split('LIMITS NOT ALL MET: ', 1)[-1]
    assert 'LIMITS NOT ALL MET: ' in err and 'all limits met' not in err, err
    assert 'tip_out: ' in violations and 'drive tip_out' in violations, violations
    assert 'LIMITS NOT ALL MET: ' in text


def test_tune_cli_bad_check_named(capsys):
    from backlash_controller import tune as tune_mod
    from backlash_common.cli import run_main
    assert run_main(tune_mod.main, ['--controller', 'pid', '--check', 'tip_out,hill']) == 2
    assert "'hill'" in capsys.readouterr().err
