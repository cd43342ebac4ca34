"""Each control law against its equations on hand-computed states (Paper I eqs. 8-18, Paper III §4)."""
import dataclasses
import math

import numpy as np
import pytest

from backlash_controller.base import BACKLASH, CONTACT, LowPass
from backlash_controller.laws import CONTROLLERS, make_controller
from backlash_controller.laws.industrial import Industrial, IndustrialParams
from backlash_controller.laws.lq import LQ, LQParams, lq_gain, lq_model
from backlash_controller.laws.pid import PID, PIDComp, PIDCompParams, PIDParams
from backlash_controller.laws.switching import Switching, SwitchingMod, SwitchingModParams, SwitchingParams
from backlash_controller.signals import ControlInput, from_estimate
from backlash_common.vehicle import default_vehicle

V = default_vehicle()
DT = 0.01


def inp(t=1.0, theta_m=120.0, omega_m=180.0, theta_l=10.0, omega_l=15.0, accel=-0.5, t_m=-20.0,
        t_l=30.0, theta_d=None, alpha=0.029):
    if theta_d is None:
        theta_d = theta_m / V.i - theta_l
    return ControlInput(t=t, theta_m=theta_m, omega_m=omega_m, theta_l=theta_l, omega_l=omega_l,
                        accel=accel, t_m=t_m, t_l=t_l, theta_d=theta_d, alpha=alpha)


def test_lowpass_exact_step_response():
    lp = LowPass(0.05, 0.01, 0.0)
    y = [lp(1.0) for _ in range(5)]
    assert y[-1] == pytest.approx(1 - math.exp(-5 * 0.01 / 0.05), rel=1e-12)
    assert LowPass(0.0, 0.01)(3.0) == 3.0


def test_pid_equation_8_by_hand():
    p = PIDParams(kp=20.0, ki=100.0, kd=2.0, tau_d=0.0, anti_windup=1.0)
    c = PID(V, p, DT)
    c.reset(inp(accel=-0.5), u_prev=-20.0)
    # first period after the reset continues from u_prev exactly (bumpless)
    assert c.update(inp(accel=-0.5), 1.5, 0.0) == pytest.approx(-20.0, abs=1e-12)
    integral = c.integral
    # next period: a = -0.4, e = 1.9: u = kp e + (I + ki e dt) - kd (a_k - a_k-1) / dt (b_D = 0)
    u = c.update(inp(accel=-0.4), 1.5, 0.0)
    e = 1.9
    assert u == pytest.approx(20 * e + integral + 100 * e * DT - 2.0 * 0.1 / DT, rel=1e-12)


def test_pid_anti_windup_back_calculation():
    c = PID(V, PIDParams(kp=10.0, ki=100.0, kd=0.0, anti_windup=1.0), DT)
    c.reset(inp(), 0.0)
    c.update(inp(accel=0.0), 1.0, 0.0)
    u = c.update(inp(accel=0.0), 1.0, 0.0)
    c.track(u - 5.0)                   # the arbiter limited it by 5 Nm
    assert c.update(inp(accel=0.0), 1.0, 0.0) == pytest.approx(u - 5.0 + 100 * 1.0 * DT, rel=1e-12)


def test_pid_comp_observer_and_compensator_steady_state():
    """Constant T_m and omega_m: T_g^ -> T_m (eq. 9), u_comp -> K T_m (eq. 10)."""
    p = PIDCompParams(kp=0.0, ki=0.0, kd=0.0, K=0.4, tau_filt=0.05)
    c = PIDComp(V, p, DT)
    x = inp(t_m=50.0, omega_m=100.0)
    c.reset(x, 0.0)
    for _ in range(200):
        c.update(x, 0.0, 0.0)
    assert c.t_g == pytest.approx(50.0, rel=1e-9)
    assert c.u_comp == pytest.approx(0.4 * 50.0, rel=1e-9)


def test_pid_comp_observer_sees_engine_acceleration():
    """omega_m ramping at w' with T_m constant: T_g^ -> T_m - J_m w' (eq. 9, b_m neglected);
    at 1 kHz against tau_filt = 50 ms the discrete filters are within 1 % of that."""
    p = PIDCompParams(kp=0.0, ki=0.0, kd=0.0, K=1.0, tau_filt=0.05)
    dt = 0.001
    c = PIDComp(V, p, dt)
    wdot = 40.0
    c.reset(inp(t_m=30.0, omega_m=100.0), 0.0)
    for k in range(2000):
        c.update(inp(t_m=30.0, omega_m=100.0 + wdot * k * dt), 0.0, 0.0)
    assert c.t_g == pytest.approx(30.0 - V.J_m * wdot, rel=1e-2)


