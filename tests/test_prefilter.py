"""Event-based Kalman prefilter and its fixed-rate baseline (thesis Paper IV §3, eqs. 16-22).

Synthetic data: a 48-tooth wheel on the analytic trajectory theta(t) = th0 + w0 t + a t^2/2,
edges floored to a 2 us timer (see tests/test_pulses.py). Simulated data: a tip-in of the
reference car through powertrain_sim.simulate with per-tooth position errors.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from backlash_estimator.prefilter import (DEFAULTS, EventPrefilter, QuantizedAngleKF,
                                          make_prefilter, triple_integrator, van_loan)
from backlash_estimator.pulses import PulseDecoder, quantised_angle
from powertrain_sim.plant import steady_state
from backlash_common.road import RoadLoad, RoadParams

TWO_PI = 2 * math.pi
RES = 2e-6
PITCH48 = TWO_PI / 48


def wheel_edges(th0, w0, acc, seconds, teeth=48, res=RES, jitter=0.0, rng=None):
    """Exact flank instants t (s), floored stamps (s) and tooth angles (rad, from the first).

    ``jitter``: white Gaussian time jitter (s) added before the floor.
    """
    th1 = th0 + w0 * seconds + 0.5 * acc * seconds ** 2
    m = np.arange(math.ceil(th0 * teeth / TWO_PI), math.floor(th1 * teeth / TWO_PI) + 1)
    target = TWO_PI * m / teeth
    if acc == 0:
        t = (target - th0) / w0
    else:
        t = (-w0 + np.sqrt(w0 * w0 + 2 * acc * (target - th0))) / acc
    ok = (t > 0) & (t <= seconds)
    t, target = t[ok], target[ok]
    tj = t + jitter * rng.standard_normal(len(t)) if jitter > 0 else t
    stamps = np.floor(tj / res) * res if res > 0 else tj.copy()
    return t, stamps, target - target[0], target[0]


def run_edges(pf, stamps, angles):
    for s, z in zip(stamps.tolist(), angles.tolist()):
        pf.edge(s, z)


# ----------------------------------------------------------------- discretisation
def test_closed_form_discretisation_equals_van_loan():
    """F(dt) and Q(dt) of eqs. 21-22 over dt: the closed form against Van Loan's matrix
    exponential, and two entries by hand: dt = 0.01 s, q = 2 rad^2/s^5 ->
    Q00 = q dt^5/20 = 1e-11, Q12 = q dt^2/2 = 1e-4."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    for dt, q, qw in [(0.01, 2.0, 0.0), (1.3e-4, 3e5, 0.0), (0.2, 3e2, 0.7)]:
        F, Q = triple_integrator(dt, q, qw)
        F2, Q2 = van_loan(A, np.diag([0.0, qw, q]), dt)
        assert np.allclose(F, F2, rtol=1e-12, atol=1e-15)
        assert np.allclose(Q, Q2, rtol=1e-9, atol=1e-300)
    F, Q = triple_integrator(0.01, 2.0)
    assert F[0, 2] == pytest.approx(5e-5) and Q[0, 0] == pytest.approx(1e-11)
    assert Q[1, 2] == pytest.approx(1e-4) and Q[2, 2] == pytest.approx(0.02)


