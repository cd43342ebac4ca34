"""Plant: two-inertia powertrain with backlash (thesis section 2.3.1, eqs. 2.3-2.8).

Notation: theta_d = theta_m/i - theta_l (shaft twist incl. gap), omega_d its rate,
T_s = k (theta_d - theta_b) + c omega_d in contact (eq. 2.3), 0 in the gap, and in the
gap d theta_b/dt = omega_d + k/c (theta_d - theta_b) (eq. 2.4). Reference car values
(SPEC section 1): J_m 0.3, J_l 140, k 1e4, c 120, i 12, alpha 0.029, tau 0.1, L_e 0.01,
r 0.33, T_m in [-50, 200], u_min -500.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from powertrain_sim.model import EngineMode, Mech, mode_matrices
from powertrain_sim.plant import Plant, PlantConfig, steady_state
from backlash_common.road import GRAVITY, RoadLoad, RoadParams
from powertrain_sim.scenarios import DriverProfile, OpenLoopTorque, tip_in, tip_out
from powertrain_sim.simulate import Simulator, simulate

NO_ROAD = RoadParams(c_rr=0.0, cd_a=0.0)


def hand_road_torque(v, speed, p=RoadParams()):
    """T_l = r (m g c_rr tanh(v/v_s) + m g sin(grade) + 0.5 rho cdA v^2), m = J_l/r^2."""
    m = v.J_l / v.r_wheel ** 2
    return v.r_wheel * (m * GRAVITY * p.c_rr * math.cos(p.grade) * math.tanh(speed / p.v_smooth)
                        + m * GRAVITY * math.sin(p.grade)
                        + 0.5 * p.rho * p.cd_a * speed * abs(speed))


def hand_shaft_torque(v, x, c=None):
    c = v.c if c is None else c
    return v.k * (x[0] / v.i - x[2] - x[5]) + c * (x[1] / v.i - x[3])


def run_profile(vehicle, profile, seconds, config=PlantConfig(), segments=None):
    """Open-loop feed-forward driver at 10 ms, as simulate() runs it, on a bare Plant."""
    road = RoadLoad(config.road, vehicle.r_wheel, vehicle.J_l)
    x0, u0 = steady_state(vehicle, road, profile.v0, profile.accels[0], config.backlash_model)
    plant = Plant(vehicle, config, x0=x0, u0=u0,
                  segment_callback=None if segments is None else segments.append)
    driver = OpenLoopTorque(vehicle, config.road, profile)
    per = int(round(0.01 / config.step))
    truth = []
    for _ in range(int(round(seconds / 0.01))):
        plant.request_torque(driver(plant.t))
        truth.extend(plant.step() for _ in range(per))
    return plant, truth


def as_arrays(truth):
    return {name: np.array([getattr(s, name) for s in truth]) for name in truth[0]._fields}


# ----------------------------------------------------------------- steady state
def test_hand_road_torque_at_5_mps(ref_vehicle):
    # m = 140/0.33^2 = 1285.58 kg; roll 0.33*1285.58*9.81*0.01 = 41.618 Nm (tanh(50) = 1);
    # aero 0.33*0.5*1.2*0.65*25 = 3.2175 Nm; T_l = 44.836 Nm
    assert hand_road_torque(ref_vehicle, 5.0) == pytest.approx(44.836, abs=1e-3)
    road = RoadLoad(RoadParams(), ref_vehicle.r_wheel, ref_vehicle.J_l)
    assert road.torque(5.0 / 0.33) == pytest.approx(44.836, abs=1e-3)
    assert road.torque(-5.0 / 0.33) == pytest.approx(-44.836, abs=1e-3)


@pytest.mark.parametrize('a0,side', [(1.5, 1.0), (1.0, 1.0), (-0.5, -1.0)])
def test_steady_contact_twist(ref_vehicle, a0, side):
    """theta_d = side*alpha + T_s/k with T_s = J_l a/r + T_l, held at constant request.

    a0 = 1.5: T_s = 140*1.5/0.33 + 44.84 = 681.2 Nm, theta_d = 0.029 + 0.0681 = 0.0971 rad
    (SPEC: ~0.1 rad). a0 = -0.5: T_s = -212.1 + 44.8 = -167.3 Nm, theta_d = -0.0457 rad.
    With the request held the speed rises, T_l grows (aero) and T_s drifts by
    (i^2 J_m / J_eq) dT_l = 0.236 * 0.6 Nm over 0.3 s: < 2e-5 rad of theta_d.
    """
    v = ref_vehicle
    t_l = hand_road_torque(v, 5.0)
    t_s = v.J_l * a0 / v.r_wheel + t_l
    theta_d = side * v.alpha + t_s / v.k
    if a0 == 1.5:
        assert theta_d == pytest.approx(0.0971, abs=2e-4)
    road = RoadLoad(RoadParams(), v.r_wheel, v.J_l)
    x0, u0 = steady_state(v, road, 5.0, a0)
    # T_m = J_m i dw_l + T_s/i (engine inertia accelerates too)
    assert u0 == pytest.approx(v.J_m * v.i * a0 / v.r_wheel + t_s / v.i, rel=1e-9)
    assert x0[5] == side * v.alpha
    assert x0[0] / v.i - x0[2] == pytest.approx(theta_d, rel=1e-9)
    assert x0[1] == pytest.approx(v.i * 5.0 / v.r_wheel, rel=1e-12)
    plant = Plant(v, PlantConfig(), x0=x0, u0=u0)
    truth = []
    for _ in range(30):
        assert plant.request_torque(u0) == 'ok'
        truth.extend(plant.step() for _ in range(10))
    tr = as_arrays(truth)
    assert np.max(np.abs(tr['theta_d'] - theta_d)) < 5e-5
    # in contact theta_b is held at the contact side (rounding of the exact propagation only)
    assert np.max(np.abs(tr['theta_b'] - side * v.alpha)) < 1e-12
    assert np.max(np.abs(tr['t_s'] - t_s)) < 1.0
    assert np.max(np.abs(tr['accel'] - a0)) < 3e-3
    assert plant.events == []


def test_steady_contact_twist_exact_without_road_load(ref_vehicle):
    # No road load: the rigid motion is exact, T_s = J_l a / r = 636.36 Nm forever.
    v = ref_vehicle
    road = RoadLoad(NO_ROAD, v.r_wheel, v.J_l)
    x0, u0 = steady_state(v, road, 5.0, 1.5)
    plant = Plant(v, PlantConfig(road=NO_ROAD), x0=x0, u0=u0)
    tr = as_arrays([plant.step() for _ in range(300)])
    theta_d = v.alpha + 140 * 1.5 / 0.33 / 1e4
    assert np.max(np.abs(tr['theta_d'] - theta_d)) < 1e-9
    assert np.max(np.abs(tr['accel'] - 1.5)) < 1e-7
    # speed v(t) = 5 + 1.5 t
    assert np.max(np.abs(tr['omega_l'] * v.r_wheel - (5 + 1.5 * tr['t']))) < 1e-8


# ----------------------------------------------------------------- shuffle
def test_contact_mode_eigenvalues(ref_vehicle):
    """theta_d'' = -(1/J_l + 1/(i^2 J_m)) (k theta_d + c theta_d').

    w_n^2 = 1e4 (1/140 + 1/43.2) = 302.91 -> f_n = 2.770 Hz;
    sigma = c (1/J_l + 1/(i^2 J_m)) / 2 = 1.8175 1/s; w_d = sqrt(w_n^2 - sigma^2) = 17.309.
    """
    v = ref_vehicle
    s = 1 / v.J_l + 1 / (v.J_m * v.i ** 2)
    wn = math.sqrt(v.k * s)
    sigma = v.c * s / 2
    wd = math.sqrt(wn ** 2 - sigma ** 2)
    assert wn / (2 * math.pi) == pytest.approx(2.77, abs=0.005)
    for mech in (Mech.CONTACT_POS, Mech.CONTACT_NEG):
        a, _ = mode_matrices(v, mech, EngineMode.FREE)
        lam = np.linalg.eigvals(a)
        osc = lam[np.abs(lam.imag) > 1.0]
        assert len(osc) == 2
        assert abs(osc[0]) / (2 * math.pi) == pytest.approx(wn / (2 * math.pi), rel=1e-9)
        assert osc[0].real == pytest.approx(-sigma, rel=1e-9)
        assert abs(osc[0].imag) == pytest.approx(wd, rel=1e-9)
        # the engine lag pole -1/tau and the rigid-body poles at 0
        rest = np.sort_complex(lam[np.abs(lam.imag) <= 1.0])
        assert rest[0].real == pytest.approx(-1 / v.tau_eng, rel=1e-9)
        assert np.all(np.abs(rest[1:]) < 1e-6)


def test_gap_mode_eigenvalues(ref_vehicle):
    # In the gap the inertias are free (poles 0), the engine lag -1/tau, and theta_b
    # relaxes towards theta_d with -k/c = -83.33 1/s (eq. 2.4).
    v = ref_vehicle
    a, _ = mode_matrices(v, Mech.GAP, EngineMode.FREE)
    lam = np.sort(np.linalg.eigvals(a).real)
    assert lam[0] == pytest.approx(-v.k / v.c, rel=1e-9)
    assert lam[1] == pytest.approx(-1 / v.tau_eng, rel=1e-9)
    assert np.all(np.abs(lam[2:]) < 1e-9)
    a_sat, _ = mode_matrices(v, Mech.GAP, EngineMode.SAT_HIGH)
    assert np.all(a_sat[4] == 0)  # saturated: T_m held


def test_shuffle_period_in_simulation(ref_vehicle):
    """Step 1.0 -> 1.5 m/s^2 feed-forward in deep contact (no road load).

    Feed-forward without road load: T_m = (a/r) J_eq / i, final a1 = r i u1 / J_eq = 1.5.
    The oscillation of a - a1 has the damped frequency w_d of the contact eigenvalues
    (period 2 pi / 17.309 = 0.3630 s); the engine lag transient has died out (e^-6)
    after 0.6 s.
    """
    v = ref_vehicle
    road = RoadLoad(NO_ROAD, v.r_wheel, v.J_l)
    x0, u0 = steady_state(v, road, 5.0, 1.0)
    assert u0 == pytest.approx(1.0 / v.r_wheel * v.J_eq_load / v.i, rel=1e-9)
    u1 = 1.5 / v.r_wheel * v.J_eq_load / v.i
    plant = Plant(v, PlantConfig(road=NO_ROAD), x0=x0, u0=u0)
    plant.request_torque(u1)
    tr = as_arrays([plant.step() for _ in range(2500)])
    assert plant.events == []  # no gap crossing
    a1 = v.r_wheel * v.i * u1 / v.J_eq_load
    assert a1 == pytest.approx(1.5, rel=1e-12)
    sel = tr['t'] > 0.6
    t, e = tr['t'][sel], tr['accel'][sel] - a1
    k = np.flatnonzero(np.sign(e[1:]) != np.sign(e[:-1]))
    tc = t[k] - e[k] * (t[k + 1] - t[k]) / (e[k + 1] - e[k])
    assert len(tc) >= 8
    period = 2 * (tc[-1] - tc[0]) / (len(tc) - 1)
    a, _ = mode_matrices(v, Mech.CONTACT_POS, EngineMode.FREE)
    lam = np.linalg.eigvals(a)
    wd = np.max(np.abs(lam.imag))
    assert 2 * math.pi / wd == pytest.approx(0.3630, abs=5e-4)
    assert period == pytest.approx(2 * math.pi / wd, rel=0.01)
    # decay of the oscillation envelope: e^{-sigma t}, sigma = 1.8175
    peaks = [np.max(np.abs(e[(t >= a_) & (t < b_)])) for a_, b_ in zip(tc[:-2:2], tc[2::2])]
    ratio = peaks[-1] / peaks[0]
    expect = math.exp(-1.8175 * (tc[2 * (len(peaks) - 1)] - tc[0]))
    assert ratio == pytest.approx(expect, rel=0.05)


# ----------------------------------------------------------------- gap
def test_zero_shaft_torque_in_gap(ref_vehicle):
    """In the gap T_s = 0, so J_l dw_l/dt = -T_l: a = -r T_l / J_l (b_l = 0)."""
    v = ref_vehicle
    prof = tip_in(t0=0.5, duration=1.5)
    driver = OpenLoopTorque(v, RoadParams(), prof)
    rec = simulate(v, lambda t, s: driver(t), 1.5)
    tr = rec.truth
    assert np.allclose(np.diff(tr['t']), 1e-3, atol=1e-12)
    gap = np.abs(tr['theta_b']) < v.alpha * (1 - 1e-9)
    assert gap.sum() >= 30  # the traverse takes tens of ms
    assert np.all(tr['t_s'][gap] == 0.0)
    assert np.allclose(tr['accel'][gap], -v.r_wheel * tr['t_l'][gap] / v.J_l, rtol=1e-12, atol=0)
    # T_l is the road load of SPEC/road.py at the current speed (held over 1 ms steps)
    hand = np.array([hand_road_torque(v, w * v.r_wheel) for w in tr['omega_l'][gap]])
    assert np.allclose(tr['t_l'][gap], hand, rtol=1e-4)
    # in contact the shaft torque is eq. 2.3 with theta_b = +-alpha
    con = ~gap
    x = np.vstack([tr['theta_m'], tr['omega_m'], tr['theta_l'], tr['omega_l'],
                   tr['t_m'], tr['theta_b']])
    assert np.allclose(tr['t_s'][con], hand_shaft_torque(v, x[:, con]), rtol=1e-9, atol=1e-6)
    assert np.allclose(tr['theta_d'], tr['theta_m'] / v.i - tr['theta_l'], atol=1e-12)


def _tip_in_out_profile():
    return DriverProfile('in_out', (0.0, 0.3, 1.3), (-0.5, 1.5, -0.5), 5.0, 2.3)


def test_gap_entered_and_left_only_at_alpha(ref_vehicle):
    v = ref_vehicle
    segs = []
    plant, truth = run_profile(v, _tip_in_out_profile(), 2.3, segments=segs)
    tr = as_arrays(truth)
    assert np.max(np.abs(tr['theta_b'])) <= v.alpha + 1e-9
    # Segment ends at an event are placed just past the crossing, on whole nanoseconds:
    # at most 1 ns of gap travel beyond alpha, |d theta_b/dt| * 1e-9 < 3e-9 rad here.
    for s in segs:
        assert abs(s.x0[5]) <= v.alpha + 1e-9 and abs(s.x1[5]) <= v.alpha + 3e-9
    mech = [(t, k) for t, k in plant.events if k in ('release', 'contact+', 'contact-')]
    kinds = [k for _, k in mech]
    # tip-in: release, contact+; tip-out: release, contact- (and possibly one bounce,
    # see test_tip_out_bounce_is_not_chatter): strictly alternating
    assert kinds[:4] == ['release', 'contact+', 'release', 'contact-']
    assert all(k == 'release' for k in kinds[0::2])
    assert all(k.startswith('contact') for k in kinds[1::2])
    ends = {s.t0_ns + int(round(s.dt * 1e9)): s for s in segs}
    side_before = -1.0
    for t, kind in mech:
        seg = ends[int(round(t * 1e9))]   # the segment that ends at the event
        x = seg.x1
        if kind == 'release':
            # the contact opens where T_s = k(theta_d - theta_b) + c omega_d changes sign
            assert abs(hand_shaft_torque(v, x)) < 1e-3
            assert x[5] == pytest.approx(side_before * v.alpha, abs=1e-11)
        else:
            side = 1.0 if kind == 'contact+' else -1.0
            assert x[5] == pytest.approx(side * v.alpha, abs=3e-9)
            assert side * x[5] >= v.alpha  # just past the crossing: the contact condition holds
            w_rel = x[1] / v.i - x[3]
            assert side * w_rel > 0.1  # closing the gap, towards the contact side
            side_before = side


def test_no_chatter_tip_in(ref_vehicle):
    v = ref_vehicle
    plant, _ = run_profile(v, tip_in(t0=0.3, duration=1.8), 1.8)
    assert [k for _, k in plant.events] == ['release', 'contact+']
    assert plant.mode_changes == 2


def test_tip_out_bounce_is_not_chatter(ref_vehicle):
    # The open-loop tip-out hits negative contact at ~0.84 rad/s; the contact oscillation
    # (amplitude ~ sqrt(0.0167^2 + (0.84/17.3)^2) = 0.05 rad around theta_d = -0.0457)
    # swings back past -alpha: one physical bounce ~0.2 s later (confirmed by the
    # independent integration below), but never a burst of switches.
    v = ref_vehicle
    plant, _ = run_profile(v, tip_out(t0=0.3, duration=1.8), 1.8)
    kinds = [k for _, k in plant.events]
    assert kinds[:2] == ['release', 'contact-'] and 'contact+' not in kinds
    assert all(k == 'release' for k in kinds[0::2]) and len(kinds) <= 4
    assert all(k == 'contact-' for k in kinds[1::2])
    times = [t for t, _ in plant.events]
    assert np.min(np.diff(times)) > 0.05


def reference_events(v, profile, seconds, road_params=RoadParams()):
    """Independent switched-ODE integration of eqs. 2.3-2.8 (RK45, rtol 1e-11).

    Same open-loop request sequence (10 ms, delayed by L_e); road load evaluated
    continuously (the plant holds it over 1 ms: ~1e-8 s difference in event times).
    """
    from scipy.integrate import solve_ivp
    road = RoadLoad(road_params, v.r_wheel, v.J_l)
    x0, u0 = steady_state(v, road, profile.v0, profile.accels[0])
    driver = OpenLoopTorque(v, road_params, profile)
    req_t = np.arange(int(round(seconds / 0.01))) * 0.01
    reqs = [driver(t) for t in req_t]
    a = v.alpha

    def t_s(x):
        return v.k * (x[0] / v.i - x[2] - x[5]) + v.c * (x[1] / v.i - x[3])

    def f(t, x, mode, u):
        ts = 0.0 if mode == 0 else t_s(x)
        dx = np.zeros(6)
        dx[0], dx[1] = x[1], (x[4] - ts / v.i) / v.J_m
        dx[2], dx[3] = x[3], (ts - road.torque(x[3])) / v.J_l
        dx[4] = (u - x[4]) / v.tau_eng
        if mode == 0:
            dx[5] = x[1] / v.i - x[3] + v.k / v.c * (x[0] / v.i - x[2] - x[5])
        return dx

    def event(fun):
        fun.terminal, fun.direction = True, 1
        return fun

    breaks = [t + v.L_e for t in req_t[1:]] + [seconds]
    x, mode, t, events = np.array(x0), int(np.sign(x0[5])), 0.0, []
    for k, t_b in enumerate(breaks):
        u = reqs[k]
        while t < t_b - 1e-15:
            if mode == 0:
                evs = [event(lambda t_, x_, *_: x_[5] - a), event(lambda t_, x_, *_: -x_[5] - a)]
            else:
                evs = [event(lambda t_, x_, *_, m=mode: -m * t_s(x_))]
            sol = solve_ivp(f, (t, t_b), x, args=(mode, u), events=evs, rtol=1e-11,
                            atol=1e-13, max_step=1e-3)
            x, t = sol.y[:, -1].copy(), sol.t[-1]
            if sol.status == 1:
                if mode == 0:
                    mode = 1 if len(sol.t_events[0]) else -1
                    x[5] = mode * a
                    events.append((t, 'contact+' if mode > 0 else 'contact-'))
                else:
                    mode = 0
                    events.append((t, 'release'))
    return events


@pytest.mark.parametrize('maker,road,tol', [
    (tip_in, RoadParams(), 1e-6), (tip_out, RoadParams(), 1e-6),
    # without road load the plant's per-mode propagation is exact: events to the ns
    (tip_in, NO_ROAD, 5e-9), (tip_out, NO_ROAD, 5e-9)])
def test_events_match_independent_integration(ref_vehicle, maker, road, tol):
    v = ref_vehicle
    prof = maker(t0=0.3, duration=1.2)
    plant, _ = run_profile(v, prof, 1.2, config=PlantConfig(road=road))
    ref = reference_events(v, prof, 1.2, road_params=road)
    assert [k for _, k in plant.events] == [k for _, k in ref]
    for (t1, _), (t2, _) in zip(plant.events, ref):
        assert abs(t1 - t2) < tol


def test_no_energy_created_in_gap(ref_vehicle):
    """T_m = 0, no road load, start in the gap with the shaft twisted by 0.01 rad.

    Free inertias: omega_m, omega_l constant, so the kinetic energy is constant. Eq. 2.4:
    d(theta_d - theta_b)/dt = -k/c (theta_d - theta_b), so the twist decays as
    0.01 exp(-t k/c) (time constant c/k = 12 ms), spring energy 0.5 k (..)^2 =
    0.5 J exp(-2 t k/c). theta_d grows by omega_d t = 0.002 rad in 0.1 s: stays in the gap.
    """
    v = ref_vehicle
    w_l, w_rel, twist = 10.0, 0.02, 0.01
    x0 = [v.i * twist, v.i * (w_l + w_rel), 0.0, w_l, 0.0, 0.0]
    plant = Plant(v, PlantConfig(road=NO_ROAD), x0=x0, u0=0.0)
    assert plant.mech == Mech.GAP
    tr = as_arrays([plant.step() for _ in range(100)])
    assert plant.events == []
    ke0 = 0.5 * v.J_m * x0[1] ** 2 + 0.5 * v.J_l * x0[3] ** 2
    ke = 0.5 * v.J_m * tr['omega_m'] ** 2 + 0.5 * v.J_l * tr['omega_l'] ** 2
    assert np.allclose(ke, ke0, rtol=1e-12)
    rel = tr['theta_d'] - tr['theta_b']
    assert np.allclose(rel, twist * np.exp(-tr['t'] * v.k / v.c), atol=1e-10, rtol=0)
    spring = 0.5 * v.k * rel ** 2
    assert spring[0] < 0.5 and np.all(np.diff(spring) < 0)
    assert spring[-1] < 0.5 * math.exp(-2 * 0.1 * v.k / v.c) * 1.0001
    total = np.concatenate([[ke0 + 0.5 * v.k * twist ** 2], ke + spring])
    assert np.all(np.diff(total) <= 1e-9)
    assert np.all(tr['t_s'] == 0.0) and np.all(tr['t_m'] == 0.0)
    assert np.allclose(tr['theta_d'], twist + w_rel * tr['t'], atol=1e-12)


# ----------------------------------------------------------------- engine
def _plant_at(vehicle, a0=-0.5, config=PlantConfig()):
    road = RoadLoad(config.road, vehicle.r_wheel, vehicle.J_l)
    x0, u0 = steady_state(vehicle, road, 5.0, a0, config.backlash_model)
    return Plant(vehicle, config, x0=x0, u0=u0), u0


@pytest.mark.parametrize('l_e', [0.01, 0.0123, 0.0])
def test_engine_lag_and_delay(ref_vehicle, l_e):
    """Request step u0 -> u1 at ts: T_m = u0 until ts + L_e, then
    u1 + (u0 - u1) exp(-(t - ts - L_e)/tau) (eq. 2.8 with the delay). L_e = 12.3 ms puts
    the switch inside a 1 ms step."""
    v = ref_vehicle.replace(L_e=l_e)
    plant, u0 = _plant_at(v)
    # u0 = J_m i a/r + T_s/i = -5.4545 + (-212.12 + 44.836)/12 = -19.395 Nm
    assert u0 == pytest.approx(-19.395, abs=1e-3)
    for _ in range(100):
        plant.step()
    ts, u1 = plant.t, 100.0
    assert ts == pytest.approx(0.1, abs=1e-12)
    assert plant.request_torque(u1) == 'ok'
    tr = as_arrays([plant.step() for _ in range(400)])
    tau = (tr['t'] - ts - l_e)
    expect = np.where(tau <= 0, u0, u1 + (u0 - u1) * np.exp(-np.maximum(tau, 0) / v.tau_eng))
    assert np.max(np.abs(tr['t_m'] - expect)) <= 1e-6 * abs(u1 - u0)
    # spot checks: one time constant after the delay, 63.2 % of the step
    for dt_after in (0.0, 0.05, 0.1, 0.2):
        t_check = ts + l_e + dt_after
        k = np.flatnonzero(np.abs(tr['t'] - t_check) < 1e-9)
        if len(k):
            want = u1 + (u0 - u1) * math.exp(-dt_after / v.tau_eng)  # 63.2 % at 0.1 s
            assert tr['t_m'][k[0]] == pytest.approx(want, rel=1e-6)
    assert np.all(tr['u_delayed'][tau < -1e-9] == u0)
    assert np.all(tr['u_delayed'][tau > 1e-9] == u1)


def test_request_saturated_high(ref_vehicle):
    v = ref_vehicle
    plant, u0 = _plant_at(v)
    for _ in range(10):
        plant.step()
    ts = plant.t
    assert plant.request_torque(500.0) == 'saturated'
    assert plant.u_request == v.T_m_max == 200.0
    assert plant.requests_saturated == 1
    tr = as_arrays([plant.step() for _ in range(600)])
    tau = tr['t'] - ts - v.L_e
    expect = np.where(tau <= 0, u0, 200 + (u0 - 200) * np.exp(-np.maximum(tau, 0) / v.tau_eng))
    assert np.max(np.abs(tr['t_m'] - expect)) < 1e-6 * 220
    assert np.all(tr['t_m'] <= v.T_m_max + 1e-9)
    assert tr['t_m'][-1] > 199.0


def test_request_u_min_and_clamp_low(ref_vehicle):
    """-500 = u_min is a valid request; T_m = -500 + (u0 + 500) exp(-t'/tau) reaches
    T_m_min = -50 at t' = tau ln((u0 + 500)/450) = 0.1 ln(480.6/450) = 6.58 ms after the
    delay, then stays at -50 exactly; a later request of -40 releases it:
    T_m = -40 - 10 exp(-t''/tau)."""
    v = ref_vehicle
    plant, u0 = _plant_at(v)
    for _ in range(10):
        plant.step()
    ts = plant.t
    assert plant.request_torque(-500.0) == 'ok'
    assert plant.requests_saturated == 0
    assert plant.request_torque(-600.0) == 'saturated'
    assert plant.u_request == v.u_min == -500.0
    t_hit = ts + v.L_e + v.tau_eng * math.log((u0 + 500) / 450)
    assert t_hit - ts - v.L_e == pytest.approx(0.00658, abs=2e-5)
    tr = as_arrays([plant.step() for _ in range(300)])
    sat = [t for t, k in plant.events if k == 'sat-']
    assert len(sat) == 1 and sat[0] == pytest.approx(t_hit, abs=1e-8)
    before = tr['t'] < t_hit
    tau = tr['t'] - ts - v.L_e
    expect = np.where(tau <= 0, u0, -500 + (u0 + 500) * np.exp(-np.maximum(tau, 0) / v.tau_eng))
    assert np.max(np.abs(tr['t_m'][before] - expect[before])) < 1e-6 * 500
    assert np.all(tr['t_m'][~before] == v.T_m_min)
    assert np.all(tr['t_m'] >= v.T_m_min)
    t2 = plant.t
    assert plant.request_torque(-40.0) == 'ok'
    tr2 = as_arrays([plant.step() for _ in range(200)])
    tau2 = tr2['t'] - t2 - v.L_e
    expect2 = np.where(tau2 <= 0, -50.0, -40.0 - 10.0 * np.exp(-np.maximum(tau2, 0) / v.tau_eng))
    assert np.max(np.abs(tr2['t_m'] - expect2)) < 1e-6 * 10


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, None, 'abc'])
def test_request_rejected(ref_vehicle, bad):
    v = ref_vehicle
    plant, u0 = _plant_at(v)
    assert plant.request_torque(50.0) == 'ok'
    assert plant.request_torque(bad) == 'rejected'
    assert plant.requests_rejected == 1
    assert plant.u_request == 50.0
    assert plant.request_torque(bad) == 'rejected'
    assert plant.requests_rejected == 2
    tr = as_arrays([plant.step() for _ in range(100)])
    tau = tr['t'] - v.L_e
    expect = np.where(tau <= 0, u0, 50 + (u0 - 50) * np.exp(-np.maximum(tau, 0) / v.tau_eng))
    assert np.all(np.isfinite(tr['t_m']))
    assert np.max(np.abs(tr['t_m'] - expect)) < 1e-6 * 70


def test_plant_config_validation():
    with pytest.raises(ValueError, match='step'):
        PlantConfig(step=0.0)
    with pytest.raises(ValueError, match='step'):
        PlantConfig(step=math.nan)
    with pytest.raises(ValueError, match='backlash_model'):
        PlantConfig(backlash_model='coulomb')


# ----------------------------------------------------------------- dead-zone models
@pytest.mark.parametrize('model', ['deadzone', 'deadzone_damped'])
def test_deadzone_models_tip_in(ref_vehicle, model):
    """Eq. 2.1: T_s = k (theta_d - alpha sgn) in contact, 0 in the gap where theta_b tracks
    theta_d; eq. 2.2 adds c omega_d in contact."""
    v = ref_vehicle
    cfg = PlantConfig(backlash_model=model)
    plant, truth = run_profile(v, tip_in(t0=0.3, duration=1.5), 1.5, config=cfg)
    kinds = [k for _, k in plant.events]
    if model == 'deadzone':
        # No damping anywhere (eq. 2.1): the contact oscillation after the impact at
        # ~1.3 rad/s has amplitude ~ sqrt(0.068^2 + (1.3/17.4)^2) = 0.10 rad > the 0.068 rad
        # between alpha and the steady twist, so it re-opens the gap once per shuffle
        # period and never decays.
        assert len(kinds) >= 4 and 'contact-' not in kinds
        assert all(k == 'release' for k in kinds[0::2])
        assert all(k == 'contact+' for k in kinds[1::2])
        times = np.array([t for t, _ in plant.events])
        assert np.min(np.diff(times)) > 0.05
    else:
        assert kinds == ['release', 'contact+']
    tr = as_arrays(truth)
    x = np.vstack([tr['theta_m'], tr['omega_m'], tr['theta_l'], tr['omega_l'],
                   tr['t_m'], tr['theta_b']])
    gap = np.abs(tr['theta_b']) < v.alpha * (1 - 1e-9)
    assert gap.sum() >= 20
    assert np.all(tr['t_s'][gap] == 0.0)
    assert np.allclose(tr['theta_b'][gap], tr['theta_d'][gap], atol=1e-9)
    con = ~gap
    side = np.sign(tr['theta_b'][con])
    c = 0.0 if model == 'deadzone' else v.c
    expect = v.k * (tr['theta_d'][con] - side * v.alpha) \
        + c * (tr['omega_m'][con] / v.i - tr['omega_l'][con])
    assert np.allclose(tr['t_s'][con], expect, rtol=1e-9, atol=1e-6)
    assert np.allclose(tr['t_s'][con], hand_shaft_torque(v, x[:, con], c=c), rtol=1e-9, atol=1e-6)
    if model == 'deadzone':
        # spring only: the contact torque keeps the sign of the twist beyond alpha
        assert np.all(side * tr['t_s'][con] >= -1e-6)


# ----------------------------------------------------------------- event location
def test_event_location_precision(ref_vehicle):
    v = ref_vehicle
    prof = tip_in(t0=0.5, duration=1.0)
    out = []
    for step in (1e-3, 1e-4):
        driver = OpenLoopTorque(v, RoadParams(), prof)
        rec = simulate(v, lambda t, s: driver(t), 1.0, plant_config=PlantConfig(step=step))
        out.append(dict((k, t) for t, k in rec.events))
    coarse, fine = out
    assert set(coarse) == {'release', 'contact+'} == set(fine)
    for kind in ('release', 'contact+'):
        ms = coarse[kind] * 1000
        assert abs(ms - round(ms)) > 1e-6, f'{kind} at {coarse[kind]} lies on the 1 ms grid'
        assert abs(coarse[kind] - fine[kind]) < 1e-6


def test_simulator_period_and_steps(ref_vehicle):
    sim = Simulator(ref_vehicle)
    assert sim.steps_per_period == 10
    with pytest.raises(ValueError, match='multiple'):
        Simulator(ref_vehicle, plant_config=PlantConfig(step=0.003))
