"""Estimation metrics (SPEC section 5): backlash_estimator.est_metrics."""
from __future__ import annotations

import json

import numpy as np
import pytest

from backlash_estimator.est_metrics import (SUMMARY_KEYS, alpha_errors, contact_switches,
                                            contact_time_errors, estimation_summary,
                                            gap_episodes, theta_b_rms_error, traverses,
                                            traverses_to_converge)
from powertrain_sim import metrics as sim_metrics
from backlash_common.road import RoadParams
from powertrain_sim.scenarios import OpenLoopTorque, estimation_drive
from powertrain_sim.simulate import simulate

A = 0.03  # true half gap of the synthetic truth (rad)

# theta_b knots (s, rad): tip-in 0.6005 -> 0.7005, tip-out 1.2003 -> 1.3003,
# a bounce off -alpha over 2.0 .. 2.1, tip-in 3.0004 -> 3.1004
KNOTS_T = [0.0, 0.6005, 0.7005, 1.2003, 1.3003, 2.0, 2.05, 2.1, 3.0004, 3.1004, 4.0]
KNOTS_B = [-A, -A, A, A, -A, -A, -A + 0.01, -A, -A, A, A]
TRAVERSES = [(0.6005, 0.7005, 1), (1.2003, 1.3003, -1), (3.0004, 3.1004, 1)]


def theta_b_fn(t):
    return np.interp(t, KNOTS_T, KNOTS_B)


@pytest.fixture
def truth():
    t = np.arange(4001) / 1000.0
    return t, theta_b_fn(t)


# ----------------------------------------------------------------- traverses
def test_traverses_of_ramps(truth):
    t, tb = truth
    trav = traverses(t, tb, A)
    assert [(x.side) for x in trav] == [1, -1, 1]
    for x, (te, tc, side) in zip(trav, TRAVERSES):
        # linear ramps: the sub-sample crossing instants are exact
        assert x.t_enter == pytest.approx(te, abs=1e-9)
        assert x.t_contact == pytest.approx(tc, abs=1e-9)
        assert x.traverse_time == pytest.approx(0.1, abs=1e-9)
    # the sample convention of powertrain_sim.metrics: first gap / first contact sample
    assert [(t[x.k_enter], t[x.k_contact]) for x in trav] == [
        pytest.approx((0.601, 0.701)), pytest.approx((1.201, 1.301)),
        pytest.approx((3.001, 3.101))]
    m = sim_metrics.manoeuvre_metrics({'t': t, 'theta_b': tb, 'accel': 0 * t, 'omega_m': 0 * t,
                                       'omega_l': 0 * t}, t0=0.5, a_ref=1.0, t_end=1.0, alpha=A)
    assert (m['t_enter'], m['t_contact']) == pytest.approx((t[trav[0].k_enter],
                                                            t[trav[0].k_contact]))


def test_bounce_is_an_episode_not_a_traverse(truth):
    t, tb = truth
    eps = gap_episodes(t, tb, A)
    assert len(eps) == 4 == len(sim_metrics.gap_episodes(t, tb, A))
    bounce = eps[2]
    assert (bounce.side_from, bounce.side_to, bounce.is_traverse) == (-1, -1, False)
    assert (bounce.t_start, bounce.t_end) == pytest.approx((2.0, 2.1), abs=1e-9)
    assert [e.is_traverse for e in eps] == [True, True, False, True]


def test_episodes_cut_by_the_data():
    t = np.arange(1001) / 1000.0
    tb = np.interp(t, [0.0, 0.1, 0.5, 0.9, 1.0], [0.0, A, A, -A + 0.001, -A + 0.001])
    eps = gap_episodes(t, tb, A)
    assert [(e.side_from, e.side_to) for e in eps] == [(0, 1), (1, 0)]
    assert np.isnan(eps[0].t_start) and np.isnan(eps[1].t_end) and eps[1].k_end == len(t)
    assert traverses(t, tb, A) == []
    # per-sample alpha works like a scalar one
    assert gap_episodes(t, tb, np.full_like(t, A)) == eps
    with pytest.raises(ValueError):
        traverses(t, tb, 0.0)
    with pytest.raises(ValueError):
        traverses(t[::-1], tb, A)


