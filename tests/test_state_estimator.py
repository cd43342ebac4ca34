"""Powertrain state and backlash position estimator: switched EKF (Paper IV, section 4).

x = [theta_m omega_m theta_l omega_l T_l T_m theta_b] (eq. 26), y = [theta_m theta_l]
(eq. 27), two linear modes A_co / A_bl (eqs. 32-33), switching on
a x = k/(c i) theta_m + omega_m/i - k/c theta_l - omega_l - k/c theta_b (eq. 30).
Reference car (SPEC section 1): J_m 0.3, J_l 140, k 1e4, c 120, i 12, alpha 0.029,
tau 0.1, L_e 0.01, b_m = b_l = 0.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from backlash_estimator.state_estimator import BACKLASH, CONTACT, StateEstimator, StateParams
from backlash_common.design import switched_matrices
from backlash_common.road import RoadParams
from powertrain_sim.scenarios import DriverProfile, OpenLoopTorque, tip_in
from powertrain_sim.simulate import simulate


def run_truth(est, rec, alpha_schedule=None):
    """Feed the true angles (1 kHz) to the estimator; requests pushed as they come.

    The plant's theta_l is in the contact frame (theta_d = theta_m/i - theta_l,
    theta_b = +-alpha in contact), so it goes in unchanged. Returns per-step
    arrays of theta_b, mode and the alpha in force.
    """
    tr, ecs = rec.truth, rec.ecs
    iu = 0
    tb, mode, alpha = [], [], []
    for j, t in enumerate(tr['t']):
        t = float(t)
        while iu < len(ecs['t']) and ecs['t'][iu] <= t + 1e-12:
            est.push_request(float(ecs['t'][iu]), float(ecs['torque_request'][iu]))
            iu += 1
        if alpha_schedule is not None and j % 10 == 0:
            est.set_alpha(alpha_schedule(t))
        est.step(t, float(tr['theta_m'][j]), float(tr['theta_l'][j]),
                 float(tr['omega_m'][j]), float(tr['omega_l'][j]))
        tb.append(est.theta_b)
        mode.append(est.mode_at_t)
        alpha.append(est.alpha)
    return np.array(tb), np.array(mode), np.array(alpha)


# ----------------------------------------------------------------- matrices
def test_contact_matrix_eq_32(ref_vehicle):
    """Hand values: k/(Jm i^2) = 1e4/43.2 = 231.4815, k/(Jm i) = 1e4/3.6 = 2777.778,
    c/(Jm i^2) = 120/43.2 = 2.777778, c/(Jm i) = 33.33333, 1/Jm = 3.333333,
    k/(Jl i) = 1e4/1680 = 5.952381, c/(Jl i) = 0.07142857, k/Jl = 71.42857,
    c/Jl = 0.8571429, 1/Jl = 0.007142857, 1/tau = 10.
    """
    a_co, a_bl, b, c = switched_matrices(ref_vehicle)
    assert a_co.shape == a_bl.shape == (7, 7)
    np.testing.assert_array_equal(a_co[0], [0, 1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(a_co[1], [-231.4815, -2.777778, 2777.778, 33.33333, 0, 3.333333, 2777.778],
                               rtol=1e-6)
    np.testing.assert_array_equal(a_co[2], [0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(a_co[3], [5.952381, 0.07142857, -71.42857, -0.8571429, -0.007142857, 0,
                                         -71.42857], rtol=1e-6)
    np.testing.assert_array_equal(a_co[4], np.zeros(7))
    np.testing.assert_array_equal(a_co[5], [0, 0, 0, 0, 0, -10.0, 0])
    np.testing.assert_array_equal(a_co[6], np.zeros(7))   # theta_b held at +-alpha in contact
    np.testing.assert_array_equal(b[:, 0], [0, 0, 0, 0, 0, 10.0, 0])  # eq. 34
    np.testing.assert_array_equal(c, [[1, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0]])  # eq. 35


def test_backlash_matrix_eq_33(ref_vehicle):
    """In the gap no torque reaches the inertias; theta_b follows eq. 30:
    a = [k/(c i), 1/i, -k/c, -1, 0, 0, -k/c] = [6.944444, 0.08333333, -83.33333, -1, 0, 0, -83.33333].
    """
    v = ref_vehicle
    _, a_bl, _, _ = switched_matrices(v)
    np.testing.assert_array_equal(a_bl[0], [0, 1, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(a_bl[1], [0, 0, 0, 0, 0, 3.333333, 0], rtol=1e-6)   # A_bl[1,0] = 0
    assert a_bl[1, 0] == 0.0 and a_bl[1, 6] == 0.0
    np.testing.assert_array_equal(a_bl[2], [0, 0, 0, 1, 0, 0, 0])
    np.testing.assert_allclose(a_bl[3], [0, 0, 0, 0, -0.007142857, 0, 0], rtol=1e-6)
    np.testing.assert_array_equal(a_bl[4], np.zeros(7))
    np.testing.assert_array_equal(a_bl[5], [0, 0, 0, 0, 0, -10.0, 0])
    np.testing.assert_allclose(a_bl[6], [6.944444, 0.08333333, -83.33333, -1, 0, 0, -83.33333], rtol=1e-6)
    np.testing.assert_allclose(a_bl[6], [v.k / (v.c * v.i), 1 / v.i, -v.k / v.c, -1, 0, 0, -v.k / v.c],
                               rtol=1e-15)
    est = StateEstimator(v)
    np.testing.assert_allclose(est.a_row, a_bl[6], rtol=1e-15)


def test_discretised_modes_are_exact(ref_vehicle):
    a_co, a_bl, b, _ = switched_matrices(ref_vehicle)
    est = StateEstimator(ref_vehicle, StateParams(rate=1000.0))
    dt = 1e-3
    assert est.dt == dt
    np.testing.assert_allclose(est.F_co, expm(a_co * dt), rtol=0, atol=1e-12)
    np.testing.assert_allclose(est.F_bl, expm(a_bl * dt), rtol=0, atol=1e-12)
    for a, bd in ((a_co, est.B_co), (a_bl, est.B_bl)):
        big = np.zeros((8, 8))
        big[:7, :7] = a
        big[:7, 7] = b[:, 0]
        np.testing.assert_allclose(bd, expm(big * dt)[:7, 7], rtol=0, atol=1e-14)
    # gap: theta_b relaxes with exp(-k/c dt) = exp(-0.08333) = 0.9200444
    assert est.F_bl[6, 6] == pytest.approx(0.9200444, abs=1e-7)
    # theta_b is not corrected by the angle measurements in either mode
    np.testing.assert_array_equal(est.K_co[6], [0, 0])
    np.testing.assert_array_equal(est.K_bl[6], [0, 0])


# ----------------------------------------------------------------- tip-in against the truth
@pytest.fixture(scope='module')
def tip_in_run(ref_vehicle):
    """Open-loop tip-in at t0 = 1 s (steady engine braking at 5 m/s, then 1.5 m/s^2).

    Perfect measurements (the true angles) and the true alpha: whatever error
    remains is the estimator's.
    """
    prof = tip_in()
    driver = OpenLoopTorque(ref_vehicle, RoadParams(), prof)
    rec = simulate(ref_vehicle, lambda t, s: driver(t), prof.duration, v0=prof.v0, a0=prof.accels[0])
    est = StateEstimator(ref_vehicle)
    tb, mode, _ = run_truth(est, rec)
    return prof, rec, est, tb, mode


def test_tip_in_plant_has_one_traverse(tip_in_run):
    _, rec, _, _, _ = tip_in_run
    assert [k for _, k in rec.events] == ['release', 'contact+']


def test_tip_in_gap_opening_detected(tip_in_run):
    """The estimator leaves contact within a few ms of the true release (plant event)."""
    prof, rec, est, _, _ = tip_in_run
    t_release = next(t for t, k in rec.events if k == 'release')
    assert len(est.releases) == 1                 # no chattering, no start-up transient
    t_est, side = est.releases[0]
    assert side == -1
    assert -1e-3 <= t_est - t_release <= 3e-3


def test_tip_in_contact_instant(tip_in_run):
    """The interpolated contact instant is within 1 ms of the plant's located contact."""
    _, rec, est, _, _ = tip_in_run
    t_contact = next(t for t, k in rec.events if k == 'contact+')
    assert len(est.contacts) == 1
    t_est, side = est.contacts[0]
    assert side == 1
    assert abs(t_est - t_contact) <= 1e-3
    # perfect measurements: the instant is interpolated inside the 1 ms sample, so it is
    # much better than the sample grid (measured 0.07 ms; the next grid point is 0.9 ms late)
    assert abs(t_est - t_contact) <= 2.5e-4
    assert est.mode == CONTACT and est.side == 1


