"""Open-loop optimal backlash traverse (backlash_controller.ocp, thesis Paper II).

Small meshes throughout: the whole file runs in well under a minute on two slow cores.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys

import casadi as ca
import numpy as np
import pytest

from backlash_common.cli import run_main
from backlash_common.vehicle import default_vehicle

from backlash_controller.ocp import OcpInfeasible, OcpSolverError, solve_traverse
from backlash_controller.ocp import __main__ as cli
from backlash_controller.ocp import model as M
from backlash_controller.ocp.collocation import MultiphaseProblem, Phase, SolverError, solve, solve_refined
from backlash_controller.ocp.problem import check_request, initial_state

SMALL = ((6, 8, 8), (12, 16, 16))
INF = math.inf


def _double_integrator(d: float, umax: float, split: bool) -> MultiphaseProblem:
    def dyn(x, u):
        return ca.vertcat(x[1], u[0])

    def phase(name, end):
        return Phase(name, dyn, (0.01, 20.0), 1.0, [-INF, -INF], [INF, INF], [-umax], [umax], end=end,
                     guess=lambda tau: (np.vstack([d * tau, 0 * tau + 0.5]), 0 * tau[None]))
    rest = phase('p', lambda x, u: [(x[0], d, d), (x[1], 0.0, 0.0)])
    if not split:
        return MultiphaseProblem([rest], [1.0, 1.0], [1.0], x_initial=[0.0, 0.0])
    half = phase('a', lambda x, u: [(x[0], d / 2, d / 2)])
    return MultiphaseProblem([half, rest], [1.0, 1.0], [1.0], x_initial=[0.0, 0.0])


def test_collocation_double_integrator_minimum_time():
    d, umax = 3.0, 1.5
    sol = solve_refined(_double_integrator(d, umax, False), [[8], [16]])
    assert sol.total_time == pytest.approx(2 * math.sqrt(d / umax), rel=1e-6)
    assert sol.status in ('Solve_Succeeded', 'Solved_To_Acceptable_Level')
    assert sol.max_defect < 1e-8
    assert [m['intervals'] for m in sol.meshes] == [[8], [16]]
    assert np.all(np.abs(sol.u) <= umax + 1e-8)


def test_collocation_two_phases_linked():
    d, umax = 3.0, 1.5
    sol = solve(_double_integrator(d, umax, True), [6, 6])
    t_star = 2 * math.sqrt(d / umax)
    assert sol.total_time == pytest.approx(t_star, rel=1e-6)
    a, b = sol.phases
    assert a.duration == pytest.approx(t_star / 2, rel=1e-5)      # the switch at d/2 is the symmetry point
    assert a.x[-1] == pytest.approx(b.x[0], abs=1e-9)             # linkage
    assert b.t[0] == pytest.approx(a.t[-1])
    assert a.x[-1, 0] == pytest.approx(d / 2, abs=1e-9)


def test_collocation_failure_carries_ipopt_status():
    pr = _double_integrator(3.0, 1.5, False)
    pr.ipopt = {'max_iter': 2}
    with pytest.raises(SolverError, match='Maximum_Iterations_Exceeded') as err:
        solve(pr, [8])
    assert err.value.status == 'Maximum_Iterations_Exceeded'


def test_phase_models_match_the_plant():
    """The OCP's per-mode ODEs against powertrain_sim's mode matrices (with friction, on random states)."""
    from powertrain_sim.model import EngineMode, Mech, mode_matrices
    v = default_vehicle().replace(b_m=0.02, b_l=5.6)
    rng = np.random.default_rng(1)
    for mech, mode in ((Mech.CONTACT_NEG, 'contact_neg'), (Mech.GAP, 'gap'), (Mech.CONTACT_POS, 'contact_pos')):
        a, b = mode_matrices(v, mech, EngineMode.FREE)
        for _ in range(3):
            xp = rng.normal(size=6) * [1, 100, 1, 10, 50, 0.02]
            if mech != Mech.GAP:
                xp[5] = mech.value * v.alpha
            u = float(rng.normal() * 100)
            dp = a @ xp + b @ [u, 0.0]
            x = np.array([xp[0] / v.i - xp[2], xp[1] / v.i - xp[3], xp[3], xp[4], xp[5]])
            want = [dp[0] / v.i - dp[2], dp[1] / v.i - dp[3], dp[3], dp[4], dp[5]]
            assert M.dynamics(v, mode, x, [u]) == pytest.approx(want, rel=1e-9, abs=1e-9)


@pytest.fixture(scope='module')
def soft():
    return solve_traverse(default_vehicle(), 'soft', meshes=SMALL)


def test_soft_traverse_constraints(soft):
    v = default_vehicle()
    assert soft.status in ('Solve_Succeeded', 'Solved_To_Acceptable_Level')
    assert soft.max_defect < 1e-6
    assert soft.max_integration_error < 1e-3
    p1, p2, p3 = soft.phase('contact_neg'), soft.phase('gap'), soft.phase('contact_pos')
    # start: steady retardation a = -0.5 m/s^2 in negative contact
    assert M.acceleration(v, 'contact_neg', p1.x[0]) == pytest.approx(-0.5, abs=1e-6)
    # phase 1 stays in negative contact and ends where the shaft torque reaches 0 (the gap opens, eq. 22)
    ts1 = M.shaft_torque(v, 'contact_neg', p1.x.T)
    assert np.all(ts1 <= 1e-6) and ts1[-1] == pytest.approx(0.0, abs=1e-4)
    assert np.allclose(p1.x[:, M.THETA_B], -v.alpha)
    # contact: theta_b = +alpha, theta_d = +alpha, zero relative speed
    xc = p2.x[-1]
    assert xc[M.THETA_B] == pytest.approx(v.alpha, abs=1e-9)
    assert xc[M.THETA_D] == pytest.approx(v.alpha, abs=1e-5)
    assert abs(xc[M.OMEGA_D]) < 1e-3 and abs(M.omega_b(v, xc)) < 1e-6
    assert np.all(np.abs(p2.x[:, M.THETA_B]) <= v.alpha + 1e-9)
    # positive contact to a_final
    assert np.all(M.shaft_torque(v, 'contact_pos', p3.x.T) >= -1e-6)
    assert M.acceleration(v, 'contact_pos', p3.x[-1]) == pytest.approx(1.5, abs=1e-6)
    # bounds
    x, u = soft.phases, np.concatenate([ph.u[:, 0] for ph in soft.phases])
    tm = np.concatenate([ph.x[:, M.T_M] for ph in x])
    assert tm.min() >= v.T_m_min - 1e-6 and tm.max() <= v.T_m_max + 1e-6
    assert u.min() >= v.u_min - 1e-6 and u.max() <= v.T_m_max + 1e-6


def test_soft_traverse_times_near_the_thesis(soft):
    """Paper II Fig. 2: gap open between 0.06 and 0.17 s; response time 0.27 s (Fig. 3 caption)."""
    f = soft.figures
    assert f['t_enter'] == pytest.approx(0.06, rel=0.2)
    assert f['t_contact'] == pytest.approx(0.17, rel=0.2)
    assert f['traverse_time'] == pytest.approx(0.11, rel=0.2)
    assert f['time_to_contact'] == pytest.approx(0.17, rel=0.2)
    assert f['total_time'] == pytest.approx(0.27, rel=0.2)
    assert f['rise_time'] < f['response_time'] <= f['total_time'] + 1e-9


def test_jerk_and_no_oscillation_variants():
    v = default_vehicle()
    jerk = solve_traverse(v, 'jerk', meshes=SMALL)
    f = jerk.figures
    assert f['time_to_contact'] == pytest.approx(0.11, rel=0.2)       # Paper II Fig. 3 / thesis §3.2
    assert f['total_time'] == pytest.approx(0.15, rel=0.2)            # "response time ... 0.27 to 0.15 s"
    assert f['contact_jerk_continuous'] <= 35.0 + 1e-3
    assert f['impact_speed'] > 0.5
    calm = solve_traverse(v, 'no_oscillation', meshes=SMALL)
    g = calm.figures
    assert g['total_time'] == pytest.approx(0.36, rel=0.2)            # Paper II Fig. 4 / thesis §3.2
    assert abs(g['at_contact']['omega_d']) < 1e-3
    end = g['at_end']
    assert end['omega_d'] == pytest.approx(0.0, abs=1e-6) and end['u'] == pytest.approx(end['T_m'], abs=1e-4)
    assert end['T_m'] == pytest.approx(check_request(v, 1.5), rel=1e-4)   # the steady torque of a_final


def test_with_delay_is_a_time_shift(soft):
    v = default_vehicle()
    late = solve_traverse(v, 'soft', with_delay=True, meshes=SMALL)
    assert late.phases[0].name == 'delay'
    for key in ('t_enter', 't_contact', 'total_time'):
        assert late.figures[key] == pytest.approx(soft.figures[key] + v.L_e, abs=1e-5)
    assert late.figures['traverse_time'] == pytest.approx(soft.figures['traverse_time'], abs=1e-5)


def test_infeasible_requests_refused_before_solving():
    v = default_vehicle()
    with pytest.raises(OcpInfeasible, match=r'T_m_max = 200 Nm.*4\.3'):
        check_request(v, 5.0)
    for bad in (math.nan, math.inf, -1.0, 0.0):
        with pytest.raises(ValueError, match='a_final'):
            solve_traverse(v, 'soft', a_final=bad)
    with pytest.raises(ValueError, match='variant'):
        solve_traverse(v, 'fast')
    with pytest.raises(OcpInfeasible, match='T_m_min'):
        initial_state(v.replace(T_m_min=-10.0, u_min=-100.0))      # engine braking of -23 Nm needed


def test_cli_infeasible_exit_code_and_nothing_written(tmp_path):
    out = tmp_path / 'r.json'
    p = subprocess.run([sys.executable, '-m', 'backlash_controller.ocp', '--variant', 'soft', '--a-final', '6',
                        '--out', str(out), '--csv', str(tmp_path / 'r.csv')], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2
    assert 'T_m_max' in p.stderr and '6 m/s^2' in p.stderr
    assert list(tmp_path.iterdir()) == []


def test_cli_outputs(tmp_path, monkeypatch, soft, capsys):
    monkeypatch.setattr(cli, 'solve_traverse', lambda *a, **k: soft)
    out, png, csv = tmp_path / 'o' / 'r.json', tmp_path / 'r.png', tmp_path / 'r.csv'
    assert run_main(cli.main, ['--variant', 'soft', '--out', str(out), '--plot', str(png), '--csv', str(csv)]) == 0
    data = json.loads(out.read_text())
    for key in ('t_enter', 't_contact', 'traverse_time', 'time_to_contact', 'impact_speed', 'contact_jerk',
                'rise_time', 'max_jerk', 'total_time', 'phase_durations', 'solve_time_s', 'ipopt_status',
                'meshes', 'max_defect', 'trajectory'):
        assert key in data, key
    assert set(data['phase_durations']) == {'contact_neg', 'gap', 'contact_pos'}
    n = len(data['trajectory']['t'])
    assert n == sum(2 * m + 1 for m in SMALL[-1])
    assert len(csv.read_text().splitlines()) == n + 1
    assert png.stat().st_size > 10000
    assert sorted(p.name for p in tmp_path.rglob('*')) == ['o', 'r.csv', 'r.json', 'r.png']


def test_cli_failures_write_nothing(tmp_path, monkeypatch, soft, capsys):
    out, png = tmp_path / 'r.json', tmp_path / 'r.png'

    def fail(*a, **k):
        raise OcpSolverError('soft traverse: IPOPT failed on the mesh [10, 10, 10]: Infeasible_Problem_Detected',
                             'Infeasible_Problem_Detected')
    monkeypatch.setattr(cli, 'solve_traverse', fail)
    assert run_main(cli.main, ['--variant', 'soft', '--out', str(out)]) == 1
    assert 'Infeasible_Problem_Detected' in capsys.readouterr().err
    # a failing plot leaves no JSON and no temporary file either
    monkeypatch.setattr(cli, 'solve_traverse', lambda *a, **k: soft)
    import backlash_controller.ocp.plot as plot

    def broken(*a, **k):
        raise ValueError('plot broke')
    monkeypatch.setattr(plot, 'plot_traverse', broken)
    assert run_main(cli.main, ['--variant', 'soft', '--out', str(out), '--plot', str(png)]) == 2
    assert list(tmp_path.iterdir()) == []
    assert run_main(cli.main, ['--variant', 'soft', '--out', str(tmp_path)]) == 2     # a folder
    assert run_main(cli.main, ['--variant', 'soft', '--jerk-level', '20', '--out', str(out)]) == 2


def test_model_jerk_is_the_derivative_of_the_acceleration():
    """M.jerk (the jerk bound of the `jerk` variant) against a finite difference of M.acceleration, also
    with road load and engine friction (the reference car has b_l = 0: its term would go untested)."""
    for v in (default_vehicle(), default_vehicle().replace(b_l=5.6, b_m=0.1)):
        x = np.array([v.alpha + 0.01, 0.8, 5.0 / v.r_wheel, 60.0, v.alpha])     # in positive contact, moving
        h = 1e-6
        fd = (M.acceleration(v, 'contact_pos', M.propagate(v, 'contact_pos', x, 200.0, h))
              - M.acceleration(v, 'contact_pos', x)) / h
        assert float(M.jerk(v, 'contact_pos', x)) == pytest.approx(fd, rel=1e-3)


def test_steady_torque_of_a_final_matches_the_feedforward():
    """check_request's steady T_m against the arbiter's rigid-body feed-forward (an independent formula)."""
    from backlash_common.feedforward import feedforward_torque
    from backlash_common.road import RoadLoad, RoadParams
    for v in (default_vehicle(), default_vehicle().replace(b_l=5.6, b_m=0.1)):
        road = RoadLoad(RoadParams(c_rr=0.0, cd_a=0.0), v.r_wheel, v.J_l)
        for a in (0.5, 1.5, 3.0):
            assert check_request(v, a) == pytest.approx(feedforward_torque(v, road, a, 5.0), rel=1e-9)
