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
from backlash_controller.bench import ACTIVE
from backlash_controller.closed_loop import finish_loop, prepare_loop, run_closed_loop, scenario_profile
from backlash_controller.config import load_law_params, write_law_params
from powertrain_sim.vehicle import default_vehicle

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
    best, _ = _best(estimated_runs)
    nominal = estimated_runs[(best, 1.0)].metrics['contact_jerk']
    m = estimated_runs[(best, scale)].metrics
    assert m['rise_time'] is not None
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


def test_scenario_profile_shapes():
    prof, t0, a_ref = scenario_profile('tip_in', 0.0)
    assert prof.accels == (-0.5, 1.5) and t0 == 1.0 and a_ref == 1.5
    prof, t0, a_ref = scenario_profile('tip_out', 20.0)
    assert prof.accels[-2:] == (1.5, -0.5) and t0 > 20.0 and len(prof.manoeuvres) >= 16
    with pytest.raises(ValueError, match='unknown scenario'):
        scenario_profile('hill_start', 0.0)


def test_1_khz_control_rate_runs():
    res = run_closed_loop(V, 'switching_mod', LAWS, rate=1000.0)
    st = res.status
    assert np.median(np.diff(st['t'])) == pytest.approx(0.001)
    assert res.metrics['rise_time'] is not None and math.isfinite(res.metrics['contact_jerk'])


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
    from powertrain_sim.cli import run_main
    assert run_main(evaluate_mod.main, ['--controller', 'pid', '--out', str(tmp_path / 'x.json'),
                                        '--alpha-scale', '-1']) == 2
    assert 'alpha_scale' in capsys.readouterr().err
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
