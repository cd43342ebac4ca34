"""Online learning of the tooth wheels' flank errors (backlash_estimator.tooth_pattern)."""
import math

import numpy as np
import pytest

from backlash_estimator.tooth_pattern import (ToothPatternLearner, make_pattern_learner,
                                              split_pattern_params)

TWO_PI = 2 * math.pi


def edges_with_pattern(pattern, seconds, w0=16.0, acc=0.5, osc_amp=0.0, osc_hz=4.0, missing=0,
                       t_skip=None, burst_every=0.0, burst_decay=0.4):
    """Edge instants and nominal angles of a wheel whose tooth k sits at k p + e_k.

    The shaft turns as theta(t) = w0 t + acc t^2 / 2 + osc(t), osc a sine of
    osc_amp (rad) at osc_hz: all the time, or (``burst_every`` > 0) as a
    shuffle after each tip-in, restarting every burst_every s and decaying
    with time constant burst_decay. Tooth k's edge comes
    when theta = k p + pattern[k mod N]; the decoder reports k p. Teeth
    N - missing .. N - 1 of each revolution are absent. ``t_skip`` = (t0, t1):
    no edges in that interval (a cable cut). Returns (t, nominal, true angle).
    """
    n = len(pattern)
    p = TWO_PI / n
    tg = np.arange(0.0, seconds, 2e-6)
    if burst_every > 0:
        tb = np.mod(tg, burst_every)
        osc = osc_amp * np.exp(-tb / burst_decay) * np.sin(2 * np.pi * osc_hz * tb)
    else:
        osc = osc_amp * np.sin(2 * np.pi * osc_hz * tg)
    th = w0 * tg + 0.5 * acc * tg ** 2 + osc
    assert np.all(np.diff(th) > 0)
    k = np.arange(1, int(th[-1] / p) - 1)
    true = k * p + pattern[k % n]
    t = np.interp(true, th, tg)
    keep = (k % n) < n - missing
    if t_skip is not None:
        keep &= (t < t_skip[0]) | (t > t_skip[1])
    return t[keep], (k * p)[keep], true[keep]


@pytest.fixture
def pattern():
    rng = np.random.default_rng(3)
    return rng.normal(0.0, 1.5e-3, 48)


def _rel_error(learnt, true, teeth=None):
    """|learnt - true| / |true| (RMS over the teeth), both zero-mean and
    without the first harmonic (once per revolution), which the fit over one
    revolution absorbs (module notes)."""
    def clean(x):
        x = np.asarray(x, dtype=float)
        x = x - x.mean()
        f = np.fft.rfft(x)
        f[1] = 0.0
        return np.fft.irfft(f, len(x))
    lt, tt = clean(learnt), clean(true)
    return float(np.std(lt - tt) / np.std(tt))


def _run(learner, t, a):
    return np.array([learner.correct(ti, ai) for ti, ai in zip(t, a)])


def test_learns_the_pattern_under_shuffle(pattern):
    """About 45 revolutions with a 10 mrad, 4 Hz shuffle after a tip-in every
    3 s: the learnt pattern matches the true one (both zero-mean, the mean
    being unobservable) to < 10 % of its size."""
    t, a, _ = edges_with_pattern(pattern, 18.0, osc_amp=0.01, burst_every=3.0)
    L = ToothPatternLearner(48, memory=1000)
    _run(L, t, a)
    true0 = pattern - pattern.mean()
    assert L.learnt_teeth == 48
    assert _rel_error(L.correction, pattern) < 0.08
    assert L.counters['fits'] > 0.95 * (len(t) - 48)
    assert abs(L.pattern_rms / np.std(true0) - 1) < 0.1


def test_corrected_angles_nearer_the_true_flanks(pattern):
    """After learning, each corrected edge angle is far nearer the true flank
    position (up to the unobservable mean) than the nominal angle is."""
    t, a, true = edges_with_pattern(pattern, 20.0, acc=1.0, osc_amp=0.01, burst_every=2.0)
    out = _run(ToothPatternLearner(48), t, a)
    late = t > 10.0
    nominal_err = (a - true)[late]
    corrected_err = (out - true)[late]
    nominal_err -= nominal_err.mean()
    corrected_err -= corrected_err.mean()
    # the first harmonic stays mostly unlearnt (module notes): about 20 % here
    assert np.sqrt(np.mean(corrected_err ** 2)) < 0.25 * np.sqrt(np.mean(nominal_err ** 2))


def test_perfect_wheel_gets_no_invented_pattern():
    """Steady motion: nothing to learn. Under shuffle the fit error is learnt
    as a small spurious pattern, far below a real wheel's."""
    t, a, _ = edges_with_pattern(np.zeros(48), 10.0)
    L = ToothPatternLearner(48)
    out = _run(L, t, a)
    assert np.max(np.abs(L.correction)) < 1e-6
    assert np.max(np.abs(out - a)) < 1e-6
    t, a, _ = edges_with_pattern(np.zeros(48), 18.0, osc_amp=0.01, burst_every=3.0)
    L = ToothPatternLearner(48)
    _run(L, t, a)
    assert np.std(L.correction) < 1.5e-4