def test_switching_contact_law_equation_12():
    p = SwitchingParams(k1=40.0, k2=400.0, k3=60.0, k4=900.0, landing_offset=0.0)
    c = Switching(V, p, DT)
    x = inp(theta_d=0.05)
    # first contact period anchors the reference at the present state: only the
    # acceleration feed-forward, friction and load terms remain
    u = c.update(x, 1.5, 0.0, CONTACT, side=1)
    J0 = V.J_m + V.J_l / V.i ** 2
    b0 = V.b_m + V.b_l / V.i ** 2
    assert u == pytest.approx(b0 * x.omega_m + x.t_l / V.i + J0 * V.i * 1.5 / V.r_wheel, rel=1e-12)
    # one period later with the engine 0.01 rad behind the reference position
    th_ref = x.theta_m / V.i - 0.029 + x.omega_m / V.i * DT + 0.5 * 1.5 / V.r_wheel * DT ** 2
    om_ref = x.omega_m / V.i + 1.5 / V.r_wheel * DT
    y = inp(theta_m=V.i * (th_ref + 0.029) - 0.01, omega_m=V.i * om_ref - 0.5, theta_d=0.05)
    u2 = c.update(y, 1.5, 0.0, CONTACT, side=1)
    expect = b0 * y.omega_m + y.t_l / V.i + J0 * (V.i * 1.5 / V.r_wheel - 40.0 * (-0.5) - 400.0 * (-0.01))
    assert u2 == pytest.approx(expect, rel=1e-9)


def test_switching_backlash_law_equation_14():
    p = SwitchingParams(k3=60.0, k4=900.0, landing_offset=0.005)
    c = Switching(V, p, DT)
    x = inp(theta_m=120.0, omega_m=181.0, theta_l=10.0, omega_l=15.0, accel=-0.1, theta_d=0.0)
    u = c.update(x, 1.5, 10.0, BACKLASH, side=1)
    th_i = 0.029 + 0.005
    expect = V.b_m * 181.0 + V.J_m * (V.i * (-0.1 / V.r_wheel) - 60.0 * (181.0 - V.i * 15.0)
                                      - 900.0 * (120.0 - V.i * 10.0 - V.i * th_i))
    assert u == pytest.approx(expect, rel=1e-12)


def test_switching_mod_backlash_law_equation_17_places_the_poles():
    """Eq. 17 on the engine model J_m w' = T_m, tau T_m' + T_m = u (no delay, free load):
    the error e = theta_m - i (theta_l + theta_i) obeys s^3 + k7 s^2 + k6 s + k5."""
    k5, k6, k7 = 8000.0, 1200.0, 60.0
    p = SwitchingModParams(k5=k5, k6=k6, k7=k7, landing_offset=0.0)
    c = SwitchingMod(V, p, 1e-4)
    v = V  # b_m = 0 on the reference car
    assert v.b_m == 0.0
    th_m, w_m, t_m = 0.0, 10.0, 5.0
    th_l, w_l = 0.0, 10.0 / V.i        # the load rolls at constant speed
    h = 1e-4
    errs = []
    for k in range(20000):
        x = inp(t=k * h, theta_m=th_m, omega_m=w_m, theta_l=th_l, omega_l=w_l, accel=0.0, t_m=t_m,
                theta_d=th_m / V.i - th_l)
        u = c.update(x, 0.0, 0.0, BACKLASH, side=1)
        # exact enough: explicit Euler at 0.1 ms
        th_m += w_m * h
        w_m += t_m / v.J_m * h
        t_m += (u - t_m) / v.tau_eng * h
        th_l += w_l * h
        errs.append(th_m - V.i * (th_l + 0.029))
    e = np.abs(np.array(errs))
    t = (np.arange(len(e)) + 1) * h
    # triple pole at -20/s: e ~ t^2 exp(-20 t) late; log-slope between 0.8 and 1.2 s
    # is -20 + 2 / t, about -18/s; a wrong coefficient moves the poles
    k0, k1 = int(0.8 / h), int(1.2 / h)
    slope = (math.log(e[k1]) - math.log(e[k0])) / (t[k1] - t[k0])
    assert -20.0 < slope < -16.0
    assert e[k1] < 1e-3 * e[0]