# ----------------------------------------------------------------- alpha
@pytest.fixture
def alpha_track():
    """Size estimates at 100 Hz: 0.015 (50 %) until 1.0 s, 0.0312 (4 %) until 2.0 s,
    0.033 (10 %) until 3.05 s, then 0.0297 (1 %)."""
    ta = np.round(np.arange(401) * 0.01, 10)
    ya = np.select([ta < 1.0, ta < 2.0, ta < 3.05], [0.015, 0.0312, 0.033], 0.0297)
    return ta, ya


def test_alpha_errors_before_next(truth, alpha_track):
    trav = traverses(*truth, A)
    ae = alpha_errors(*alpha_track, A, trav)
    # just before t_enter of the next traverse (1.2003, 3.0004), then the end (4.0)
    assert ae.instants == pytest.approx([1.2003, 3.0004, 4.0])
    assert ae.per_traverse == pytest.approx([0.04, 0.10, 0.01])
    assert ae.end == pytest.approx(0.01) and ae.t_end == 4.0
    assert traverses_to_converge(ae.per_traverse) == 3


def test_alpha_errors_fixed_delay(truth, alpha_track):
    trav = traverses(*truth, A)
    ae = alpha_errors(*alpha_track, A, trav, at=0.2)
    # t_contact + 0.2: 0.9005 (0.015), 1.5003 (0.0312), 3.3004 (0.0297)
    assert ae.instants == pytest.approx([0.9005, 1.5003, 3.3004])
    assert ae.per_traverse == pytest.approx([0.5, 0.04, 0.01])
    assert traverses_to_converge(ae.per_traverse) == 2
    # a delay past the next traverse is capped at its t_enter
    assert alpha_errors(*alpha_track, A, trav, at=5.0).per_traverse == pytest.approx(
        [0.04, 0.10, 0.01])


def test_alpha_error_holds_the_sample_strictly_before_the_next_traverse(truth):
    trav = traverses(*truth, A)
    ta = np.array([0.0, 1.0, 1.2003, 2.0])
    ya = np.array([np.nan, 0.027, 0.06, 0.03])
    ae = alpha_errors(ta, ya, A, trav[:2])
    assert ae.per_traverse == pytest.approx([0.1, 0.0])  # not the 0.06 stamped at 1.2003
    late = alpha_errors(np.array([2.0, 4.0]), np.array([0.03, 0.03]), A, trav)
    assert late.per_traverse[0] is None and late.per_traverse[1:] == [0.0, 0.0]
    with pytest.raises(ValueError):
        alpha_errors(ta, ya, A, trav, at='later')


def test_traverses_to_converge_hand_cases():
    assert traverses_to_converge([0.5, 0.04, 0.06, 0.01, 0.02]) == 4
    assert traverses_to_converge([0.01, 0.02]) == 1
    assert traverses_to_converge([0.01, 0.2]) is None
    assert traverses_to_converge([]) is None
    assert traverses_to_converge([None, 0.01]) == 2
    assert traverses_to_converge([0.05, 0.049]) == 1
    assert traverses_to_converge([0.3, 0.08], tol=0.1) == 2


