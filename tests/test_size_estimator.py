"""Backlash size estimator: switched Kalman filter on the sensor offsets (Paper V, section 3).

State x = [theta_m omega_m theta_l omega_l T_l T_m theta_o+ theta_o-] (eqs. 22-25),
y = [theta_m, theta_l,meas] with theta_l,meas = theta_l - theta_o(side) (eqs. 18-19, 28-29),
gains K+, K-, K0 (eqs. 30-32), alpha_hat = (theta_o+ - theta_o-)/2 (eq. 21).
Reference car (SPEC section 1): J_m 0.3, J_l 140, k 1e4, c 120, i 12, alpha 0.029,
tau 0.1, L_e 0.01.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm, solve_discrete_are

from backlash_estimator.chain import EstimatorChain
from backlash_estimator.dataset_io import load_dataset
from backlash_estimator.params import load_estimator_config
from backlash_estimator.replay import default_params_path
from backlash_estimator.size_estimator import MODES, SizeEstimator, SizeParams
from backlash_estimator.state_estimator import StateParams
from powertrain_sim import generate
from backlash_common.design import backlash_free_matrices
from backlash_common.road import RoadParams
from powertrain_sim.scenarios import DriverProfile, OpenLoopTorque
from powertrain_sim.simulate import simulate


# ----------------------------------------------------------------- helpers
def feed(est, rec, sensor_offset=0.0, t_end=None, every=10, record=None):
    """Run ``est`` over a simulation record with perfect angle measurements.

    The plant records its truth at 1 kHz; the filter runs at 100 Hz (every 10th
    sample). The ECS requests are pushed as they become available (as the chain
    does: a DelayLine keeps about a second of history only). The wheel sensor
    measures theta_l - sensor_offset.
    """
    tr, ecs = rec.truth, rec.ecs
    iu = 0
    for j in range(every - 1, len(tr['t']), every):
        t = float(tr['t'][j])
        if t_end is not None and t > t_end:
            break
        while iu < len(ecs['t']) and ecs['t'][iu] <= t + 1e-12:
            est.push_request(float(ecs['t'][iu]), float(ecs['torque_request'][iu]))
            iu += 1
        rate_before = est._twist_rate() if est.x is not None else math.nan
        est.step(t, float(tr['theta_m'][j]), float(tr['theta_l'][j]) - sensor_offset,
                 float(tr['omega_m'][j]), float(tr['omega_l'][j]))
        if record is not None:
            record.append((t, est.mode, est.theta_o_pos, est.theta_o_neg, rate_before,
                           est.side, est.traverses))


def open_loop(vehicle, times, accels, v0, seconds):
    profile = DriverProfile('test', tuple(times), tuple(accels), v0, seconds)
    driver = OpenLoopTorque(vehicle, RoadParams(), profile)
    return simulate(vehicle, lambda t, s: driver(t), seconds, v0=v0, a0=accels[0])


# ----------------------------------------------------------------- matrices (eqs. 24-32)
def test_gain_structure_eqs_30_32(ref_vehicle):
    est = SizeEstimator(ref_vehicle)
    kp, kn, k0 = est.K_pos, est.K_neg, est.K_zero
    assert kp.shape == kn.shape == k0.shape == (8, 2)
    # eq. 30: K+ updates theta_o+ (row 6) and never theta_o- (row 7)
    assert np.all(kp[7] == 0.0)
    assert np.all(np.abs(kp[6]) > 0)
    # eq. 31: K- is K+ with the offset row moved from index 6 to 7
    np.testing.assert_array_equal(kn[:6], kp[:6])
    np.testing.assert_array_equal(kn[7], kp[6])
    np.testing.assert_array_equal(kn[6], [0.0, 0.0])
    # eq. 32: K0 has no offset rows at all
    np.testing.assert_array_equal(k0[:6], kp[:6])
    np.testing.assert_array_equal(k0[6:], np.zeros((2, 2)))


def test_output_matrices_eqs_28_29(ref_vehicle):
    est = SizeEstimator(ref_vehicle)
    np.testing.assert_array_equal(est.C_pos, [[1, 0, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, -1, 0]])
    np.testing.assert_array_equal(est.C_neg, [[1, 0, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0, -1]])


def test_transition_matrix_is_exact_discretisation(ref_vehicle):
    """F = expm(A* dt), A* = A of eq. 15 with two zero rows/cols for the offsets (eq. 24)."""
    v = ref_vehicle
    est = SizeEstimator(v, SizeParams(rate=100.0))
    a6, b6, _ = backlash_free_matrices(v)
    a8 = np.zeros((8, 8))
    a8[:6, :6] = a6
    dt = 1.0 / 100.0
    assert est.dt == dt
    np.testing.assert_allclose(est.F, expm(a8 * dt), rtol=0, atol=1e-12)
    # the offsets are random walks: their rows/cols of F are the identity exactly
    np.testing.assert_array_equal(est.F[6:, :], np.eye(8)[6:, :])
    # ZOH input: B = int_0^dt expm(A s) ds b, from the augmented exponential
    big = np.zeros((9, 9))
    big[:8, :8] = a8
    big[:6, 8] = b6[:, 0]
    np.testing.assert_allclose(est.B, expm(big * dt)[:8, 8], rtol=0, atol=1e-14)
    # engine lag by hand: F[5,5] = exp(-dt/tau) = exp(-0.1) = 0.904837418
    assert est.F[5, 5] == pytest.approx(0.904837418, abs=1e-9)


def test_k_pos_is_stationary_gain_of_reduced_model(ref_vehicle):
    """K+ rows 0-6: the stationary gain of (F, C+) without the 8th state, K = P C'(C P C' + R)^-1."""
    est = SizeEstimator(ref_vehicle)
    f, c, q, r = est.F[:7, :7], est.C_pos[:, :7], est.Q[:7, :7], est.R
    p = solve_discrete_are(f.T, c.T, q, r)
    k = p @ c.T @ np.linalg.inv(c @ p @ c.T + r)
    np.testing.assert_allclose(est.K_pos[:7], k, rtol=1e-6, atol=1e-12)


# ----------------------------------------------------------------- steady contact
@pytest.fixture(scope='module', params=[(0.5, 5.0), (-0.5, 8.0)], ids=['positive', 'negative'])
def steady_run(request, ref_vehicle):
    """8 s at a constant acceleration request (no traverse), perfect angles, sensor offset 0.3 rad."""
    a0, v0 = request.param
    rec = open_loop(ref_vehicle, [0.0], [a0], v0, 8.0)
    est = SizeEstimator(ref_vehicle)
    hist = []
    feed(est, rec, sensor_offset=0.3, record=hist)
    return a0, rec, est, hist


def test_steady_contact_no_plant_event(steady_run):
    _, rec, _, _ = steady_run
    assert rec.events == []  # the contact is held throughout: the test is about one side


def test_steady_contact_offset_converges(steady_run, ref_vehicle):
    """theta_o(side) -> side*alpha + sensor offset.

    The backlash-free model's wheel angle is the one the shaft twist sees,
    theta_l + theta_b (T_s = k (theta_m/i - theta_l - theta_b) + c omega_d);
    the sensor reads theta_l - 0.3, so y = (theta_l + side*alpha) - theta_o with
    theta_o = side*alpha + 0.3. Tolerance 1e-4 rad (0.35 % of alpha, 1 Nm of
    shaft torque at k = 1e4): the road load grows with speed (aero) and the
    random-walk T_l of the model follows that ramp with a lag of about 1 Nm
    (measured residual about 4e-5 rad after 8 s). The initial error, from the
    start-up guess T_s = i u (engine inertia neglected), is 6.5e-3 rad.
    """
    a0, _, est, hist = steady_run
    side = 1 if a0 > 0 else -1
    target = side * ref_vehicle.alpha + 0.3
    col = 2 if side > 0 else 3
    err0 = hist[0][col] - target
    err = (est.theta_o_pos if side > 0 else est.theta_o_neg) - target
    assert abs(err0) > 3e-3  # it had something to converge from
    assert abs(err) < 1e-4
    # and it is estimating that side at the end
    assert est.mode == ('est+' if side > 0 else 'est-')


def test_steady_contact_other_offset_untouched(steady_run):
    """K+ has a zero theta_o- row and K- a zero theta_o+ row (eqs. 30-31); K0 both (eq. 32).

    The offsets are random walks (identity rows of F), so the other side's
    offset must stay bit-for-bit equal to its initial value; the own side's
    offset is frozen until estimation starts (K0 in wait).
    """
    a0, _, _, hist = steady_run
    side = 1 if a0 > 0 else -1
    own, other = (2, 3) if side > 0 else (3, 2)
    first = hist[0][other]
    assert all(h[other] == first for h in hist)
    first_est = next(k for k, h in enumerate(hist) if h[1].startswith('est'))
    assert first_est > 0, 'the estimator starts in wait'
    assert all(h[own] == hist[0][own] for h in hist[:first_est])
    # the own side really moved once estimating
    assert any(h[own] != hist[0][own] for h in hist)


# ----------------------------------------------------------------- mode logic
def _estimator_at_rest(vehicle, **kw):
    """Size estimator with a state vector written by hand (mode logic only)."""
    p = SizeParams(rate=128.0, min_wait=0.25, settle_time=0.125, settle_rate=0.15, u_margin=8.0, **kw)
    est = SizeEstimator(vehicle, p)
    est.x = np.zeros(8)
    est.side = -1
    est.mode = 'wait-'
    return est


def test_mode_logic_wait_then_estimate(ref_vehicle):
    """Times on a 1/128 s grid (exact in binary) with min_wait 0.25 s and settle_time 0.125 s.

    Sign change at t = 1: wait+; settled (rate 0) from the first instant with
    t - 1 >= 0.25, i.e. t = 1.25; estimation from t = 1.25 + 0.125 = 1.375.
    """
    est = _estimator_at_rest(ref_vehicle)
    dt = 1.0 / 128
    est._switch_modes(1.0, 30.0)          # the delayed request turns positive
    assert est.mode == 'wait+' and est.side == 1 and est.t_sign_change == 1.0
    t = 1.0
    modes = {}
    while t < 1.6:
        t += dt
        est._switch_modes(t, 30.0)
        modes[t] = est.mode
    assert all(m == 'wait+' for tt, m in modes.items() if tt < 1.375)
    assert modes[1.375] == 'est+'
    assert est.settled_since == 1.25
    # first estimation phase: no traverse yet (nothing estimated before)
    assert est.traverses == 0


def test_mode_logic_twist_rate_must_settle(ref_vehicle):
    """A twist rate above settle_rate restarts the settle timer; estimation waits for it."""
    est = _estimator_at_rest(ref_vehicle)
    v = ref_vehicle
    dt = 1.0 / 128
    est._switch_modes(1.0, 30.0)
    t = 1.0
    entered = None
    while t < 2.0:
        t += dt
        # twist rate omega_m/i - omega_l = 0.2 rad/s (> 0.15) until t = 1.5, then 0.1
        est.x[1] = v.i * (0.2 if t < 1.5 else 0.1)
        est._switch_modes(t, 30.0)
        if est.mode == 'est+' and entered is None:
            entered = t
    assert entered == 1.5 + 0.125


def test_mode_logic_torque_margin_and_pause(ref_vehicle):
    """|u - u_zero| < u_margin keeps waiting; moving towards the gap pauses estimation."""
    v = ref_vehicle
    dt = 1.0 / 128
    est = _estimator_at_rest(v)
    est._switch_modes(1.0, 5.0)            # positive but below the 8 Nm margin
    t = 1.0
    while t < 2.0:
        t += dt
        est._switch_modes(t, 5.0)
    assert est.mode == 'wait+'
    t += dt
    est._switch_modes(t, 20.0)             # margin now; t - t_sign >= 0.25 already
    assert est.settled_since == t and est.mode == 'wait+'
    for _ in range(16):                    # settle_time = 0.125 s = 16 steps
        t += dt
        est._switch_modes(t, 20.0)
    assert est.mode == 'est+'
    # the twist starts to move towards the gap (negative rate on the positive side)
    est.x[1] = v.i * -0.2
    t += dt
    est._switch_modes(t, 20.0)
    assert est.mode == 'wait+'
    est.x[1] = 0.0
    t += dt
    est._switch_modes(t, 20.0)             # settled again from here
    t_settled = t
    for _ in range(15):
        t += dt
        est._switch_modes(t, 20.0)
    assert est.mode == 'wait+'
    t += dt
    est._switch_modes(t, 20.0)
    assert est.mode == 'est+' and t - t_settled == 0.125
    # losing the torque margin pauses too
    t += dt
    est._switch_modes(t, 7.0)
    assert est.mode == 'wait+' and est.side == 1
    assert est.traverses == 0              # a pause on the same side is no traverse


def test_mode_logic_counts_traverses(ref_vehicle):
    est = _estimator_at_rest(ref_vehicle)
    dt = 1.0 / 128
    t = 0.0
    seq = []
    for u in (-30.0, 30.0, -30.0, 30.0):
        for _ in range(128):                # 1 s per side: enough to settle and estimate
            t += dt
            est._switch_modes(t, u)
        seq.append((est.mode, est.traverses))
    # the first estimation (est-) counts nothing; every later change of side one traverse
    assert seq == [('est-', 0), ('est+', 1), ('est-', 2), ('est+', 3)]


def test_sign_change_of_the_delayed_request(ref_vehicle):
    """The switching acts on u(t - L_e): a request at t = 1 is seen at t = 1 + L_e."""
    v = ref_vehicle.replace(L_e=1.0 / 128)
    est = SizeEstimator(v, SizeParams(rate=128.0))
    est.push_request(0.0, -30.0)
    dt = 1.0 / 128
    t = 0.5
    est.step(t, 0.0, 0.0)
    assert est.mode == 'wait-'
    while t < 1.0:
        t += dt
        est.push_request(t, 30.0 if t >= 1.0 else -30.0)
        est.step(t, 0.0, 0.0)
        assert est.mode in ('wait-', 'est-')
    t += dt
    est.step(t, 0.0, 0.0)                  # t - L_e = 1.0: the positive request
    assert est.mode == 'wait+' and est.t_sign_change == t


@pytest.fixture(scope='module')
def tip_sequence(ref_vehicle):
    """Open loop: engine braking, tip-in at 2 s, tip-out at 5 s, tip-in at 8 s; perfect angles."""
    rec = open_loop(ref_vehicle, [0.0, 2.0, 5.0, 8.0], [-0.5, 1.0, -0.5, 1.0], 6.0, 11.0)
    est = SizeEstimator(ref_vehicle)
    hist = []
    feed(est, rec, record=hist)
    return rec, est, hist


def test_modes_on_simulated_traverses(tip_sequence, ref_vehicle):
    rec, est, hist = tip_sequence
    p = est.params
    v = ref_vehicle
    ecs_t, ecs_u = rec.ecs['t'], rec.ecs['torque_request']
    # sign changes of the request (SPEC: the ECS sample holds the control from its stamp on)
    sign = np.where(ecs_u - p.u_zero >= 0, 1, -1)
    changes = [(float(ecs_t[k]), int(sign[k])) for k in range(1, len(sign)) if sign[k] != sign[k - 1]]
    assert [s for _, s in changes] == [1, -1, 1]
    times = np.array([h[0] for h in hist])
    for tc, s in changes:
        # first filter step that sees the new sign of u(t - L_e)
        k = int(np.flatnonzero(times - v.L_e >= tc - 1e-9)[0])
        assert hist[k][1] == ('wait+' if s > 0 else 'wait-')
        assert hist[k - 1][5] == -s
    # every start of estimation: >= min_wait after the sign change, and the twist
    # rate (the prior the logic sees) below settle_rate for the settle_time before
    starts = [k for k in range(1, len(hist)) if hist[k][1].startswith('est')
              and hist[k - 1][1].startswith('wait')]
    assert len(starts) >= 4
    for k in starts:
        t = hist[k][0]
        last_change = max([tc + v.L_e for tc, _ in changes if tc + v.L_e <= t + 1e-9] or [-math.inf])
        assert t - last_change >= p.min_wait + p.settle_time - 1e-9
        window = [h for h in hist if t - p.settle_time - 1e-9 <= h[0] <= t]
        # (the very first step's rate is that of the initialised state, not recorded: nan)
        assert all(abs(h[4]) < p.settle_rate for h in window if not math.isnan(h[4]))
    # each side change of the estimated contact is one traverse: 3 of them
    assert est.traverses == 3
    est_sides = []
    for h in hist:
        if h[1].startswith('est') and (not est_sides or est_sides[-1] != h[1]):
            est_sides.append(h[1])
    assert est_sides == ['est-', 'est+', 'est-', 'est+']
    assert hist[-1][1] == 'est+'


def test_alpha_hat_is_half_offset_difference(ref_vehicle):
    est = SizeEstimator(ref_vehicle)
    assert est.alpha_hat == ref_vehicle.alpha  # before the first step: the initial guess
    est.x = np.zeros(8)
    est.x[6], est.x[7] = 0.31, 0.25
    assert est.alpha_hat == pytest.approx(0.03, abs=1e-15)          # (0.31 - 0.25)/2
    assert est.theta_o_centre == pytest.approx(0.28, abs=1e-15)
    est.x[6], est.x[7] = 0.25, 0.31
    assert est.alpha_hat == 0.0                                      # clamped at alpha_min = 0


def test_initialise_puts_offsets_alpha_apart(ref_vehicle):
    """Start: theta_o(side) from the twist, the other side 2*alpha(guess) away, so alpha_hat = guess."""
    v = ref_vehicle.replace(alpha=0.0145)
    est = SizeEstimator(v)
    est.push_request(0.0, 20.0)
    est.step(0.02, 100.0, 8.0)
    assert est.mode == 'wait+'
    # theta_o+ = theta_m/i - theta_l - i u / k = 100/12 - 8 - 240/1e4
    assert est.theta_o_pos == pytest.approx(100 / 12 - 8 - 0.024, abs=1e-12)
    assert est.alpha_hat == pytest.approx(0.0145, abs=1e-12)


def test_alpha_low_pass_one_step(ref_vehicle):
    """alpha_f += (1 - exp(-dt/T)) (alpha_hat - alpha_f); dt = 0.01, T = 2: gain 0.0049875208."""
    est = SizeEstimator(ref_vehicle, SizeParams(rate=100.0, alpha_filter_tau=2.0))
    est.push_request(0.0, 20.0)
    est.step(0.01, 10.0, 0.8)               # initialises; wait+ (settle timer just started)
    af0 = est.alpha_filtered
    assert af0 == pytest.approx(0.029, abs=1e-15)   # initial guess, alpha_hat unchanged so far
    est.x[6] = est.x[7] + 2 * 0.040                # alpha_hat = 0.040
    est.step(0.02, 10.0, 0.8)
    assert est.mode == 'wait+'                      # K0: the offsets did not move
    assert est.alpha_hat == pytest.approx(0.040, abs=1e-12)
    gain = 1.0 - math.exp(-0.005)
    assert gain == pytest.approx(0.0049875208, abs=1e-10)
    # 0.029 + 0.0049875208 * 0.011 = 0.0290548627
    assert est.alpha_filtered == pytest.approx(0.0290548627, abs=1e-10)
    assert est.alpha_filtered == pytest.approx(af0 + gain * (0.040 - af0), abs=1e-15)


# ----------------------------------------------------------------- convergence (chain)
def _generate(tmp_path_factory, name, *extra):
    out = tmp_path_factory.mktemp(name) / 'drive'
    assert generate.main([str(out), '--seconds', '30', '--tooth-error', '0.0015', '--quiet',
                          *extra]) == 0
    return out


def _run_chain(folder):
    ds = load_dataset(folder)
    sec = load_estimator_config(default_params_path())
    chain = EstimatorChain(ds.vehicle, SizeParams.from_mapping(sec.get('size'), 'size'),
                           StateParams.from_mapping(sec.get('state'), 'state'), sec.get('prefilter'))
    res = chain.run(ds.engine_t, ds.wheel_t, ds.ecs['t'], ds.ecs['torque_request'])
    return ds, res


@pytest.fixture(scope='module')
def converged_reference(tmp_path_factory):
    folder = _generate(tmp_path_factory, 'ref', '--seed', '1', '--guess-alpha', '0.0145')
    return _run_chain(folder)


def test_chain_converges_reference_alpha(converged_reference):
    """30 s estimation drive, wheel tooth error 1.5 mrad, initial guess alpha/2 = 0.0145 rad."""
    ds, res = converged_reference
    alpha = float(ds.truth['alpha'][0])
    assert alpha == 0.029 and ds.vehicle.alpha == 0.0145
    a = res.columns['alpha_hat']
    assert abs(a[-1] - alpha) / alpha <= 0.03
    assert res.traverses >= 6
    # it started from the guess and the low-passed output followed
    assert a[0] == pytest.approx(0.0145, rel=0.05)
    assert abs(res.columns['alpha_hat_filtered'][-1] - alpha) / alpha <= 0.05
    assert set(np.unique(res.columns['size_mode']).astype(int)) <= set(range(len(MODES)))


@pytest.mark.parametrize('factor', [0.5, 2.0])
def test_chain_converges_other_sizes(tmp_path_factory, factor):
    """True alpha 0.0145 and 0.058 rad, the estimator's guess the reference 0.029 rad."""
    alpha = 0.029 * factor
    folder = _generate(tmp_path_factory, f'alpha{factor}', '--seed', '2', '--alpha', repr(alpha))
    ds, res = _run_chain(folder)
    assert ds.vehicle.alpha == 0.029
    assert float(ds.truth['alpha'][0]) == pytest.approx(alpha)
    assert abs(res.columns['alpha_hat'][-1] - alpha) / alpha <= 0.05