def test_scalar_edge_update_equals_matrix_equations():
    """edge() in scalar arithmetic against eqs. 18-22 written with matrices:
    x- = F x, P- = F P F^T + Q, K = P- H^T / (H P- H^T + R), x+ = x- + K (z - H x-),
    P+ = P- - K H P-, with R = r + w^2 (res^2/12 + jitter^2), w the mean speed over the
    interval, and the edge at stamp + res/2."""
    rng = np.random.default_rng(3)
    pf = EventPrefilter(PITCH48, q_jerk=300.0, r_angle=1e-6, timer_resolution=RES,
                        jitter_std=1e-6, q_omega=0.3)
    L = rng.standard_normal((3, 3)) * [[0.01], [1.0], [10.0]]
    P0 = L @ L.T + np.diag([1e-6, 1e-2, 1.0])
    pf.initialise(1.0, 0.5, omega=15.0, accel=2.0, P=P0)
    x, P = np.array([0.5, 15.0, 2.0]), P0.copy()
    t, z_prev = 1.0, 0.5
    H = np.array([[1.0, 0.0, 0.0]])
    for k in range(20):
        dt = float(rng.uniform(2e-3, 2e-2))
        stamp = t + dt - RES / 2
        z = z_prev + x[1] * dt + abs(float(rng.normal(0, 1e-3)))
        F, Q = triple_integrator(dt, 300.0, 0.3)
        xm, Pm = F @ x, F @ P @ F.T + Q
        w_mean = (z - z_prev) / dt          # R at the mean speed over the interval
        R = 1e-6 + w_mean ** 2 * (RES ** 2 / 12 + 1e-12)
        z_prev = z
        K = Pm @ H.T / (H @ Pm @ H.T + R)
        x = xm + (K * (z - xm[0])).ravel()
        P = Pm - K @ H @ Pm
        t += dt
        assert pf.edge(stamp, z)
        assert np.allclose(pf.x, x, rtol=1e-10, atol=1e-12)
        assert np.allclose(pf.P, P, rtol=1e-8, atol=1e-18)
        # estimate_at (not stale) is the prediction F x, F P F^T + Q; the filter unchanged
        xe, Pe = pf.estimate_at(t + 1e-3)
        F1, Q1 = triple_integrator(1e-3, 300.0, 0.3)
        assert np.allclose(xe, F1 @ x, rtol=1e-12)
        assert np.allclose(Pe, F1 @ P @ F1.T + Q1, rtol=1e-9)
        assert np.allclose(pf.x, x, rtol=1e-10, atol=1e-12)
    # the filterpy-style predict()/update() pair does the same as edge()
    pf2 = EventPrefilter(PITCH48, q_jerk=300.0, r_angle=1e-6, q_omega=0.3)
    pf2.initialise(0.0, 0.0, omega=15.0, accel=2.0, P=P0)
    pf2.predict(0.01)
    pf2.update(0.16, R=2e-6)
    F, Q = triple_integrator(0.01, 300.0, 0.3)
    xm, Pm = F @ [0.0, 15.0, 2.0], F @ P0 @ F.T + Q
    K = Pm[:, 0] / (Pm[0, 0] + 2e-6)
    assert np.allclose(pf2.x, xm + K * (0.16 - xm[0]), rtol=1e-12)
    assert np.allclose(pf2.P, Pm - np.outer(K, Pm[0]), rtol=1e-9, atol=1e-18)


# ----------------------------------------------------------------- constant acceleration
def _monte_carlo(q, res_correction=True, runs=60, seconds=1.5, seed=0, jitter=0.0):
    """Errors at the last edge (posterior) and 0.4 periods later (prediction) per run, and
    the per-run mean error over the edges after the first 50 with the mean P there.

    ``res_correction=False`` feeds stamp - res/2, i.e. the filter then takes the floored
    stamp itself as the edge instant (its R still knows the timer)."""
    rng = np.random.default_rng(seed)
    e_post, p_post, e_pred, p_pred, e_mean, p_mean = [], [], [], [], [], []
    for _ in range(runs):
        th0 = float(rng.uniform(0, PITCH48))
        w0 = float(rng.uniform(10.0, 30.0))
        acc = float(rng.uniform(-2.0, 4.0))
        t, stamps, z, z0 = wheel_edges(th0, w0, acc, seconds, jitter=jitter, rng=rng)
        if not res_correction:
            stamps = stamps - RES / 2
        pf = EventPrefilter(PITCH48, q_jerk=q, timer_resolution=RES, jitter_std=jitter,
                            omega_std0=50.0, accel_std0=30.0)
        errs, ps = [], []
        for k, (s, zz) in enumerate(zip(stamps.tolist(), z.tolist())):
            pf.edge(s, zz)
            if k >= 50:
                te = pf.t       # the posterior is at the filter's edge instant: compare there
                truth_e = np.array([th0 + w0 * te + 0.5 * acc * te * te - z0, w0 + acc * te, acc])
                errs.append(pf.x - truth_e)
                ps.append(np.diag(pf.P))
        e_post.append(errs[-1])
        p_post.append(pf.P)
        e_mean.append(np.mean(errs, axis=0))
        p_mean.append(np.mean(ps, axis=0))
        period = PITCH48 / (w0 + acc * t[-1])
        to = pf.t + 0.4 * period
        xo, Po = pf.estimate_at(to)
        truth_o = np.array([th0 + w0 * to + 0.5 * acc * to * to - z0, w0 + acc * to, acc])
        e_pred.append(xo - truth_o)
        p_pred.append(Po)
    return (np.array(e_post), np.array(p_post), np.array(e_pred), np.array(p_pred),
            np.array(e_mean), np.array(p_mean))