def test_industrial_fixed_wait_sequence():
    p = IndustrialParams(t_wait=0.25, hold_torque=5.0, rate_limit=1000.0, demand_hysteresis=2.0)
    c = Industrial(V, p, DT)
    c.reset(inp(t=0.0), -20.0)
    u = c.update(inp(t=0.0), -0.5, -20.0)
    assert u == pytest.approx(-20.0)
    c.track(u)
    # the demand jumps positive: hold +5 Nm for 0.25 s
    outs = []
    for k in range(1, 40):
        u = c.update(inp(t=k * DT), 1.5, 60.0)
        c.track(u)
        outs.append(u)
    assert all(o == 5.0 for o in outs[:25])
    # then follow the demand at 1000 Nm/s = 10 Nm per period
    assert outs[25] == pytest.approx(15.0)
    assert outs[26] == pytest.approx(25.0)
    assert outs[-1] == pytest.approx(60.0)


def test_lq_gain_stabilises_the_delayed_design_model():
    for dt in (0.01, 0.001):
        k = lq_gain(V, LQParams(), dt)
        a, b = lq_model(V)
        from backlash_estimator.kalman import discretize
        f, g, _ = discretize(a, b, np.zeros((4, 4)), dt)
        d = int(round(V.L_e / dt))
        n = 4 + d
        fa = np.zeros((n, n))
        ga = np.zeros((n, 1))
        fa[:4, :4] = f
        fa[:4, n - 1:n] = g
        ga[4, 0] = 1.0
        for j in range(5, n):
            fa[j, j - 1] = 1.0
        eig = np.linalg.eigvals(fa - ga @ k)
        assert np.max(np.abs(eig)) < 1.0


def _delayed_design(dt, h):
    from backlash_estimator.kalman import discretize
    a, b = lq_model(V)
    f, g, _ = discretize(a, b, np.zeros((4, 4)), dt)
    d = int(round(V.L_e / dt))
    n = 4 + h
    fa, ga = np.zeros((n, n)), np.zeros((n, 1))
    fa[:4, :4] = f
    fa[:4, 4 + d - 1:4 + d] = g
    ga[4, 0] = 1.0
    for j in range(5, n):
        fa[j, j - 1] = 1.0
    return fa, ga


def test_lq_gain_with_rate_penalty_is_optimal():
    """With r_du > 0 the gain minimises sum x'Qx + r_u u^2 + r_du (u - u_prev)^2: any
    perturbed gain costs more from the same start (the cost summed by simulation,
    not from the Riccati solution)."""
    p = LQParams(r_u=1e-3, r_du=0.3)
    dt = 0.01
    k = lq_gain(V, p, dt)
    fa, ga = _delayed_design(dt, k.shape[1] - 4)
    q = np.diag([p.q_twist, p.q_osc, p.q_torque, p.q_int])

    def cost(kk, x0):
        x, j = x0.copy(), 0.0
        for _ in range(1500):
            u = float(-(kk @ x)[0])
            j += x[:4] @ q @ x[:4] + p.r_u * u * u + p.r_du * (u - x[4]) ** 2
            x = fa @ x + ga[:, 0] * u
        return j

    rng = np.random.default_rng(3)
    x0 = np.array([0.01, 0.2, 30.0, 1e-3, 25.0])
    j0 = cost(k, x0)
    assert math.isfinite(j0)
    for _ in range(12):
        dk = k * (1.0 + 0.02 * rng.standard_normal(k.shape))
        assert cost(dk, x0) > j0
    # the rate penalty changes the gain (it is not ignored)
    assert not np.allclose(k, lq_gain(V, LQParams(r_u=1e-3), dt))