def test_60_minus_2_wheel(pattern):
    """The engine's 60-2 wheel: one revolution is 58 edges; the missing teeth get no correction."""
    pat = np.random.default_rng(5).normal(0.0, 5e-4, 60)
    pat[58:] = 0.0
    t, a, _ = edges_with_pattern(pat, 2.0, w0=150.0, acc=20.0, missing=2)
    L = ToothPatternLearner(60, missing=2)
    assert L.window == 58
    _run(L, t, a)
    assert L.learnt_teeth == 58
    assert np.all(L.correction[58:] == 0)
    assert _rel_error(L.correction[:58], pat[:58]) < 0.1


def test_gap_restarts_the_window_and_keeps_the_pattern(pattern):
    t, a, _ = edges_with_pattern(pattern, 12.0, t_skip=(6.0, 6.8))
    L = ToothPatternLearner(48)
    before = None
    for ti, ai in zip(t, a):
        if before is None and ti > 6.0:
            before = L.correction.copy()
            fits = L.counters['fits']
        L.correct(ti, ai)
        if before is not None and L.counters['fits'] == fits:
            # no fit across the gap: the first window after it is not full yet
            assert len(L._buf) < L.window
    assert L.counters['rejected_time'] >= 1
    assert _rel_error(before, pattern) < 0.1
    assert _rel_error(L.correction, pattern) < 0.05


def test_slow_wheel_is_not_learnt(pattern):
    """One revolution takes longer than max_window_time: nothing is learnt or corrected."""
    t, a, _ = edges_with_pattern(pattern, 12.0, w0=2.0, acc=0.0)
    L = ToothPatternLearner(48, max_window_time=1.0)
    out = _run(L, t, a)
    assert L.counters['fits'] == 0 and L.counters['rejected_time'] > 0
    assert np.array_equal(out, a)


def test_transient_beyond_max_residual_is_not_used(pattern):
    t, a, _ = edges_with_pattern(pattern, 6.0, osc_amp=0.05, osc_hz=8.0)
    L = ToothPatternLearner(48, max_residual=1e-3)
    _run(L, t, a)
    assert L.counters['rejected_residual'] > 0


@pytest.mark.parametrize('kw, key', [({'degree': 0}, 'degree'), ({'memory': 0}, 'memory'),
                                     ({'window': 4}, 'window'), ({'max_window_time': 0.0}, 'max_window_time'),
                                     ({'max_residual': float('nan')}, 'max_residual')])
def test_bad_parameters_name_the_key(kw, key):
    with pytest.raises(ValueError, match=key):
        ToothPatternLearner(48, **kw)


def test_config_split_and_validation():
    pf, pat = split_pattern_params({'q_jerk': 300.0, 'learn_pattern': True, 'pattern_memory': 10})
    assert pf == {'q_jerk': 300.0} and pat == {'learn_pattern': True, 'pattern_memory': 10}
    L = make_pattern_learner(48, 0, pat)
    assert isinstance(L, ToothPatternLearner) and L.memory == 10
    assert make_pattern_learner(48, 0, {}) is None
    assert make_pattern_learner(48, 0, {'learn_pattern': False}) is None
    with pytest.raises(ValueError, match='learn_pattern'):
        split_pattern_params({'learn_pattern': 'yes'})
    with pytest.raises(ValueError, match='pattern_memory'):
        split_pattern_params({'pattern_memory': 2.5})


def test_chain_refuses_unknown_prefilter_key():
    from backlash_estimator.chain import EstimatorChain
    from backlash_common.vehicle import default_vehicle
    with pytest.raises(ValueError, match=r"prefilter\.wheel: unknown parameter 'q_jerkk'"):
        EstimatorChain(default_vehicle(), prefilter_params={'wheel': {'q_jerkk': 1.0}})
    with pytest.raises(ValueError, match="'q_jerk' must be a number"):
        EstimatorChain(default_vehicle(), prefilter_params={'engine': {'q_jerk': 'high'}})


def test_batch_equals_edge_by_edge(pattern):
    """correct_batch (offline replay) gives what correct (the node) gives,
    also with a gap, a stamp not after the last, and across two batches."""
    t, a, _ = edges_with_pattern(pattern, 9.0, osc_amp=0.01, burst_every=3.0, t_skip=(4.0, 4.5))
    t = t.copy()
    t[700] = t[699]                     # a duplicate stamp restarts the window
    one = ToothPatternLearner(48, memory=10)
    seq = _run(one, t, a)
    two = ToothPatternLearner(48, memory=10)
    cut = 1234
    bat = np.concatenate([two.correct_batch(t[:cut], a[:cut]), two.correct_batch(t[cut:], a[cut:])])
    np.testing.assert_allclose(bat, seq, rtol=0, atol=1e-12)
    assert one.counters == two.counters
    assert one.counters['rejected_time'] >= 2
    np.testing.assert_allclose(two.correction, one.correction, rtol=0, atol=1e-12)
    assert list(one._buf) == list(two._buf)


def test_forget_clears_the_pattern(pattern):
    t, a, _ = edges_with_pattern(pattern, 6.0)
    L = ToothPatternLearner(48)
    _run(L, t, a)
    assert L.learnt_teeth == 48
    L.forget()
    assert L.learnt_teeth == 0 and np.all(L.correction == 0) and L.counters['forgotten'] == 1
    assert L.correct(t[-1] + 0.01, a[-1] + L.pitch) == a[-1] + L.pitch