def _nees(e, P):
    return np.array([ei @ np.linalg.solve(Pi, ei) for ei, Pi in zip(e, P)])


def _assert_unbiased(e, P, runs):
    """|mean over runs| < 4 std of that mean; std <= sqrt(mean P_ii / runs) (independent runs)."""
    var = np.array([P[:, i, i].mean() for i in range(3)]) if P.ndim == 3 else P.mean(axis=0)
    bound = 4 * np.sqrt(var / runs)
    assert np.all(np.abs(e.mean(axis=0)) < bound), (e.mean(axis=0), bound)


Q_EXACT = 1e-8  # jerk intensity negligible against the data: the model is exact


def test_constant_acceleration_unbiased():
    """60 independent runs: random phase, w0 in [10, 30] rad/s, a in [-2, 4] rad/s^2, 1.5 s
    (~250 edges), no tooth error, 2 us floor. Bias bound from P: each run's error has a
    variance <= P (P is the error covariance of the Kalman filter when the model is right,
    and an over-estimate here, see the consistency test), so the mean over the runs has a
    std <= sqrt(mean P_ii / runs); asserted within 4 of those, for the posterior at the last
    edge, the prediction 0.4 periods later (estimate_at), and the per-run mean error over
    all edges after the 50th (a mean of correlated errors has at most the mean variance).
    Without the +res/2 correction of the floored stamps the angle is ahead by w res/2
    (~2e-5 rad at ~20 rad/s): this bound detects it. The default wheel tuning (q = 3e2)
    is unbiased too."""
    for q in (Q_EXACT, DEFAULTS['wheel']['q_jerk']):
        e, P, e_o, P_o, e_m, P_m = _monte_carlo(q)
        runs = len(e)
        _assert_unbiased(e, P, runs)
        _assert_unbiased(e_o, P_o, runs)
        _assert_unbiased(e_m, P_m, runs)
    e_b, P_b, *_ = _monte_carlo(Q_EXACT, res_correction=False)
    bias = e_b[:, 0].mean()
    assert bias > 4 * math.sqrt(P_b[:, 0, 0].mean() / runs)
    assert bias == pytest.approx(20.0 * RES / 2, rel=0.3)   # +w res/2 at w ~ 20 rad/s