# ----------------------------------------------------------------- theta_b
def test_theta_b_rms_error_known_offset(truth):
    t, tb = truth
    # same time base: +1.5 mrad everywhere -> 0.0015 / 0.03 = 0.05
    assert theta_b_rms_error(t, tb, t, tb + 0.0015, A) == pytest.approx(0.05, rel=1e-9)
    # estimate on a 0.25 ms grid, +3 mrad in the gap and far off in contact (ignored)
    te = np.arange(16001) * 0.00025
    base = theta_b_fn(te)
    in_gap = np.abs(base) < A * (1 - 1e-6)
    est = np.where(in_gap, base + 0.003, base + 0.5)
    assert theta_b_rms_error(t, tb, te, est, A) == pytest.approx(0.1, rel=1e-6)
    # errors of +-6 mrad on alternate truth samples in the gap: RMS 6 mrad -> 0.2
    sign = np.where(np.arange(len(t)) % 2, 1.0, -1.0)
    assert theta_b_rms_error(t, tb, t, tb + 0.006 * sign, A) == pytest.approx(0.2, rel=1e-9)
    # an estimate that starts at 1.0 s counts the later gap samples only
    late = te >= 1.0
    assert theta_b_rms_error(t, tb, te[late], est[late], A) == pytest.approx(0.1, rel=1e-6)
    # no gap sample: None
    assert theta_b_rms_error(t, np.full_like(t, A), t, t, A) is None


# ----------------------------------------------------------------- contact instants
def mode_signal(backlash_intervals):
    te = np.round(np.arange(40001) * 1e-4, 10)
    contact = np.ones(len(te), bool)
    for a, b in backlash_intervals:
        contact &= ~((te >= a) & (te < b))
    return te, contact


def test_contact_time_errors_from_mode(truth):
    trav = traverses(*truth, A)
    # backlash mode from a little after t_enter until 0.65 / 0.25 ms after t_contact: the first
    # contact-mode samples (0.1 ms grid) are 0.7012 and 1.3006 -> 0.7 and 0.3 ms late;
    # the third traverse is never seen (the estimator stays in contact)
    te, mode = mode_signal([(0.6025, 0.70115), (1.2013, 1.30055)])
    assert contact_switches(te, mode) == pytest.approx([0.7012, 1.3006])
    ce = contact_time_errors(trav, te, mode)
    assert ce.errors[:2] == pytest.approx([0.0007, 0.0003], abs=1e-9) and ce.errors[2] is None
    assert ce.median == pytest.approx(0.0005, abs=1e-9)
    assert ce.max == pytest.approx(0.0007, abs=1e-9)
    assert ce.missed == 1 and ce.switch_times[2] is None


def test_contact_time_errors_subsample_switches(truth):
    trav = traverses(*truth, A)
    # 0.5 s is before the first t_enter (ignored); 1.2999 is an early switch (0.4 ms)
    ce = contact_time_errors(trav, switch_times=[0.5, 0.70123, 1.2999, 3.1010])
    assert ce.errors == pytest.approx([0.00073, 0.0004, 0.0006], abs=1e-9)
    assert ce.median == pytest.approx(0.0006, abs=1e-9) and ce.missed == 0
    # a switch after the next traverse's t_enter is not the previous traverse's
    ce = contact_time_errors(trav, switch_times=[1.25])
    assert ce.errors[0] is None and ce.errors[1] == pytest.approx(0.0503, abs=1e-9)
    assert ce.missed == 2
    with pytest.raises(ValueError):
        contact_time_errors(trav)


def test_estimation_summary_synthetic(truth, alpha_track):
    t, tb = truth
    te, mode = mode_signal([(0.6025, 0.70115), (1.2013, 1.30055)])
    out = estimation_summary(t, tb, np.full_like(t, A), alpha_t=alpha_track[0],
                             alpha_hat=alpha_track[1], est_t=t, theta_b_hat=tb + 0.0015,
                             est_mode_is_contact=np.interp(t, te, mode) > 0.5)
    assert tuple(out) == SUMMARY_KEYS
    json.dumps(out)
    assert out['n_traverses'] == 3 and out['n_gap_episodes'] == 4
    assert out['alpha_error'] == pytest.approx(0.01)
    assert out['alpha_error_per_traverse'] == pytest.approx([0.04, 0.10, 0.01])
    assert out['traverses_to_converge'] == 3
    assert out['theta_b_rms_error'] == pytest.approx(0.05)
    # the mode resampled on the 1 ms truth base: switches at 0.702 and 1.301
    assert out['contact_time_errors'][:2] == pytest.approx([0.0015, 0.0007], abs=1e-9)
    assert out['contact_time_missed'] == 1
    assert out['traverses'][1] == pytest.approx({'t_enter': 1.2003, 't_contact': 1.3003,
                                                 'side': -1, 'traverse_time': 0.1})
    only_truth = estimation_summary(t, tb, A)
    assert only_truth['n_traverses'] == 3 and only_truth['alpha_error'] is None
    assert only_truth['contact_time_errors'] is None
    with pytest.raises(ValueError, match='varies'):
        estimation_summary(t, tb, np.linspace(0.02, 0.03, len(t)))


