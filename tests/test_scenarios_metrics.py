"""Scenarios (SPEC section 6) and driveability metrics (SPEC section 5)."""
from __future__ import annotations

import numpy as np
import pytest

from powertrain_sim.metrics import gap_episodes, jerk, manoeuvre_metrics
from backlash_common.road import RoadLoad, RoadParams
from powertrain_sim.scenarios import (DriverProfile, OpenLoopTorque, check_drivable, estimation_drive,
                                      feedforward_torque, make_profile, tip_in, tip_out)
from powertrain_sim.simulate import simulate


def run_drive(vehicle, profile):
    driver = OpenLoopTorque(vehicle, RoadParams(), profile)
    return simulate(vehicle, lambda t, s: driver(t), profile.duration,
                    v0=profile.v0, a0=profile.accels[0])


@pytest.fixture(scope='module')
def drive0(ref_vehicle):
    prof = estimation_drive(60.0, seed=0)
    return prof, run_drive(ref_vehicle, prof)


# ----------------------------------------------------------------- scenarios
def test_tip_in_and_tip_out_profiles():
    p = tip_in(t0=1.0)
    assert p.duration == 4.0 and p.v0 == 5.0
    assert p.a_ref(0.5) == -0.5 and p.a_ref(1.0) == 1.5 and p.a_ref(3.9) == 1.5
    # v = 5 - 0.5 * 1 + 1.5 * 1 = 6.0 m/s at 2 s
    assert p.v_plan(2.0) == pytest.approx(6.0, abs=1e-12)
    (m,) = p.manoeuvres
    assert (m.t0, m.kind, m.a_before, m.a_after, m.t_end) == (1.0, 'tip_in', -0.5, 1.5, 4.0)
    q = tip_out(t0=0.5, duration=2.0)
    (m,) = q.manoeuvres
    assert (m.kind, m.a_before, m.a_after) == ('tip_out', 1.5, -0.5)
    assert make_profile('tip_in', 2.0, t0=0.3).times == (0.0, 0.3)
    with pytest.raises(ValueError, match='unknown scenario'):
        make_profile('parking')
    with pytest.raises(ValueError):
        DriverProfile('x', (0.0, 1.0, 1.0), (0.0, 1.0, 2.0), 5.0, 3.0)


def test_feedforward_torque_hand_value(ref_vehicle):
    """T_m = J_m i a/r + (J_l a/r + T_l)/i at a = 1.5, v = 5:
    16.364 + (636.36 + 44.836)/12 = 16.364 + 56.767 = 73.13 Nm."""
    road = RoadLoad(RoadParams(), ref_vehicle.r_wheel, ref_vehicle.J_l)
    assert feedforward_torque(ref_vehicle, road, 1.5, 5.0) == pytest.approx(73.13, abs=0.01)
    # without road load: (a/r) J_eq / i = 1.5/0.33 * 183.2/12 = 69.394 Nm
    road0 = RoadLoad(RoadParams(c_rr=0, cd_a=0), ref_vehicle.r_wheel, ref_vehicle.J_l)
    assert feedforward_torque(ref_vehicle, road0, 1.5, 5.0) == pytest.approx(69.394, abs=1e-3)


def test_open_loop_rate_limit(ref_vehicle):
    prof = tip_in(t0=0.5, duration=2.0)
    drv = OpenLoopTorque(ref_vehicle, RoadParams(), prof, rate_limit=100.0)
    u = [drv(k * 0.01) for k in range(100)]
    u_before = u[49]
    # 100 Nm/s, called every 10 ms: +1 Nm per call after the step
    assert u[50] == pytest.approx(u_before + 1.0, abs=1e-9)
    assert u[60] == pytest.approx(u_before + 11.0, abs=1e-9)
    with pytest.raises(ValueError):
        OpenLoopTorque(ref_vehicle, RoadParams(), prof, rate_limit=0.0)