def test_constant_acceleration_error_consistent_with_P():
    """Normalised errors. With a white 10 us time jitter on top of the 2 us floor (and the
    filter told so: R = w^2 (res^2/12 + jitter^2)) the noise is white and the model exact:
    NEES = e^T P^-1 e is chi^2(3); the mean of 60 independent runs is 3 +- sqrt(6/60),
    asserted in 3 +- 4 sqrt(6/60) = [1.74, 4.26]; theta alone, chi^2(1): [0.27, 1.73].
    With the floor alone the stamp errors of successive edges are not independent (the
    fractional parts of t/res advance almost regularly and spread evenly), so they average
    out better than white noise and the filter is conservative: NEES below the upper bound.
    So is the default tuning, which allows a jerk this truth has not."""
    runs = 60
    hi = 3 + 4 * math.sqrt(6 / runs)
    lo = 3 - 4 * math.sqrt(6 / runs)
    e, P, e_o, P_o, *_ = _monte_carlo(Q_EXACT, jitter=1e-5, seed=1)
    for ee, PP in ((e, P), (e_o, P_o)):
        assert lo < _nees(ee, PP).mean() < hi
        n_th = ee[:, 0] ** 2 / PP[:, 0, 0]
        assert 1 - 4 * math.sqrt(2 / runs) < n_th.mean() < 1 + 4 * math.sqrt(2 / runs)
    for q, jitter in ((Q_EXACT, 0.0), (DEFAULTS['wheel']['q_jerk'], 0.0),
                      (DEFAULTS['wheel']['q_jerk'], 1e-5)):
        e, P, e_o, P_o, *_ = _monte_carlo(q, jitter=jitter, seed=2)
        assert _nees(e, P).mean() < hi and _nees(e_o, P_o).mean() < hi


def test_event_filter_beats_quantized_baseline():
    """3 s of a 48-tooth wheel at 15 rad/s + 3 rad/s^2, outputs at 1 kHz. The count-based
    angle lags by U(0, pitch): RMS pitch/sqrt(3) = 0.0756 rad with its mean, pitch/sqrt(12)
    = 0.0378 rad without. The baseline (best q of a sweep, r = pitch^2/12) and the event
    filter (default tuning): the event filter is > 100 times better, with or without the
    mean removed."""
    th0, w0, acc, seconds = 0.02, 15.0, 3.0, 3.0
    _, stamps, z, z0 = wheel_edges(th0, w0, acc, seconds)
    t_out = np.arange(1, int(seconds * 1000) + 1) * 1e-3
    truth = th0 + w0 * t_out + 0.5 * acc * t_out ** 2 - z0
    sel = t_out > 0.5
    stamps_ns = np.rint(stamps * 1e9).astype(np.int64)
    y = quantised_angle(t_out, stamps_ns, 48, 0)
    eq = (truth - y)[sel & (t_out > stamps[0])]
    assert math.sqrt(np.mean(eq ** 2)) == pytest.approx(PITCH48 / math.sqrt(3), rel=0.05)
    assert np.std(eq) == pytest.approx(PITCH48 / math.sqrt(12), rel=0.05)

    def rms(e):
        return math.sqrt(np.mean(e[sel] ** 2)), float(np.std(e[sel]))

    base = []
    for q in (1e1, 1e2, 1e3, 1e4, 1e5, 1e6):
        kf = QuantizedAngleKF.for_teeth(1000.0, 48, q)
        base.append(rms(truth - kf.run(y)[:, 0]))
    best_raw = min(b[0] for b in base)
    best_std = min(b[1] for b in base)
    pf = make_prefilter(48, 0, RES, 0.0, sensor='wheel')
    est = np.empty(len(t_out))
    j = 0
    for k, tk in enumerate(t_out):
        while j < len(stamps) and stamps[j] <= tk:
            pf.edge(stamps[j], z[j])
            j += 1
        est[k] = pf.estimate_at(tk)[0][0]
    ev_raw, ev_std = rms(truth - est)
    assert ev_raw < 0.01 * best_raw and ev_std < 0.01 * best_std
    assert ev_raw < 1e-4                         # ~ w res/sqrt(12) = 1e-5 rad scale


