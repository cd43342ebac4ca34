"""The MPC laws of Paper III (approaches B and C) and their PWA model (Paper III §5).

- the PWA model's zero-order-hold discretisation against hand-derived values;
- closed loop on the PWA model (the model of the paper, exact continuous-time
  simulation): constraints held, and the thesis's times (Fig. 5: almost
  contact at 0.17 s, a >= 1.5 m/s^2 at 0.28 s) within 20 %;
- the LPs against an independent condensed formulation solved by scipy's
  interior-point solver;
- on the full plant through make_controller and run_closed_loop: a tip-in
  and a tip-out completed, the lq back-up outside the controllable set,
  parameters refused by name.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import linprog

from backlash_common.vehicle import default_vehicle
from backlash_controller.arbiter import ArbiterParams
from backlash_controller.base import BACKLASH, CONTACT
from backlash_controller.closed_loop import run_closed_loop
from backlash_controller.laws import CONTROLLERS, make_controller
from backlash_controller.laws.lq import LQ
from backlash_controller.laws.mpc import MPCB, MPCC, MPCParams, lq_params_of
from backlash_controller.laws.mpc_lp import Bounds
from backlash_controller.mpc_bench import pwa_tip_in
from backlash_controller.laws.mpc_model import (CO_NEG, CO_POS, GAP, PWAModel, PWASimulator, accel_target_set,
                                                almost_contact_set, damped_target_set, mirror, pwa_input,
                                                tip_in_state)
from backlash_controller.signals import ControlInput

V = default_vehicle()
A = V.alpha
#: the PWA model's car: no engine delay (Paper III's model has none)
V0 = V.replace(L_e=0.0)
DT = 0.01


@pytest.fixture(scope='module')
def model():
    return PWAModel(V, DT, b_l=5.6)


# ---------------------------------------------------------------------- the model
def test_gap_mode_is_a_free_engine_inertia_behind_a_first_order_lag(model):
    """Gap (b_m = 0): T_m, omega_m, theta_d integrate the lag by hand; omega_l decays with b_l / J_l alone."""
    tau, jm, i, h = V.tau_eng, V.J_m, V.i, DT
    beta = 5.6 / V.J_l
    x = np.array([180.0, 15.0, 0.0, 20.0])
    u = 120.0
    e = math.exp(-h / tau)
    t_m = u + (x[3] - u) * e
    w_m = x[0] + (u * h + (x[3] - u) * tau * (1 - e)) / jm
    w_l = x[1] * math.exp(-beta * h)
    int_wm = x[0] * h + (u * h * h / 2 + (x[3] - u) * tau * (h - tau * (1 - e))) / jm
    th = x[2] + int_wm / i - x[1] * (1 - math.exp(-beta * h)) / beta
    got = model.step(x, u, A)
    assert got == pytest.approx([w_m, w_l, th, t_m], rel=1e-10, abs=1e-12)
    assert PWAModel.mode_of(x, A) == GAP
    assert np.all(model.fd1[GAP] == 0.0)        # no shaft torque, no road load in the gap (T_l = 0)
    # the wheel side does not see the request in the gap
    assert model.bd[GAP][1] == 0.0 and model.ad[GAP][1, 3] == 0.0


def test_contact_steady_state_and_symmetry(model):
    """In co+ with b_l the equilibrium is T_s = b_l omega_l = i u: a fixed point of the discrete map."""
    w_l = 15.0
    t_s = 5.6 * w_l
    u = t_s / V.i
    x = np.array([V.i * w_l, w_l, A + t_s / V.k, u])
    assert PWAModel.mode_of(x, A) == CO_POS
    assert model.step(x, u, A) == pytest.approx(x, rel=1e-12, abs=1e-12)
    assert model.deriv(x, u, A) == pytest.approx(np.zeros(4), abs=1e-9)
    # the model is odd (T_l = 0): co- is co+ mirrored
    y = np.array([170.0, 14.0, -A - 0.01, -15.0])
    assert PWAModel.mode_of(y, A) == CO_NEG
    assert model.step(y, -30.0, A) == pytest.approx(-model.step(mirror(y), 30.0, A), rel=1e-12)
    # the discretisation is the exact zero-order hold of the continuous matrices (eqs. 19-25)
    big = np.zeros((6, 6))
    big[:4, :4], big[:4, 4], big[:4, 5] = model.a[CO_POS], model.b[CO_POS], model.f1[CO_POS] * A
    e = expm(big * DT)
    assert model.step(x + 0.01, 50.0, A) == pytest.approx(e[:4, :4] @ (x + 0.01) + e[:4, 4] * 50 + e[:4, 5],
                                                          rel=1e-12)
    # eq. 19: the shaft couples the inertias with k / (J_m i) and k / J_l
    assert model.a[CO_POS][0, 2] == pytest.approx(-V.k / (V.J_m * V.i))
    assert model.a[CO_POS][1, 2] == pytest.approx(V.k / V.J_l)
    assert model.f1[CO_POS] == pytest.approx([V.k / (V.J_m * V.i), -V.k / V.J_l, 0, 0])


def test_tip_in_state_is_steady_retardation(model):
    x0, u0 = tip_in_state(model, A, a0=-0.5, v0=5.0)
    d = model.deriv(x0, u0, A)
    assert PWAModel.mode_of(x0, A) == CO_NEG
    assert model.accel(x0, A) == pytest.approx(-0.5)
    assert d[2] == pytest.approx(0.0, abs=1e-12) and d[3] == pytest.approx(0.0, abs=1e-12)
    assert d[0] == pytest.approx(V.i * d[1])                     # both sides decelerate alike
    assert x0[1] * V.r_wheel == pytest.approx(5.0)


def test_sets_of_eqs_27_31_36(model):
    h, k = almost_contact_set(A, V.i, A - 0.003, A - 0.0005, -0.05, 0.05, -10.0, 10.0)
    inside = np.array([V.i * 15.01, 15.0, A - 0.001, 2.0])       # omega_d = 0.01
    assert np.all(h @ inside <= k)
    assert not np.all(h @ (inside + [0, 0, 0.001, 0]) <= k)      # theta_d beyond alpha - margin
    h, k = accel_target_set(model, A, 1.5)
    for th in (A + 0.05, A + 0.0725, A + 0.12):
        x = np.array([V.i * 15.0, 15.0, th, 0.0])
        assert (h @ x <= k)[0] == (model.accel(x, A) >= 1.5)
    # theta_d = 0.1 rad is a = 1.5 m/s^2 (SPEC section 1)
    assert model.accel(np.array([180.0, 15.0, 0.1, 0.0]), A) == pytest.approx(1.5, abs=0.05)
    h, k = damped_target_set(model, A, 1.0, 0.1, 3.0)
    x = np.array([V.i * 15.0, 15.0, 0.1, 0.0])                    # a > 1, omega_d = 0, but d omega_d/dt < 0
    assert not np.all(h @ x <= k)
    t_eq = model.J_m * V.i * model.accel(x, A) / V.r_wheel + (V.k * (0.1 - A)) / V.i   # d omega_d/dt = 0
    assert np.all(h @ np.array([V.i * 15.0, 15.0, 0.1, t_eq]) <= k + 1e-9)


# ---------------------------------------------------------------------- closed loop on the PWA model
def _run_pwa(cls, params=None, t_end=0.5, a_ref=1.5):
    """(law, SimResult, the bench's figures) of pwa_tip_in."""
    return pwa_tip_in(V, cls.name, params, t_end, a_ref, DT)


@pytest.fixture(scope='module')
def run_b():
    return _run_pwa(MPCB)


@pytest.fixture(scope='module')
def run_c():
    return _run_pwa(MPCC)


def _phase_times(res):
    st = [(t, info[0]) for t, info in res.log]
    t2 = next(t for t, s in st if s == 'phase2')
    t_end = next(t for (t, s), (_, nxt) in zip(st, st[1:]) if s == 'phase2' and nxt == 'lq') + DT
    return st, t2, t_end


@pytest.mark.parametrize('which', ['b', 'c'])
def test_constraints_hold_in_closed_loop_on_the_pwa_model(which, run_b, run_c):
    law, res, _ = run_b if which == 'b' else run_c
    st, t2, _ = _phase_times(res)
    assert all(s != 'backup' for _, s in st[:40])                  # in K_N from the tip-in on
    mpc = np.array([s.startswith('phase') for _, s in st])
    raw = np.array([info[1] for _, info in res.log])[mpc]
    assert np.all((raw >= V.u_min - 1e-6) & (raw <= V.T_m_max + 1e-6))   # the MPC's own requests within (38)
    t_ctl = np.array([t for t, _ in res.log])
    sel = np.isin(np.round(res.t, 6), np.round(t_ctl[mpc], 6))
    tm = res.x[sel, 3]
    assert np.all((tm >= V.T_m_min - 1e-6) & (tm <= V.T_m_max + 1e-6))   # (37) at the MPC's samples
    # phase 1 never reaches the contact (eq. 44), in continuous time
    ph1 = res.t < t2
    assert res.x[ph1, 2].max() <= A
    # one gap opening, one contact, soft: the relative speed at the contact within impact_speed
    kinds = [(e[1], e[2]) for e in res.events]
    assert kinds == [(CO_NEG, GAP), (GAP, CO_POS)]
    assert res.events[1][3] <= law.params.impact_speed + 1e-3
    assert res.events[1][0] > t2                                   # the contact comes in phase 2


def test_thesis_times_on_the_pwa_model(run_b, run_c):
    """Approach B: almost contact at 0.17 s, a >= 1.5 m/s^2 at 0.28 s (Paper III Fig. 5), within 20 %."""
    law, res, fig = run_b
    _, t2, t_end = _phase_times(res)
    t_acc = res.t[np.argmax(res.accel >= 1.5)]
    # the figures the control benchmark reports (mpc_bench.pwa_tip_in) are these times
    assert (fig['t_almost_contact'], fig['t_accel'], fig['t_handover']) == pytest.approx((t2, t_acc, t_end))
    assert t2 == pytest.approx(0.17, rel=0.2)
    assert t_acc == pytest.approx(0.28, rel=0.2)
    assert t_end == pytest.approx(t_acc, abs=0.02)
    # approach C: slower to the acceleration, without the oscillation that B leaves (Paper III Figs. 5, 7)
    law_c, res_c, _ = run_c
    _, t2c, t_end_c = _phase_times(res_c)
    assert t2c == pytest.approx(t2, abs=0.011)                      # phase 1 is the same
    assert t_end_c > t_end
    j = int(round(t_end / 0.001))
    jc = int(round(t_end_c / 0.001))
    wd = lambda r, k: r.x[k, 0] / V.i - r.x[k, 1]   # noqa: E731
    assert abs(wd(res_c, jc)) <= law_c.params.w_tol_c + 0.05
    assert abs(wd(res, j)) > 1.0                                    # B hands over with the shaft swinging


def test_tip_out_is_the_mirrored_problem():
    """A tip-out runs the same phases mirrored, with the mirrored limits."""
    law = MPCB(V0, MPCParams(), DT)
    m = law.model
    x0, u0 = tip_in_state(m, A, a0=1.0)                              # accelerating, positive contact
    law.reset(pwa_input(m, 0.0, x0, 0.0, A, 1.0), u0)
    sim = PWASimulator(m, A)

    def control(t, x, theta_l, accel):
        u = law.update(pwa_input(m, t, x, theta_l, A, accel), -0.5, -40.0, CONTACT, -1)
        u = min(max(u, V.u_min), V.T_m_max)
        law.track(u)
        return u, law.last_status

    res = sim.run(x0, 0.6, control)
    assert [(e[1], e[2]) for e in res.events][:2] == [(CO_POS, GAP), (GAP, CO_NEG)]
    assert abs(res.events[1][3]) <= law.params.impact_speed + 1e-3
    assert 'phase2' in [s for _, s in res.log] and res.accel[-1] < -0.3
    assert Bounds.of_side(V, -1).u_hi == -V.u_min and Bounds.of_side(V, -1).t_lo == -V.T_m_max


# ---------------------------------------------------------------------- the LP against an independent solve
def _condensed(model, x0, u_prev, alpha, sched, t_arr, b, target, w_du, phase):
    """The same minimum-time LP, condensed (inputs only), from the continuous matrices: scipy highs-ipm."""
    n = t_arr
    ad, bd, fd = {}, {}, {}
    for md in set(sched):
        big = np.zeros((6, 6))
        big[:4, :4], big[:4, 4], big[:4, 5] = model.a[md], model.b[md], model.f1[md] * alpha
        e = expm(big * model.dt)
        ad[md], bd[md], fd[md] = e[:4, :4], e[:4, 4], e[:4, 5]
    # x_k = P_k x0 + G_k u + c_k
    p, g, c = [np.eye(4)], [np.zeros((4, n))], [np.zeros(4)]
    for k in range(n):
        md = sched[k]
        gk = ad[md] @ g[-1]
        gk[:, k] += bd[md]
        p.append(ad[md] @ p[-1])
        g.append(gk)
        c.append(ad[md] @ c[-1] + fd[md])
    a_ub, b_ub = [], []

    def le(row_x, k, rhs):        # row_x . x_k <= rhs, in u (and d = 0 columns)
        a_ub.append(np.concatenate([row_x @ g[k], np.zeros(n)]))
        b_ub.append(rhs - row_x @ (p[k] @ x0 + c[k]))
    e_th, e_tm = np.array([0, 0, 1.0, 0]), np.array([0, 0, 0, 1.0])
    e_wd = np.array([1 / model.i, -1.0, 0, 0])
    box = {CO_NEG: (-np.inf, -alpha), GAP: (-alpha, alpha), CO_POS: (alpha, np.inf)}
    for k in range(1, n + 1):
        lo, hi = box[sched[min(k, len(sched) - 1)]]
        if phase == 1:
            hi = min(hi, alpha)
        if k == n and phase == 2:
            lo = max(lo, alpha)
        if k == n and phase == 1:
            lo, hi = max(lo, target['theta'][0]), min(hi, target['theta'][1])
        if hi < np.inf:
            le(e_th, k, hi)
        if lo > -np.inf:
            le(-e_th, k, -lo)
        t_lo, t_hi = (b.t_lo, b.t_hi) if not (k == n and phase == 1) else (
            max(b.t_lo, target['tm'][0]), min(b.t_hi, target['tm'][1]))
        le(e_tm, k, t_hi)
        le(-e_tm, k, -t_lo)
    if phase == 1:
        le(e_wd, n, target['wd'][1])
        le(-e_wd, n, -target['wd'][0])
    else:
        h_a = model.a[CO_POS][1]
        le(-h_a, n, model.f1[CO_POS][1] * alpha - target['a_l'])
        fc = next((k for k in range(1, len(sched)) if sched[k] == CO_POS and sched[k - 1] == GAP), None)
        if fc is not None and fc <= n and target.get('impact') is not None:
            le(e_wd, fc, target['impact'])
    for k in range(n):            # d_k >= |u_k - u_{k-1}|
        for sg in (1.0, -1.0):
            r = np.zeros(2 * n)
            r[k], r[n + k] = sg, -1.0
            rhs = 0.0
            if k:
                r[k - 1] = -sg
            else:
                rhs = sg * u_prev
            a_ub.append(r)
            b_ub.append(rhs)
    cost = np.concatenate([np.zeros(n), np.full(n, w_du)])
    bounds = [(b.u_lo, b.u_hi)] * n + [(0, None)] * n
    return linprog(cost, A_ub=np.array(a_ub), b_ub=np.array(b_ub), bounds=bounds, method='highs-ipm')


@pytest.mark.parametrize('case', ['gap', 'contact', 'phase2'])
def test_lp_agrees_with_an_independent_condensed_solve(case):
    law = MPCB(V0, MPCParams(), DT)
    m, b, w = law.model, law.bounds[1], law.params.w_du
    if case == 'gap':
        x, u_prev, phase, lps = np.array([V.i * 15.3, 15.0, -0.02, 40.0]), 150.0, 1, law.p1
        tg = law._phase1_target(A)
    elif case == 'contact':
        x, u_prev = tip_in_state(m, A)
        phase, lps, tg = 1, law.p1, law._phase1_target(A)
    else:
        x, u_prev, phase, lps = np.array([V.i * 15.02, 15.0, A - 0.0015, 0.0]), 0.0, 2, law.p2
        tg = law._phase2_target(1.5, 1)
    j, sol, t_star = law.search[phase].solve(x, u_prev, A, b, tg, budget=1000)
    lp = lps[j]
    ref = _condensed(m, x, u_prev, A, lp.sched, t_star, b, tg, w, phase)
    assert ref.status == 0
    assert float(np.dot(sol[lp.id:lp.id + t_star], np.full(t_star, w))) == pytest.approx(ref.fun, rel=1e-4, abs=1e-6)
    # the predicted states of the sparse LP are the model's trajectory under its inputs
    xs = lp.states(sol, x)
    y = x.copy()
    for k in range(t_star):
        y = m.ad[lp.sched[k]] @ y + m.bd[lp.sched[k]] * lp.inputs(sol)[k] + m.fd1[lp.sched[k]] * A
        assert xs[k + 1] == pytest.approx(y, rel=1e-6, abs=1e-7)
    # minimum time: one step earlier is infeasible for the independent solver too
    if t_star > 1:
        assert _condensed(m, x, u_prev, A, lp.sched, t_star - 1, b, tg, w, phase).status == 2


# ---------------------------------------------------------------------- the full plant
@pytest.mark.parametrize('name', ['mpc_b', 'mpc_c'])
def test_full_plant_tip_in_completes(name):
    res = run_closed_loop(V, controller=name, estimated=False, after=1.5)
    m = res.metrics
    assert m['time_to_contact'] is not None and m['time_to_contact'] < 0.3
    assert m['rise_time'] is not None and m['rise_time'] < 0.45
    assert np.all((res.status['u'] >= V.u_min) & (res.status['u'] <= V.T_m_max))
    assert not res.status['fallback'][res.status['t'] >= res.t0].any()
    # what the law said it ran, counted by the arbiter per period it ran: plans in both phases, then
    # its lq (before the tip-in and after the traverse)
    lp = res.law_periods
    assert lp.get(f'{name}_phase1', 0) >= 3 and lp.get(f'{name}_phase2', 0) >= 3, lp
    assert lp.get(f'{name}_lq', 0) > 0 and all(k.startswith(name + '_') for k in lp), lp
    assert sum(lp.values()) == sum(c == name for c in res.status['controller'])    # (industrial: no status)


def test_full_plant_tip_out_completes():
    res = run_closed_loop(V, controller='mpc_b', scenario='tip_out', estimated=False, after=1.5)
    m = res.metrics
    assert m['time_to_contact'] is not None and m['rise_time'] is not None


def _input(theta_d, omega_d, t_m, accel=-0.2, w_l=15.0):
    return ControlInput(t=1.0, theta_m=V.i * (theta_d + 10.0), omega_m=V.i * (w_l + omega_d), theta_l=10.0,
                        omega_l=w_l, accel=accel, t_m=t_m, t_l=45.0, theta_d=theta_d, alpha=A)


def test_lq_back_up_outside_the_controllable_set():
    """25 mrad before the contact at 1.5 rad/s relative speed no request keeps theta_d <= alpha (eq. 44)."""
    law = make_controller('mpc_b', V)
    ref = LQ(V, lq_params_of(law.params), DT)
    law.reset(_input(-A - 0.01, 0.0, -15.0, accel=-0.5), -15.0)
    ref.reset(_input(-A - 0.01, 0.0, -15.0, accel=-0.5), -15.0)
    law.update(_input(-A - 0.01, 0.0, -15.0, accel=-0.5), 1.5, 60.0, CONTACT, -1)
    assert law.last_status == 'phase1'                             # the tip-in state is in K_N
    fast = _input(A - 0.025, 1.5, 150.0)
    law.reset(fast, 100.0)
    u = law.update(fast, 1.5, 60.0, BACKLASH, 1)
    assert law.last_status == 'backup' and law.phase == 1 and law.t_arr is None
    ref.reset(fast, 100.0)
    assert u == pytest.approx(ref.update(fast, 1.5, 60.0, BACKLASH, 1), rel=1e-12)
    # deep in the old contact (a hard engine brake): the release takes longer than contact_steps
    deep = _input(-A - 0.08, 0.0, -50.0, accel=-3.0)
    law.reset(deep, -50.0)
    law.update(deep, 1.5, 60.0, CONTACT, -1)
    assert law.last_status == 'backup'
    # invalid inputs: the back-up too
    bad = ControlInput(**{**_input(0.0, 0.0, 0.0).__dict__, 'valid': False})
    law.update(bad, 1.5, 60.0, CONTACT, 1)
    assert law.last_status == 'backup'


def test_the_back_up_takes_over_with_the_requests_in_flight():
    """An engine delay of 3 periods: the lq back-up's delay states at its takeover are the MPC's last three
    requests (they still act on the plant), not the last one three times."""
    v3 = V.replace(L_e=0.03)
    law = make_controller('mpc_b', v3)
    assert law.lq.delay_steps == 3
    tip = _input(-A - 0.01, 0.0, -15.0, accel=-0.5)
    law.reset(tip, -15.0)
    sent = [40.0, 80.0, 120.0]       # what the arbiter sent (its slew limit below the law's requests)
    for u in sent:
        law.update(tip, 1.5, 60.0, CONTACT, -1)
        assert law.last_status == 'phase1'
        law.track(u)
    deep = _input(-A - 0.08, 0.0, -50.0, accel=-3.0)        # outside K_N (a hard engine brake): the back-up
    ref, padded = LQ(v3, lq_params_of(law.params), DT), LQ(v3, lq_params_of(law.params), DT)
    ref.reset(deep, sent[-1], sent[::-1])
    padded.reset(deep, sent[-1])
    diff = []
    for k in range(3):       # the first output continues from the last request (bumpless); then the states act
        u = law.update(deep, 1.5, 60.0, CONTACT, -1)
        assert law.last_status == 'backup'
        u_ref, u_pad = ref.update(deep, 1.5, 60.0, CONTACT, -1), padded.update(deep, 1.5, 60.0, CONTACT, -1)
        assert u == pytest.approx(u_ref, rel=1e-12, abs=1e-9)
        diff.append(abs(u_ref - u_pad))
        for c in (law, ref, padded):
            c.track(u)
    print('the back-up with / without the requests in flight differs by', diff, 'Nm')
    assert diff[0] < 1e-9 and max(diff) > 1.0, diff


def test_no_traverse_without_a_tip():
    law = make_controller('mpc_c', V)
    x = _input(A + 0.05, 0.0, 60.0, accel=1.0)
    law.reset(x, 60.0)
    law.update(x, 1.0, 40.0, CONTACT, 1)                           # already in contact on the demanded side
    assert law.last_status == 'lq' and law.phase == 0


@pytest.mark.parametrize('name', ['mpc_b', 'mpc_c'])
def test_parameters_refused_by_name(name):
    assert name in CONTROLLERS and ArbiterParams.from_mapping({'controller': name}).controller == name
    for bad, key in (({'horizon': 1}, 'horizon'), ({'horizon': 12.5}, 'horizon'), ({'a_min': math.nan}, 'a_min'),
                     ({'theta_band': 0.0004}, 'theta_band'), ({'w_min': 0.1}, 'w_min'),
                     ({'impact_speed': -1.0}, 'impact_speed'), ({'delay_compensation': 1}, 'delay_compensation'),
                     ({'q_int': -1.0}, 'q_int'), ({'horizn': 20}, 'horizn')):
        with pytest.raises(ValueError, match=key):
            make_controller(name, V, bad)
    law = make_controller(name, V, {'horizon': 12.0, 'a_min': 1.0, 'q_int': 1e5})
    assert law.n == 12 and type(law.n) is int and law.lq.params.q_int == 1e5
    assert isinstance(law, MPCC if name == 'mpc_c' else MPCB)


def test_step_timer_times_every_update_and_puts_the_class_back():
    from backlash_controller.mpc_bench import StepTimer
    own_b = MPCB.__dict__['update']
    with StepTimer('mpc_c') as tm:
        assert MPCC.__dict__['update'] is not own_b
        _, res, _ = pwa_tip_in(V, 'mpc_c', t_end=0.3)
    assert 'update' not in MPCC.__dict__ and MPCB.__dict__['update'] is own_b      # inherited again
    s = tm.summary(0.0)
    assert s['all']['n'] == len(res.log) == 30
    n_mpc = sum(1 for _, info in res.log if info[0] in ('phase1', 'phase2'))
    assert 0 < s['mpc']['n'] == n_mpc
    assert 0 < s['all']['p50_ms'] <= s['all']['p99_ms'] <= s['all']['max_ms']