def test_estimation_drive_profile():
    p = estimation_drive(60.0, seed=0)
    assert p.duration == 60.0 and p.v0 == 5.0
    signs = np.sign(p.accels)
    changes = int(np.sum(signs[1:] != signs[:-1]))
    assert changes >= 10 and len(p.manoeuvres) == changes
    kinds = [m.kind for m in p.manoeuvres]
    assert kinds[0] == 'tip_in' and all(a != b for a, b in zip(kinds, kinds[1:]))
    assert np.all(np.diff(p.times) > 0) and p.times[-1] < 60.0
    # same seed, same profile; another seed, another one
    assert estimation_drive(60.0, seed=0) == p
    q = estimation_drive(60.0, seed=1)
    assert q.times != p.times and q.accels != p.accels
    with pytest.raises(ValueError):
        estimation_drive(60.0, v0=2.0)


def test_estimation_drive_true_speed_and_traverses(ref_vehicle, drive0):
    prof, rec = drive0
    speed = rec.truth['omega_l'] * ref_vehicle.r_wheel
    assert rec.truth['t'][-1] == pytest.approx(60.0, abs=1e-9)
    assert speed.min() >= 3.0 and speed.max() <= 10.0
    # every change of sign of the request traverses the gap: after each manoeuvre the
    # first events are a release and a contact on the new side, before the next manoeuvre
    # (open loop the contact may bounce afterwards: more events, same side)
    assert len(prof.manoeuvres) >= 10
    for m in prof.manoeuvres:
        after = [(t, k) for t, k in rec.events if m.t0 < t < m.t_end]
        assert len(after) >= 2, m
        assert after[0][1] == 'release'
        side = 'contact+' if m.kind == 'tip_in' else 'contact-'
        assert after[1][1] == side
        assert {k for _, k in after} <= {'release', side}


@pytest.mark.parametrize('seed', [408, 1292, 2492])
def test_estimation_drive_planned_speed_stays_within_limits(seed):
    """SPEC 6: speed kept between 3 and 10 m/s; scenarios.estimation_drive promises a
    planned speed within [v_min + 1, v_max - 1] = [4, 9] m/s for that. The planned speed
    is the integral of a_ref over the segments."""
    p = estimation_drive(60.0, seed=seed)
    ends = list(p.times[1:]) + [p.duration]
    v = [p.v_plan(t) for t in ends]
    assert min(v) >= 3.0 and max(v) <= 10.0, f'planned speed reaches {max(v):.3f} m/s'
    assert min(v) >= 4.0 - 1e-9 and max(v) <= 9.0 + 1e-9, f'planned speed {max(v):.3f} m/s'


@pytest.mark.parametrize('seed', [0, 1, 2, 3, 408])
def test_every_request_of_the_estimation_drive_is_on_the_pedal_map(seed):
    """The closed loop drives the estimation drive through the pedal: a request
    beyond the map's released-pedal acceleration would be clamped (measured: the
    drive's -0.9 m/s^2 became -0.5 with the earlier map, and its tip-outs never
    reached their a_ref)."""
    from backlash_common.pedal import PedalMap
    pm = PedalMap()
    p = estimation_drive(60.0, seed=seed)
    for a in p.accels:
        assert pm.a_released <= a <= pm.a_full
        assert pm.accel(pm.pedal(a)) == pytest.approx(a)


def test_estimation_drive_true_speed_seed_1292(ref_vehicle):
    # Same requirement as above on the simulated truth, for a seed where the plan ratchets
    # upwards (each braking segment ends above v_max - 1 - 0.8 a and the next tip-in is
    # forced to last at least 0.8 s).
    prof = estimation_drive(60.0, seed=1292)
    rec = run_drive(ref_vehicle, prof)
    speed = rec.truth['omega_l'] * ref_vehicle.r_wheel
    assert speed.min() >= 3.0
    assert speed.max() <= 10.0, f'true speed reaches {speed.max():.3f} m/s'


# ----------------------------------------------------------------- metrics, synthetic
ALPHA = 0.029