def test_quantized_kf_stationary_gain_and_exact_discretisation():
    """The stationary P solves the Riccati equation: P- = F P+ F^T + Q and
    P+ = (I - K H) P-, K = P- H^T / (H P- H^T + R); F, Q the exact discretisation at the
    rate. On an exactly sampled constant-acceleration angle (no quantisation) the
    triple integrator has no steady-state error."""
    kf = QuantizedAngleKF(1000.0, 1e4, 1e-4)
    F, Q = triple_integrator(1e-3, 1e4)
    assert np.allclose(kf.F, F) and np.allclose(kf.Q, Q)
    Pm = kf.P_prior
    assert np.allclose(F @ kf.P @ F.T + Q, Pm, rtol=1e-9)
    K = Pm[:, 0] / (Pm[0, 0] + 1e-4)
    assert np.allclose(kf.K, K) and np.allclose(kf.P, Pm - np.outer(K, Pm[0]), rtol=1e-9)
    t = np.arange(3000) * 1e-3
    y = 1.0 + 12.0 * t + 0.5 * 7.0 * t ** 2
    x = kf.run(y)
    assert np.allclose(x[-1], [y[-1], 12.0 + 7.0 * t[-1], 7.0], rtol=1e-6, atol=1e-6)
    assert kf.step(float('nan'))[0] == pytest.approx(1.0 + 12.0 * 3.0 + 3.5 * 9.0, rel=1e-9)
    assert kf.counters['non_finite'] == 1


# ----------------------------------------------------------------- stale sensor
def test_stale_sensor_bounded_then_recovers():
    """15 rad/s (period 8.7 ms), the edges stop for 10 s, then come back at 20 rad/s.
    stale() after max(0.2 s, 8 periods) = 0.2 s; estimate_at stays finite and bounded:
    angle in [last edge, last edge + pitch), a = 0 once stale (never above |a| at the last
    edge), |omega| <= pitch / (t - t_edge); then a re-initialisation and recovery."""
    _, stamps, z, _ = wheel_edges(0.02, 15.0, 1.0, 1.0)
    pf = make_prefilter(48, 0, RES, 0.0, sensor='wheel')
    run_edges(pf, stamps, z)
    t_last = pf.last_edge_time
    z_last = z[-1]
    a_last = abs(pf.x[2])
    assert pf.stale_time_at() == pytest.approx(0.2)
    assert not pf.stale(t_last + 0.19) and pf.stale(t_last + 0.21)
    for dt in np.concatenate([np.linspace(0.001, 0.3, 60), np.geomspace(0.3, 10.0, 40)]):
        x, P = pf.estimate_at(t_last + dt)
        assert np.all(np.isfinite(x)) and np.all(np.isfinite(P))
        assert z_last - 1e-6 <= x[0] < z_last + PITCH48
        assert abs(x[2]) <= a_last + 1e-9
        assert np.all(np.linalg.eigvalsh(P) > -1e-12 * np.abs(P).max())
        if pf.stale(t_last + dt):
            assert x[2] == 0.0
            assert abs(x[1]) <= PITCH48 / dt * (1 + 1e-12)
            assert P[0, 0] <= PITCH48 ** 2 * (1 + 1e-12)
    assert pf.estimate_at(t_last + 10.0)[0][1] < 0.02          # omega -> 0
    # edges resume 10 s later at 20 rad/s: re-initialised at the first, recovered after 10
    t2, s2, z2, _ = wheel_edges(0.01, 20.0, 0.0, 0.2)
    base_t = stamps[-1] + 10.0
    for k in range(len(s2)):
        assert pf.edge(base_t + s2[k], z_last + PITCH48 * (k + 1))
        if k == 10:
            x = pf.x
            assert pf.counters['reinits'] == 1
            assert abs(x[1] - 20.0) < 0.05
    x = pf.x
    assert abs(x[1] - 20.0) < 0.01 and abs(x[2]) < 1.0 and not pf.stale(pf.t + 0.001)