def test_lq_rate_penalty_smooths_the_request_on_noisy_inputs():
    """The same noisy inputs in steady contact: r_du makes the per-period change
    of the request smaller."""
    def chatter(r_du):
        c = LQ(V, LQParams(r_u=6e-4, q_osc=34.0, q_int=1e6, r_du=r_du), DT)
        rng = np.random.default_rng(0)
        us = []
        c.reset(inp(), 30.0)
        for k in range(300):
            e = rng.standard_normal(3)
            x = inp(t=k * DT, theta_d=0.045 + 2e-4 * e[0], omega_m=V.i * (15.0 + 0.01 * e[1]),
                    t_m=30.0 + 0.7 * e[2], accel=0.5)
            u = c.update(x, 0.5, 30.0, CONTACT, side=1)
            c.track(u)
            us.append(u)
        return float(np.std(np.diff(us[50:])))

    assert chatter(0.3) < 0.25 * chatter(0.0)


def test_lq_gain_scheduling_is_bumpless_and_returns_at_a_change():
    """steady_after 0.1 s, steady_blend 0.1 s: the gain blends to the r_du_steady one
    (weight 0 -> 1 over 10 periods), the request does not step when it does, and a
    change of a_ref brings the transient gain back at once."""
    p = LQParams(r_u=6e-4, r_du=0.3, steady_after=0.1, steady_blend=0.1, r_du_steady=20.0)
    c = LQ(V, p, DT)
    assert not np.allclose(c.K_transient, c.K_steady)
    x = inp(theta_d=0.045, t_m=30.0, accel=0.49)
    c.reset(x, 30.0)
    us, ws = [], []
    for _ in range(40):
        u = c.update(x, 0.5, 30.0, CONTACT, side=1)
        c.track(u)
        us.append(u)
        ws.append(c.steady)
    assert ws[5] == 0.0 and 0.0 < ws[14] < 1.0 and ws[-1] == 1.0
    assert all(b >= a for a, b in zip(ws, ws[1:]))             # a ramp, not a jump
    assert np.allclose(c.K, c.K_steady)
    # with constant inputs only the integral moves the request: a few 0.01 Nm per period,
    # from the first period on (the stored past requests start at the takeover's request)
    assert np.max(np.abs(np.diff(us))) < 0.1
    u_before = us[-1]
    u = c.update(x, 0.8, 40.0, CONTACT, side=1)                # a new request
    assert c.steady == 0.0 and np.allclose(c.K, c.K_transient)
    # bumpless at the change of gain: the request moves by the integral's own step only
    assert u - u_before == pytest.approx(-c.K[3] * (0.49 - 0.8) * DT, abs=0.05)   # (+ the delay state's share)


def test_lq_bumpless_start_and_integral():
    c = LQ(V, LQParams(), DT)
    x = inp(theta_d=0.06, t_m=40.0, accel=1.0)
    c.reset(x, 37.0)
    assert c.update(x, 1.5, 40.0, CONTACT, side=1) == pytest.approx(37.0, abs=1e-9)
    z = c.z
    c.track(37.0)
    c.update(x, 1.5, 40.0, CONTACT, side=1)
    assert c.z == pytest.approx(z + (1.0 - 1.5) * DT, rel=1e-12)


def test_from_estimate_acceleration_from_the_model():
    x = [120.0, 180.0, 10.0, 15.0, 30.0, 40.0, 0.029]
    th_d = 120.0 / V.i - 10.0
    i = from_estimate(1.0, x, True, 0.029, V)
    t_s = V.k * (th_d - 0.029) + V.c * (180.0 / V.i - 15.0)
    assert i.accel == pytest.approx(V.r_wheel * (t_s - 30.0 - V.b_l * 15.0) / V.J_l, rel=1e-12)
    assert i.theta_d == pytest.approx(th_d) and i.t_m == 40.0 and i.valid
    gap = from_estimate(1.0, x, False, 0.029, V)
    assert gap.accel == pytest.approx(V.r_wheel * (-30.0 - V.b_l * 15.0) / V.J_l)
    assert not from_estimate(1.0, x[:6] + [math.nan], True, 0.029, V).valid


@pytest.mark.parametrize('name', sorted(CONTROLLERS))
def test_every_law_validates_its_parameters(name):
    pcls = CONTROLLERS[name][1]
    key = next(f.name for f in dataclasses.fields(pcls) if isinstance(f.default, float))
    with pytest.raises(ValueError, match=key):
        make_controller(name, V, {key: float('nan')})
    with pytest.raises(ValueError, match='unknown parameter'):
        make_controller(name, V, {'no_such_key': 1.0})
    with pytest.raises(ValueError, match='unknown controller'):
        make_controller('nope', V)