def synthetic_tip_in(sign=1.0):
    """1 kHz truth of a made-up tip-in at t0 = 0.5 s (a_ref = 1.5):

    theta_b leaves -alpha at 0.6005 s, moves linearly to +alpha at 0.7005 s (relative
    speed 2 alpha/0.1 = 0.58 rad/s); accel -0.5 until 0.7 s, ramps at 8 m/s^3 to 2.0 at
    1.0125 s, decays at -0.8 m/s^3 to 1.5 at 1.6375 s, then stays.
    """
    t = np.arange(2501) / 1000.0
    tb = np.clip(-ALPHA + 2 * ALPHA * (t - 0.6005) / 0.1, -ALPHA, ALPHA)
    w_rel = np.where((t > 0.6005) & (t < 0.7005), 2 * ALPHA / 0.1, 0.0)
    acc = np.where(t <= 0.7, -0.5, -0.5 + 8 * (t - 0.7))
    acc = np.where(t >= 1.0125, 2.0 - 0.8 * (t - 1.0125), acc)
    acc = np.where(t >= 1.6375, 1.5, acc)
    w_l = np.full_like(t, 15.0)
    return {'t': t, 'theta_b': sign * tb, 'accel': sign * acc, 'omega_l': w_l,
            'omega_m': 12.0 * (w_l + sign * w_rel), 'alpha': np.full_like(t, ALPHA)}


# ---- a drive a car can drive: the engine's speed range (the plant has no clutch, stall or rev limiter)
# reference car: rpm = v / r_wheel * i * 60 / (2 pi); 7000 rpm <-> 20.159 m/s, 300 rpm <-> 0.864 m/s
def test_tip_in_refused_past_the_engine_speed_limit(ref_vehicle):
    """v_plan = 5 - 0.5 t up to t0 = 1 s, then 4.5 + 1.5 (t - 1): 20.159 m/s at t = 11.44 s."""
    check_drivable(tip_in(t0=1.0, duration=11.4), ref_vehicle)
    with pytest.raises(ValueError) as exc:
        check_drivable(tip_in(t0=1.0, duration=11.5), ref_vehicle)
    text = str(exc.value)
    assert 'tip_in for 11.5 s' in text and 'exceeds 20.2 m/s at 11.4 s' in text and 'at most 11.4 s' in text
    assert '300-7000 rpm' in text and 'estimation_drive' in text


def test_tip_out_refused_before_it_stops_the_car(ref_vehicle):
    """v_plan = 5 + 1.5 t up to 1 s, then 6.5 - 0.5 (t - 1): 0.864 m/s at t = 12.27 s (then backwards)."""
    check_drivable(tip_out(t0=1.0, duration=12.2), ref_vehicle)
    with pytest.raises(ValueError, match=r'falls below 0\.9 m/s at 12\.3 s.*at most 12\.2 s'):
        check_drivable(tip_out(t0=1.0, duration=13.0), ref_vehicle)
    with pytest.raises(ValueError, match='starts at 0.5 m/s'):
        check_drivable(DriverProfile('slow', (0.0,), (0.0,), 0.5, 1.0), ref_vehicle)
    # a segment after the end of the profile is not driven
    check_drivable(DriverProfile('short', (0.0, 2.0), (0.0, 100.0), 5.0, 1.9), ref_vehicle)


@pytest.mark.parametrize('seed', [0, 1, 2, 3, 4])
def test_long_estimation_drives_are_drivable(ref_vehicle, seed):
    check_drivable(estimation_drive(3600.0, seed=seed), ref_vehicle)


def test_generate_refuses_an_undrivable_scenario_before_simulating(tmp_path, capsys):
    from powertrain_sim.generate import main
    from backlash_common.cli import run_main
    assert run_main(main, [str(tmp_path / 'd'), '--scenario', 'tip_in', '--seconds', '60', '--quiet']) == 2
    assert 'scenario tip_in for 60 s' in capsys.readouterr().err
    assert not (tmp_path / 'd').exists()


@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_manoeuvre_metrics_synthetic(sign):
    """Hand values (samples every 1 ms):
    t_enter = 0.601 (first sample past -alpha), t_contact = 0.701 (first at +alpha),
    traverse 0.100, time_to_contact 0.201, impact speed 0.58 (sample before contact);
    rise: -0.5 + 8 (t - 0.7) >= 1.35 at t >= 0.93125 -> 0.932 - 0.5 = 0.432;
    settling: 2.0 - 0.8 (t - 1.0125) <= 1.575 for t >= 1.54375 -> 1.544 - 0.5 = 1.044;
    jerk over 10 ms on the ramp = 8 m/s^3 from 0.71 s: contact_jerk = max_jerk = 8.
    The tip-out (sign -1) is the mirror image with the same times."""
    m = manoeuvre_metrics(synthetic_tip_in(sign), t0=0.5, a_ref=sign * 1.5, t_end=2.5,
                          i_gear=12.0)
    assert m['t0'] == 0.5
    assert m['t_enter'] == pytest.approx(0.601, abs=1e-9)
    assert m['t_contact'] == pytest.approx(0.701, abs=1e-9)
    assert m['traverse_time'] == pytest.approx(0.100, abs=1e-9)
    assert m['time_to_contact'] == pytest.approx(0.201, abs=1e-9)
    assert abs(m['impact_speed']) == pytest.approx(0.58, rel=1e-9)
    assert m['rise_time'] == pytest.approx(0.432, abs=1e-9)
    assert m['settling_time'] == pytest.approx(1.044, abs=1e-9)
    assert m['contact_jerk'] == pytest.approx(8.0, rel=1e-9)
    assert m['max_jerk'] == pytest.approx(8.0, rel=1e-9)