def test_prediction_bound_spans_the_60_2_gap():
    """Engine at 150 rad/s (period 0.70 ms) stopping right after tooth 57, the tooth before
    the gap: the next real tooth is 3 pitches on. The prefilter learns where the gap is from
    the 3-pitch steps of the angles (missing=2), or is told by the decoder (next_angle): the
    stale angle may go up to 3 pitches on, not 1. Before stale, in the gap, the prediction
    is never held at 1 pitch -- not even by a filter not told of the gap (missing=0), whose
    bound spans the largest step seen."""
    pitch = TWO_PI / 60
    period_ns = 698_132
    stamps, n = [], 0
    for k in range(58 * 3):                         # three revolutions, tooth 0 first
        stamps.append(1_000_000 + n * period_ns)
        n += 3 if k % 58 == 57 else 1
    stamps = stamps[:58 * 2 + 58]                   # up to tooth 57 of the third revolution
    dec = PulseDecoder(60, 2)
    edges = dec.push(stamps)
    assert dec.counters['gaps'] == 2 and dec.next_angle == pytest.approx(edges[-1][1] + 3 * pitch)
    learned = make_prefilter(60, 2, RES, 0.0, sensor='engine')
    told = make_prefilter(60, 2, RES, 0.0, sensor='engine')
    blind = make_prefilter(60, 0, RES, 0.0, sensor='engine')
    for s, a in edges:
        learned.edge_ns(s, a)
        told.edge_ns(s, a)
        blind.edge_ns(s, a)
    told.set_next_angle(dec.next_angle)
    z = learned.last_edge_angle
    for pf in (learned, told):
        x, _ = pf.estimate_at(pf.last_edge_time + 5.0)
        assert pf.stale(pf.last_edge_time + 5.0)
        assert z + pitch < x[0] < z + 3 * pitch
    # before stale, 2.5 periods into the gap: the prediction is ~2.5 pitches on
    for pf in (learned, told, blind):
        x, _ = pf.estimate_at(pf.last_edge_time + 2.5 * period_ns * 1e-9)
        assert x[0] == pytest.approx(z + 2.5 * pitch, abs=1e-3)


def test_bad_edges_ignored_and_counted():
    pf = make_prefilter(48, 0, RES, 1e-3, sensor='wheel')
    _, stamps, z, _ = wheel_edges(0.02, 15.0, 0.0, 0.2)
    run_edges(pf, stamps, z)
    x, P = pf.x, pf.P
    t = stamps[-1]
    assert not pf.edge(float('nan'), z[-1] + PITCH48)
    assert not pf.edge(t + 0.01, float('inf'))
    assert not pf.edge(t, z[-1] + PITCH48)              # same instant again
    assert not pf.edge(t - 0.001, z[-1] + PITCH48)      # going backwards
    assert not pf.edge(t + 0.008, z[-1] - PITCH48)      # angle backwards
    c = pf.counters
    assert (c['non_finite'], c['non_increasing'], c['angle_backwards']) == (2, 2, 1)
    assert c['edges'] == len(stamps)
    assert np.array_equal(pf.x, x) and np.array_equal(pf.P, P)
    assert pf.edge(t + PITCH48 / 15.0, z[-1] + PITCH48)
    # before any edge: prior, stale
    fresh = EventPrefilter(PITCH48, 300.0)
    x0, P0 = fresh.estimate_at(1.0)
    assert np.all(x0 == 0) and np.all(np.isfinite(P0)) and fresh.stale(1.0)
    assert fresh.time_since_edge(1.0) == math.inf
    with pytest.raises(ValueError):
        EventPrefilter(PITCH48, -1.0)
    with pytest.raises(ValueError):
        make_prefilter(48, 0, RES, 1e-3, sensor='gearbox')


def test_make_prefilter_defaults():
    pf = make_prefilter(60, 2, 2e-6, 3e-4, sensor='engine')
    assert pf.pitch == pytest.approx(TWO_PI / 60) and pf.r_angle == pytest.approx(9e-8)
    assert pf.q_jerk == DEFAULTS['engine']['q_jerk'] and pf.timer_resolution == 2e-6
    # R = r + (w res)^2 / 12: at 200 rad/s and 2 us, (4e-4)^2 / 12 = 1.33e-8 rad^2
    assert pf.measurement_variance(200.0) == pytest.approx(9e-8 + 1.6e-7 / 12)
    pw = make_prefilter(48, 0, 2e-6, 1e-3, sensor='wheel', q_jerk=50.0)
    assert pw.q_jerk == 50.0 and pw.name == 'wheel'