def test_tip_in_modes_follow_truth(tip_in_run):
    """Backlash mode exactly over the gap, give or take the detection samples."""
    _, rec, _, _, mode = tip_in_run
    t = rec.truth['t']
    t_release = next(tt for tt, k in rec.events if k == 'release')
    t_contact = next(tt for tt, k in rec.events if k == 'contact+')
    in_gap = (t > t_release + 3e-3) & (t < t_contact - 1e-3)
    in_contact = (t < t_release - 1e-3) | (t > t_contact + 2e-3)
    assert np.all(mode[in_gap] == BACKLASH)
    assert np.all(mode[in_contact] == CONTACT)


def test_tip_in_theta_b_error(tip_in_run, ref_vehicle):
    """theta_b RMS error over the gap < 2 % of alpha (perfect measurements, true alpha)."""
    _, rec, _, tb, _ = tip_in_run
    t = rec.truth['t']
    t_release = next(tt for tt, k in rec.events if k == 'release')
    t_contact = next(tt for tt, k in rec.events if k == 'contact+')
    gap = (t > t_release) & (t < t_contact)
    assert gap.sum() > 50   # the traverse takes about 76 ms
    rms = math.sqrt(np.mean((tb[gap] - rec.truth['theta_b'][gap]) ** 2))
    assert rms < 0.02 * ref_vehicle.alpha
    # and it really moved across the gap: from -alpha to +alpha
    assert tb[gap][0] < -0.9 * ref_vehicle.alpha and tb[gap][-1] > 0.9 * ref_vehicle.alpha