def test_manoeuvre_metrics_missing_events():
    tr = synthetic_tip_in()
    tr['accel'] = np.where(tr['t'] > 2.4, 3.0, tr['accel'])  # leaves the band at the end
    m = manoeuvre_metrics(tr, t0=0.5, a_ref=1.5)
    assert m['settling_time'] is None and m['rise_time'] == pytest.approx(0.432, abs=1e-9)
    flat = dict(tr, theta_b=np.full_like(tr['t'], -ALPHA))
    m = manoeuvre_metrics(flat, t0=0.5, a_ref=1.5)
    assert m['t_enter'] is None and m['t_contact'] is None and m['traverse_time'] is None
    with pytest.raises(ValueError):
        manoeuvre_metrics(tr, t0=5.0, a_ref=1.5)


def test_jerk_of_linear_ramp():
    t = np.arange(1000) / 1000.0
    a = 3.0 + 8.0 * t
    for window in (0.01, 0.005):
        j = jerk(t, a, window)
        late = t >= window - 1e-12
        assert np.allclose(j[late], 8.0, rtol=1e-9)
        # before one window has passed a(t - window) is taken as a(0): 8 t / window
        assert np.allclose(j[~late], 8.0 * t[~late] / window, rtol=1e-9)


def test_gap_episodes_synthetic():
    tr = synthetic_tip_in()
    assert gap_episodes(tr['t'], tr['theta_b'], ALPHA) == [
        pytest.approx((0.601, 0.701), abs=1e-12)]


# ----------------------------------------------------------------- metrics, simulated
def test_open_loop_tip_in_metrics(ref_vehicle):
    """Rough physics bounds of the traverse (gap: theta_d'' = T_m/(i J_m) + T_l/J_l):
    - slowest: release at T_m ~ 0 and zero relative speed, T_m ramping at ~74/tau Nm/s:
      theta_d ~ 740/3.6 t^3/6 = 34 t^3 = 2 alpha -> 0.12 s; so < 0.15 s.
    - fastest: the full T_m_max = 200 Nm at once, 0.5 rad/s at release:
      0.5 t + 200/3.6/2 t^2 = 0.058 -> 0.038 s; so > 0.03 s.
    impact speed <= sqrt(2 * (200/3.6 + 0.3) * 0.058) + 0.5 = 3.05 rad/s."""
    v = ref_vehicle
    t0 = 0.5
    prof = tip_in(t0=t0, duration=2.0)
    rec = run_drive(v, prof)
    m = manoeuvre_metrics(rec.truth, t0=t0, a_ref=1.5, i_gear=v.i)
    assert m['t_enter'] > t0 + v.L_e
    assert 0.03 < m['traverse_time'] < 0.15
    assert m['time_to_contact'] == pytest.approx(m['t_contact'] - t0, abs=1e-12)
    assert m['time_to_contact'] > v.L_e + m['traverse_time']
    assert 0 < m['impact_speed'] < 3.05
    # in the gap a = -r T_l/J_l < 0: a_ref cannot be reached before contact
    assert m['rise_time'] > m['time_to_contact']
    assert m['contact_jerk'] > 0 and m['max_jerk'] >= m['contact_jerk']
    ev = dict((k, t) for t, k in rec.events)
    # sampled metrics come at most one 1 ms sample after the located events
    assert 0 <= m['t_enter'] - ev['release'] <= 1e-3 + 1e-9
    assert 0 <= m['t_contact'] - ev['contact+'] <= 1e-3 + 1e-9