# ----------------------------------------------------------------- the real simulator
@pytest.fixture(scope='module')
def tip_in_record(tip_in_sim):
    v, rec = tip_in_sim
    x0, _ = steady_state(v, RoadLoad(RoadParams(), v.r_wheel, v.J_l), 5.0, -0.5)
    return v, rec, x0


def _through_chain(stamps_ns, teeth, missing, sensor, tooth_err, t_out):
    dec = PulseDecoder(teeth, missing, timer_resolution=RES)
    pf = make_prefilter(teeth, missing, RES, tooth_err, sensor=sensor)
    edges = dec.push(stamps_ns)
    assert dec.counters['lost'] == dec.counters['spurious'] == dec.counters['resyncs'] == 0
    est = np.empty((len(t_out), 3))
    j = 0
    out_ns = np.rint(t_out * 1e9).astype(np.int64)
    for k, tk in enumerate(out_ns):
        while j < len(edges) and edges[j][0] <= tk:
            pf.edge_ns(*edges[j])
            j += 1
        pf.set_next_angle(dec.next_angle)
        est[k] = pf.estimate_at(tk * 1e-9)[0]
    return est


def test_simulated_tip_in_engine_and_wheel(tip_in_record):
    """Tip-in (engine braking -0.5 m/s^2 -> 1.5 m/s^2 at 0.3 s, through the backlash) with
    per-tooth errors of 3.3e-4 rad (engine) and 1e-3 rad (wheel). Decoder + prefilter
    against the 1 kHz truth from 0.1 s (the decoded angle starts at the first edge: the
    constant offset, the mean difference, is removed). Measured on this scenario (seeds
    11/12): engine theta 2.2e-4 rad, omega_m 0.085 rad/s; wheel theta 8.6e-4 rad, omega_l
    0.050 rad/s (other sensor seeds: 1.7-2.2e-4, 0.06-0.09, 8.4-10.3e-4, 0.05-0.06). The
    bounds leave 50 % margin on these. Hand reference: the count-based angle alone errs by
    pitch/sqrt(12) = 0.030 (engine) and 0.038 rad (wheel); the event filter must beat it 30
    times, and the fixed-rate baseline (best of a q sweep: 0.012 / 0.0068 rad, 1.2 / 0.4
    rad/s) 5 times in angle and speed."""
    v, rec, x0 = tip_in_record
    tr = rec.truth
    t = tr['t']
    sel = t >= 0.1
    figures = {}
    for sensor, stamps, teeth, missing, err, th, om in (
            ('engine', rec.engine_edges_ns, 60, 2, 1e-3 / 3, tr['theta_m'], tr['omega_m']),
            ('wheel', rec.wheel_edges_ns, 48, 0, 1e-3, tr['theta_l'], tr['omega_l'])):
        est = _through_chain(stamps, teeth, missing, sensor, err, t)
        e = (th - est[:, 0])[sel]
        rms_th = float(np.std(e))
        rms_w = math.sqrt(np.mean((om - est[:, 1])[sel] ** 2))
        y = quantised_angle(t, stamps, teeth, missing)
        rms_q = float(np.std((th - y)[sel]))
        base = []
        for q in (1e2, 1e3, 1e4, 1e5, 1e6, 1e7):
            xb = QuantizedAngleKF.for_teeth(1000.0, teeth, q).run(y)
            base.append((float(np.std((th - xb[:, 0])[sel])),
                         math.sqrt(np.mean((om - xb[:, 1])[sel] ** 2))))
        figures[sensor] = (rms_th, rms_w, rms_q, min(b[0] for b in base), min(b[1] for b in base))
        pitch = TWO_PI / teeth
        assert rms_q == pytest.approx(pitch / math.sqrt(12), rel=0.1)
        assert rms_th < rms_q / 30 and rms_th < min(b[0] for b in base) / 5
        assert rms_w < min(b[1] for b in base) / 5
    eng, whl = figures['engine'], figures['wheel']
    assert eng[0] < 3.3e-4 and eng[1] < 0.13, eng
    assert whl[0] < 1.3e-3 and whl[1] < 0.075, whl