# ----------------------------------------------------------------- parameters
def test_size_params_defaults_and_valid_mapping():
    p = SizeParams.from_mapping({'rate': 50, 'min_wait': 0.5, 'u_zero': -2})
    assert p.rate == 50.0 and isinstance(p.rate, float)
    assert p.min_wait == 0.5 and p.u_zero == -2.0
    assert p.q_theta_o == SizeParams().q_theta_o
    assert SizeParams.from_mapping(None) == SizeParams()


@pytest.mark.parametrize('key,value,words', [
    ('q_theta_0', 1e-5, 'unknown'),
    ('rate', math.nan, 'finite'),
    ('r_theta_l', math.inf, 'finite'),
    ('rate', 0.0, '[1, 10000]'),
    ('rate', 20000.0, '[1, 10000]'),
    ('q_theta_o', 0.0, '> 0'),
    ('r_theta_m', -1e-8, '> 0'),
    ('u_margin', -1.0, '>= 0'),
    ('min_wait', -0.1, '>= 0'),
    ('settle_rate', 0.0, '> 0'),
    ('alpha_filter_tau', 0.0, '> 0'),
    ('alpha_min', -0.001, '>= 0'),
    ('settle_time', 'long', 'number'),
    ('u_margin', True, 'number'),
])
def test_size_params_refused(key, value, words):
    with pytest.raises(ValueError) as exc:
        SizeParams.from_mapping({key: value}, 'size')
    msg = str(exc.value)
    assert repr(key) in msg and 'size' in msg
    assert words in msg