def test_theta_b_within_gap_fixed_alpha(tip_in_run, ref_vehicle):
    """|theta_b| <= alpha at every step: exactly side*alpha in contact, clamped in the gap."""
    _, _, _, tb, _ = tip_in_run
    a = ref_vehicle.alpha
    assert np.all(np.abs(tb) <= a), f'max |theta_b| - alpha = {np.max(np.abs(tb)) - a:.3e} rad'


def test_theta_b_in_contact_is_exactly_alpha(tip_in_run, ref_vehicle):
    """In contact theta_b is +-alpha (A_co has a zero theta_b row), not a value that drifts."""
    prof, rec, _, tb, mode = tip_in_run
    t = rec.truth['t']
    before = (mode == CONTACT) & (t < prof.times[1])
    after = (mode == CONTACT) & (t > prof.times[1] + 0.5)
    a = ref_vehicle.alpha
    assert np.all(tb[before] == -a), f'drift {np.max(np.abs(tb[before] + a)):.3e} rad'
    assert np.all(tb[after] == a), f'drift {np.max(np.abs(tb[after] - a)):.3e} rad'


@pytest.fixture(scope='module')
def wrong_alpha_run(ref_vehicle):
    """Tip-in, tip-out, tip-in with the estimator's alpha changed every 10 ms (set_alpha)."""
    prof = DriverProfile('seq', (0.0, 1.0, 2.5, 4.0), (-0.5, 1.5, -0.6, 1.0), 6.0, 5.0)
    driver = OpenLoopTorque(ref_vehicle, RoadParams(), prof)
    rec = simulate(ref_vehicle, lambda t, s: driver(t), prof.duration, v0=prof.v0, a0=prof.accels[0])
    est = StateEstimator(ref_vehicle)

    def schedule(t):  # between 0.6 and 1.4 times the true alpha, changing at every call
        return ref_vehicle.alpha * (1.0 + 0.4 * math.sin(2 * math.pi * t * 3.7))

    tb, mode, alpha = run_truth(est, rec, schedule)
    return rec, est, tb, mode, alpha