# ----------------------------------------------------------------- simulated drive
@pytest.fixture(scope='module')
def drive(ref_vehicle):
    prof = estimation_drive(20.0, seed=0)
    driver = OpenLoopTorque(ref_vehicle, RoadParams(), prof)
    rec = simulate(ref_vehicle, lambda t, s: driver(t), prof.duration, v0=prof.v0,
                   a0=prof.accels[0])
    return prof, rec


def test_simulated_drive_one_traverse_per_manoeuvre(ref_vehicle, drive):
    prof, rec = drive
    tr = rec.truth
    trav = traverses(tr['t'], tr['theta_b'], tr['alpha'])
    signs = np.sign(prof.accels)
    assert len(trav) == int(np.sum(signs[1:] != signs[:-1])) == len(prof.manoeuvres) >= 8
    for m, x in zip(prof.manoeuvres, trav):
        assert x.side == (1 if m.kind == 'tip_in' else -1)
        assert m.t0 < x.t_enter < x.t_contact < m.t_end
        # against the plant's located events: contact to microseconds, release within a sample
        release = next(t for t, k in rec.events if k == 'release' and t > m.t0)
        contact = next(t for t, k in rec.events if k.startswith('contact') and t > m.t0)
        assert x.t_contact == pytest.approx(contact, abs=5e-5)
        assert x.t_enter == pytest.approx(release, abs=1e-3)
    # bounces, if any, are extra gap episodes, never extra traverses
    assert len(gap_episodes(tr['t'], tr['theta_b'], ref_vehicle.alpha)) >= len(trav)


def test_simulated_drive_perfect_estimator(ref_vehicle, drive):
    _, rec = drive
    tr = rec.truth
    alpha = ref_vehicle.alpha
    contact = np.abs(tr['theta_b']) >= alpha * (1 - 1e-6)
    out = estimation_summary(tr['t'], tr['theta_b'], tr['alpha'], alpha_t=tr['t'],
                             alpha_hat=tr['alpha'], est_t=tr['t'], theta_b_hat=tr['theta_b'],
                             est_mode_is_contact=contact)
    assert out['alpha_error'] == 0.0 and out['traverses_to_converge'] == 1
    assert out['theta_b_rms_error'] == 0.0
    assert out['contact_time_missed'] == 0
    # the truth's own first contact sample lies 0..1 ms after the crossing instant
    assert all(0 <= e <= 1e-3 for e in out['contact_time_errors'])


def test_one_sample_gap_blip_uses_the_linear_crossing():
    """A gap of a single sample leaves too few samples for the quadratic fit:
    the instants come from the straight line through the neighbours
    (theta_b goes -alpha -> -alpha + 0.01 -> -alpha, so it leaves and comes
    back at the samples' ends: t_start = 4 ms, t_end = 6 ms)."""
    from backlash_estimator.est_metrics import _linear_crossing, gap_episodes
    assert _linear_crossing(0.0, -1.0, 1.0, 1.0, 0.0) == 0.5
    assert _linear_crossing(2.0, 3.0, 4.0, 3.0, 1.0) == 4.0  # flat: the end
    t = np.arange(10) * 1e-3
    a = 0.029
    tb = np.full(10, -a)
    tb[5] = -a + 0.01
    (ep,) = gap_episodes(t, tb, a)
    assert ep.side_from == ep.side_to == -1
    assert ep.t_start == pytest.approx(0.004, abs=1e-12)
    assert ep.t_end == pytest.approx(0.006, abs=1e-12)