def test_theta_b_never_leaves_gap_with_changing_alpha(wrong_alpha_run):
    rec, est, tb, mode, alpha = wrong_alpha_run
    assert len(est.contacts) >= 3          # it did traverse (and bounce) with the wrong sizes
    assert np.all(np.abs(tb) <= alpha), f'max excess {np.max(np.abs(tb) - alpha):.3e} rad'
    assert np.any(mode == BACKLASH)


def test_set_alpha_snaps_in_contact(ref_vehicle):
    """Steady negative contact written by hand, then two new sizes.

    u = -20 Nm: T_s = i u = -240 Nm, theta_d = -alpha + T_s/k = -0.053 rad
    (theta_m = 96, theta_l = 8.053); omega_m/i = omega_l = 10 rad/s. The
    engine (T_m - T_s/i = 0) and the wheel (T_s - T_l = 0) are then at rest
    relative to each other: a x = T_s/c < 0, the contact holds.
    """
    v = ref_vehicle
    est = StateEstimator(v)
    est.push_request(0.0, -20.0)
    th_l = 8.0 + v.alpha + 0.024
    est.step(0.02, 96.0, th_l, 120.0, 10.0)
    assert est.mode == CONTACT and est.side == -1
    assert est.theta_b == -v.alpha
    est.set_alpha(0.04)
    est.step(0.021, 96.0 + 0.12, th_l + 0.01)
    assert est.alpha == 0.04
    assert est.mode_at_t == CONTACT and est.theta_b == -0.04
    est.set_alpha(0.01)
    est.step(0.022, 96.0 + 0.24, th_l + 0.02)
    assert est.mode_at_t == CONTACT and est.theta_b == -0.01
    assert est.releases == [] and est.contacts == []
    # non-finite or negative sizes are ignored
    for bad in (math.nan, math.inf, -0.01):
        est.set_alpha(bad)
        assert est.alpha == 0.01


def test_set_alpha_clamps_in_gap(ref_vehicle):
    """In the gap a smaller alpha clamps theta_b to +-alpha (the gap got smaller around it)."""
    est = StateEstimator(ref_vehicle)
    est.push_request(0.0, 20.0)
    est.step(0.0, 0.0, 0.0)
    est.mode = BACKLASH
    est._prior[6] = 0.02
    est.set_alpha(0.015)
    assert est._prior[6] == 0.015
    est._prior[6] = -0.012
    est.set_alpha(0.010)
    assert est._prior[6] == -0.010
    est._prior[6] = 0.004
    est.set_alpha(0.010)
    assert est._prior[6] == 0.004      # inside: unchanged


# ----------------------------------------------------------------- parameters
def test_state_params_defaults_and_valid_mapping():
    p = StateParams.from_mapping({'rate': 500, 'release_hysteresis': 0.01})
    assert p.rate == 500.0 and p.release_hysteresis == 0.01
    assert p.q_t_l == StateParams().q_t_l
    assert StateParams.from_mapping({}) == StateParams()


@pytest.mark.parametrize('key,value,words', [
    ('alpha', 0.03, 'unknown'),
    ('rate', math.nan, 'finite'),
    ('q_t_l', -math.inf, 'finite'),
    ('rate', 5.0, '[10, 20000]'),
    ('rate', 30000.0, '[10, 20000]'),
    ('q_omega_m', -1.0, '>= 0'),
    ('q_t_l', 0.0, '> 0'),
    ('q_t_m', 0.0, '> 0'),
    ('r_theta_m', 0.0, '> 0'),
    ('r_theta_l', -1e-6, '> 0'),
    ('release_hysteresis', -0.1, '>= 0'),
    ('rate', '1 kHz', 'number'),
    ('q_omega_l', None, 'number'),
])
def test_state_params_refused(key, value, words):
    with pytest.raises(ValueError) as exc:
        StateParams.from_mapping({key: value}, 'state')
    msg = str(exc.value)
    assert repr(key) in msg and 'state' in msg
    assert words in msg


def test_state_rate_sets_dt(ref_vehicle):
    est = StateEstimator(ref_vehicle, StateParams(rate=2000.0))
    assert est.dt == 5e-4
    a_co, _, _, _ = switched_matrices(ref_vehicle)
    np.testing.assert_allclose(est.F_co, expm(a_co * 5e-4), rtol=0, atol=1e-12)
