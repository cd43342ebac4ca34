"""Tooth-edge decoding (backlash_estimator.pulses; thesis Paper VI §3.3, eq. 8).

Synthetic edges come from the analytic trajectory theta(t) = th0 + w0 t + a t^2/2:
flank m (angle 2 pi m / N, m mod N < N - missing) is crossed at
t_m = (-w0 + sqrt(w0^2 + 2 a (2 pi m / N - th0))) / a, and the stamp is that instant
floored to the 2 us timer. The decoded angle of an edge must then be exactly
2 pi (m - m_first) / N.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from backlash_estimator.pulses import (PulseDecoder, TimerUnwrapper, count_delta, decode_offline,
                                       quantised_angle, virtual_edges)
from powertrain_sim.plant import Segment
from powertrain_sim.sensors import ToothWheel, ToothWheelConfig

TWO_PI = 2 * math.pi
T0_NS = 5_000_321  # start of the synthetic trajectories (ns), off the 2 us grid
RES = 2000         # timer resolution (ns)


def analytic_edges(teeth, missing, th0, w0, acc, seconds, res_ns=RES, missing_of=None):
    """Exact flank instants t (s), stamps (ns, floored) and flank indices m.

    ``missing_of(m)`` -> True for an absent tooth (default: m mod N >= N - missing).
    """
    th1 = th0 + w0 * seconds + 0.5 * acc * seconds ** 2
    m = np.arange(math.ceil(th0 * teeth / TWO_PI), math.floor(th1 * teeth / TWO_PI) + 1)
    if missing_of is None:
        keep = m % teeth < teeth - missing
    else:
        keep = ~np.array([missing_of(int(k)) for k in m], dtype=bool)
    m = m[keep]
    target = TWO_PI * m / teeth
    if acc == 0:
        t = (target - th0) / w0
    else:
        t = (-w0 + np.sqrt(w0 * w0 + 2 * acc * (target - th0))) / acc
    ok = (t > 0) & (t <= seconds)
    t, m = t[ok], m[ok]
    exact = T0_NS + t * 1e9
    stamps = np.floor(exact).astype(np.int64)
    stamps -= stamps % res_ns
    return t, stamps, m


def decode(dec, stamps):
    out = dec.push(stamps)
    out += [(s, a) for s, a, v in dec.flush() if not v]
    return np.array([s for s, _ in out], dtype=np.int64), np.array([a for _, a in out])


def expected_angles(m):
    return TWO_PI * (m - m[0]) / 60


def gap_crossings(m, teeth=60):
    """Gaps crossed between consecutive real edges (flank index jumps over a missing tooth)."""
    return int(np.sum(np.diff(m) > 1))


# ----------------------------------------------------------------- helpers
def test_count_delta_wraps_at_32_bits():
    assert count_delta(5, 9) == 4
    assert count_delta(7, 7) == 0
    assert count_delta(0xFFFF_FFF0, 0x10) == 0x20          # across the wrap
    assert count_delta(10, 3) == 2 ** 32 - 7                # "backwards" = almost a full wrap
    assert count_delta(0xFFF0, 0x0005, bits=16) == 0x15
    with pytest.raises(ValueError):
        count_delta(0, 1, bits=0)


def test_timer_unwrapper_16_bit_2us_timer():
    """A 16-bit counter of 2 us ticks wraps every 65536 * 2 us = 131.072 ms."""
    wrap = 65536 * 2000
    true = np.cumsum(np.full(400, 7_300_000))  # a 7.3 ms period (wheel at ~18 rad/s): 22 wraps
    raw = true % wrap
    un = TimerUnwrapper(wrap)
    got = un.unwrap_array(raw)
    assert np.array_equal(got, true - true[0] + raw[0])
    assert un.wraps == (true[-1] // wrap) - (true[0] // wrap)
    # an out-of-order reading just after a wrap is returned as going backwards
    un2 = TimerUnwrapper(wrap)
    a = un2.unwrap(wrap - 1000)
    b = un2.unwrap(500)             # forward across the wrap: +1500 ns
    c = un2.unwrap(wrap - 2000)     # backwards by 2500 ns (not a wrap forward)
    d = un2.unwrap(3000)            # forward from b again
    assert (b - a, c - b, d - b) == (1500, -2500, 2500)
    assert un2.counters['backwards'] == 1 and un2.wraps == 1
    assert un2.unwrap(wrap + 7000) == d + 4000 and un2.counters['out_of_range'] == 1
    with pytest.raises(ValueError):
        TimerUnwrapper(1)


def test_raw_wrapping_timer_through_unwrapper_decodes_like_true_stamps():
    _, stamps, m = analytic_edges(48, 0, 0.01, 15.0, 4.0, 3.0)
    wrap = 2 ** 32                      # 32-bit ns counter: 4.29 s
    shifted = stamps + (wrap - 1_000_000_000)   # wraps about 1 s in
    raw = shifted % wrap
    un = TimerUnwrapper(wrap)
    s1, a1 = decode(PulseDecoder(48, 0), un.unwrap_array(raw))
    s0, a0 = decode(PulseDecoder(48, 0), stamps)
    assert un.wraps == 1
    assert np.array_equal(a1, a0) and np.array_equal(s1 - s1[0], s0 - s0[0])


def test_virtual_edges_linear_interpolation():
    got = virtual_edges(10.0, 57, 16.0, 60, 60)
    assert got == [(12.0, TWO_PI * 58 / 60), (14.0, TWO_PI * 59 / 60)]
    assert virtual_edges(0.0, 3, 1.0, 4, 48) == []


def test_quantised_angle_hand_values():
    # 4 teeth, edges at 1, 2, 3 s: count 0 (the first edge is tooth 0), 1, 2
    stamps = np.array([1_000_000_000, 2_000_000_000, 3_000_000_000], dtype=np.int64)
    t = np.array([0.5, 1.0, 1.5, 2.0, 2.999, 3.5])
    got = quantised_angle(t, stamps, 4, 0)
    assert np.allclose(got, [0, 0, 0, math.pi / 2, math.pi / 2, math.pi])
    # 6-2 wheel (teeth 4, 5 missing): edges at teeth 0..3, then tooth 6 after a 3-pitch
    # gap; the virtual teeth 4, 5 count at 1/3 and 2/3 of the gap interval
    stamps = np.array([0, 10, 20, 30, 60, 70], dtype=np.int64) * 1_000_000
    t = np.array([0.035, 0.045, 0.055, 0.065])
    got = quantised_angle(t, stamps, 6, 2)
    assert np.allclose(got, TWO_PI / 6 * np.array([3, 4, 5, 6]))
    assert np.allclose(quantised_angle(t, stamps, 6, 2, virtual=False),
                       TWO_PI / 6 * np.array([3, 3, 3, 6]))
    # float stamps are seconds
    assert np.allclose(quantised_angle(t, stamps * 1e-9, 6, 2), TWO_PI / 6 * np.array([3, 4, 5, 6]))


# ----------------------------------------------------------------- 60-2 gap
@pytest.mark.parametrize('w0,w1,seconds', [(150.0, 300.0, 1.0), (100.0, 600.0, 0.5),
                                           (300.0, 150.0, 1.0)])
def test_gap_detection_under_hard_acceleration(w0, w1, seconds):
    """150 -> 300 rad/s in 1 s (a = 150 rad/s^2), 100 -> 600 in 0.5 s (1000 rad/s^2) and a
    deceleration: every gap found and verified, no false gap, every angle exactly
    2 pi (m - m0)/60."""
    acc = (w1 - w0) / seconds
    _, stamps, m = analytic_edges(60, 2, 0.2, w0, acc, seconds)
    dec = PulseDecoder(60, 2, timer_resolution=2e-6)
    s, a = decode(dec, stamps)
    c = dec.counters
    assert np.array_equal(s, stamps)
    assert np.allclose(a, expected_angles(m), rtol=0, atol=1e-9)
    assert c['gaps'] == gap_crossings(m) > 20
    assert c['lost'] == c['spurious'] == c['resyncs'] == c['restarts'] == 0
    assert c['accepted'] == len(stamps) and dec.synchronised
    # the tooth after each gap is 3 pitches after the one before it
    steps = np.rint(np.diff(a) * 60 / TWO_PI)
    assert set(np.unique(steps)) == {1.0, 3.0}
    assert np.array_equal(steps == 3, np.diff(m) == 3)


def test_decode_offline_reinserts_missing_teeth_linearly():
    """Paper VI §3.3: the missing teeth 58, 59 are inserted at 1/3 and 2/3 of the gap
    interval. Against the true flank instants, linear interpolation over the 3-pitch gap
    errs by p^2 a / w^3 at most (t(theta) has t'' = -a / w^3; the error of the chord at
    1/3 of an interval of 3p is (1/2)|t''| p (2p)), plus the 2 us timer."""
    w0, acc, seconds = 150.0, 150.0, 1.0
    missing_all = lambda k: False  # noqa: E731
    t_all, _, m_all = analytic_edges(60, 0, 0.2, w0, acc, seconds, missing_of=missing_all)
    _, stamps, m = analytic_edges(60, 2, 0.2, w0, acc, seconds)
    t_s, ang, virt = decode_offline(stamps, 60, 2, timer_resolution=2e-6)
    n = np.rint(ang * 60 / TWO_PI).astype(int)
    assert np.array_equal(n, np.arange(len(n)))              # every pitch present once
    assert np.array_equal(virt, (m_all[m_all >= m[0]][:len(n)] % 60) >= 58)
    assert np.array_equal(t_s[~virt], stamps * 1e-9)
    # virtual instants on the chord between the real neighbours
    real_idx = np.flatnonzero(~virt)
    for j in np.flatnonzero(virt):
        before = real_idx[real_idx < j][-1]
        after = real_idx[real_idx > j][0]
        frac = (n[j] - n[before]) / (n[after] - n[before])
        assert t_s[j] == pytest.approx(t_s[before] + frac * (t_s[after] - t_s[before]), abs=1e-12)
    # and close to the true flank instants of the missing teeth
    true_t = T0_NS * 1e-9 + t_all[m_all >= m[0]][:len(n)]
    p = TWO_PI / 60
    bound = p * p * acc / w0 ** 3 + 2e-6 + 1e-9
    assert np.max(np.abs(t_s[virt] - true_t[virt])) < bound


@pytest.mark.parametrize('w0,acc,seconds', [(0.8, 4.5, 3.0), (1.5, 10.0, 2.0), (3.0, -1.0, 2.5)])
def test_low_speed_acceleration_is_extrapolated(w0, acc, seconds):
    """ABS wheel at walking pace, accelerating (1.5 m/s^2 at 0.26 m/s: the period shrinks by
    ~30 % per pitch) or slowing down to 0.5 rad/s: the extrapolated period keeps every edge
    clean (none held back, none lost). A predictor that takes the mean period of the last
    pitches without extrapolation holds edges back here and, slowing down, loses four."""
    _, stamps, m = analytic_edges(48, 0, 0.01, w0, acc, seconds)
    dec = PulseDecoder(48, 0)
    s, a = decode(dec, stamps)
    c = dec.counters
    assert c['deferred'] == c['lost'] == c['spurious'] == c['restarts'] == 0
    assert np.allclose(a, TWO_PI * (m - m[0]) / 48, atol=1e-9)


def test_simulated_sensor_with_tooth_error_and_jitter():
    """Edges from powertrain_sim's ToothWheel (60-2, 2 us timer, per-tooth position error
    3e-3 rad = 2.9 % of a pitch, 3 us jitter), accelerating 120 -> 400 rad/s: nothing lost,
    nothing spurious, every gap found."""
    wheel = ToothWheel('engine', 60, 2, 2e-6, 0,
                       ToothWheelConfig(position_error_std=3e-3, jitter_std=3e-6, seed=4))
    th0, w0, acc, seconds = 0.05, 120.0, 400.0, 0.7
    stamps = []
    n = 700
    for k in range(n):
        ta, tb = k * seconds / n, (k + 1) * seconds / n
        xa = [th0 + w0 * ta + 0.5 * acc * ta * ta, w0 + acc * ta]
        xb = [th0 + w0 * tb + 0.5 * acc * tb * tb, w0 + acc * tb]
        wheel.on_segment(Segment(T0_NS + round(ta * 1e9), tb - ta, xa, xb))
        stamps.extend(wheel.drain())
    _, _, m = analytic_edges(60, 2, th0, w0, acc, seconds)
    dec = PulseDecoder(60, 2)
    s, a = decode(dec, np.array(stamps, dtype=np.int64))
    assert len(stamps) == len(m)
    c = dec.counters
    assert c['lost'] == c['spurious'] == c['resyncs'] == 0 and c['accepted'] == len(m)
    assert c['gaps'] == gap_crossings(m)
    assert np.allclose(a, expected_angles(m), atol=1e-9)


# ----------------------------------------------------------------- noise on the edges
def _base_stream(teeth, missing):
    w0 = 180.0 if missing else 15.0
    acc = 120.0 if missing else 4.0
    seconds = 0.45 if missing else 2.5
    _, stamps, m = analytic_edges(teeth, missing, 0.03, w0, acc, seconds)
    return stamps, m


def _angles_by_stamp(teeth, stamps, m):
    return {int(s): TWO_PI * (k - m[0]) / teeth for s, k in zip(stamps, m)}


@pytest.mark.parametrize('teeth,missing', [(60, 2), (48, 0)])
def test_lost_edge_counted_and_index_kept(teeth, missing):
    stamps, m = _base_stream(teeth, missing)
    truth = _angles_by_stamp(teeth, stamps, m)
    rng = np.random.default_rng(1)
    for j in rng.integers(5, len(stamps) - 2, 25):
        dec = PulseDecoder(teeth, missing)
        s, a = decode(dec, np.delete(stamps, j))
        c = dec.counters
        assert c['lost'] == 1 and c['spurious'] == 0 and c['resyncs'] == 0, (j, c)
        assert len(s) == len(stamps) - 1
        assert all(abs(truth[int(x)] - y) < 1e-9 for x, y in zip(s, a)), j
        if missing:
            assert c['gaps'] == gap_crossings(m)


@pytest.mark.parametrize('teeth,missing', [(60, 2), (48, 0)])
def test_spurious_edge_counted_and_index_kept(teeth, missing):
    """A spurious edge at a random fraction f of a tooth interval. f < 0.5: dropped at once;
    0.5 <= f < 0.75: held and dropped when the next edge proves it; f >= 0.75 (within the
    0.25-pitch tolerance of the real tooth): it cannot be told from the real edge and
    takes its place -- the real edge, then too early, is the one dropped. In every case
    one spurious edge is counted and no later angle slips."""
    stamps, m = _base_stream(teeth, missing)
    truth = _angles_by_stamp(teeth, stamps, m)
    rng = np.random.default_rng(2)
    fractions = np.concatenate([rng.uniform(0.02, 0.98, 30), [0.3, 0.6, 0.7, 0.8, 0.9]])
    for f in fractions:
        j = int(rng.integers(6, len(stamps) - 3))
        spur = int(stamps[j] + f * (stamps[j + 1] - stamps[j]))
        spur -= spur % RES
        if spur in (stamps[j], stamps[j + 1]):
            continue
        dec = PulseDecoder(teeth, missing)
        s, a = decode(dec, np.insert(stamps, j + 1, spur))
        c = dec.counters
        assert c['spurious'] == 1 and c['lost'] == 0 and c['resyncs'] == 0, (f, c)
        if 0.55 < f < 0.7:
            assert c['deferred'] == 1       # held, then proven spurious by the next edge
        if f < 0.45:
            assert c['deferred'] == 0       # below half a pitch: dropped at once
        assert len(s) == len(stamps)
        for x, y in zip(s, a):
            if int(x) == spur:   # took the place of the next real tooth
                assert abs(y - truth[int(stamps[j + 1])]) < 1e-9
                assert stamps[j + 1] - spur <= 0.25 * (stamps[j + 1] - stamps[j]) + RES
            else:
                assert abs(truth[int(x)] - y) < 1e-9, (f, x)


def test_spurious_edge_inside_the_gap():
    """An edge inside the 3-pitch gap, also where a missing tooth would be (1 or 2
    pitches in: the synchronisation says there is no tooth there), is spurious."""
    stamps, m = _base_stream(60, 2)
    truth = _angles_by_stamp(60, stamps, m)
    gap_idx = np.flatnonzero(np.diff(m) == 3)
    for f in (0.1, 0.2, 1 / 3, 0.45, 0.6, 2 / 3, 0.8):
        j = int(gap_idx[2])
        spur = int(stamps[j] + f * (stamps[j + 1] - stamps[j]))
        dec = PulseDecoder(60, 2)
        s, a = decode(dec, np.insert(stamps, j + 1, spur))
        c = dec.counters
        assert c['spurious'] == 1 and c['lost'] == 0 and c['resyncs'] == 0, (f, c)
        assert c['gaps'] == gap_crossings(m)
        assert set(int(x) for x in s) == set(int(x) for x in stamps)
        assert all(abs(truth[int(x)] - y) < 1e-9 for x, y in zip(s, a))


@pytest.mark.parametrize('teeth,missing', [(60, 2), (48, 0)])
def test_duplicate_and_out_of_order_stamps(teeth, missing):
    stamps, m = _base_stream(teeth, missing)
    truth = _angles_by_stamp(teeth, stamps, m)
    j = 40
    # duplicate: dropped, counted, nothing else changes
    dec = PulseDecoder(teeth, missing)
    s, a = decode(dec, np.insert(stamps, j, stamps[j]))
    assert dec.counters['duplicates'] == 1 and dec.counters['backwards'] == 0
    assert np.array_equal(s, stamps) and dec.counters['lost'] == 0
    # two stamps swapped: the later one comes first (one pitch skipped: a lost edge), the
    # earlier one then goes backwards (dropped, counted)
    sw = stamps.copy()
    sw[j], sw[j + 1] = sw[j + 1], sw[j]
    dec = PulseDecoder(teeth, missing)
    s, a = decode(dec, sw)
    c = dec.counters
    assert c['backwards'] == 1 and c['duplicates'] == 1 and c['lost'] == 1 and c['spurious'] == 0
    assert list(s) == list(np.delete(stamps, j))
    assert all(abs(truth[int(x)] - y) < 1e-9 for x, y in zip(s, a))


def test_all_faults_together_counted_each():
    stamps, m = _base_stream(60, 2)
    truth = _angles_by_stamp(60, stamps, m)
    st = list(int(x) for x in stamps)
    lost = st.pop(100)                               # a lost edge
    spur = (st[200] + st[201]) // 2 // RES * RES     # a spurious one, half-way
    st.insert(201, spur)
    st.insert(300, st[300])                          # a duplicate
    st[400], st[401] = st[401], st[400]              # one out of order
    dec = PulseDecoder(60, 2)
    out = []
    for k in range(0, len(st), 37):                  # in odd-sized batches
        out += dec.push(st[k:k + 37])
    out += [(s, a) for s, a, v in dec.flush() if not v]
    c = dec.counters
    got_counts = (c['lost'], c['spurious'], c['duplicates'], c['backwards'], c['resyncs'])
    assert got_counts == (2, 1, 2, 1, 0)
    assert c['gaps'] == gap_crossings(m)
    got = {s for s, _ in out}
    assert lost not in got and spur not in got
    assert all(abs(truth[s] - a) < 1e-9 for s, a in out)


def test_batches_give_the_same_result_as_one_push():
    stamps, m = _base_stream(60, 2)
    st = list(int(x) for x in stamps)
    st.insert(151, (st[150] + st[151]) // 2)
    ref = PulseDecoder(60, 2)
    want = ref.push(st) + [(s, a) for s, a, v in ref.flush() if not v]
    rng = np.random.default_rng(5)
    dec = PulseDecoder(60, 2)
    got, k = [], 0
    while k < len(st):
        n = int(rng.integers(0, 9))
        got += dec.push(st[k:k + n])
        k += n
    got += [(s, a) for s, a, v in dec.flush() if not v]
    assert got == want and dec.counters == ref.counters


def test_gap_moved_means_resync():
    """The missing teeth move from 58, 59 to 28, 29 half-way (a wrong synchronisation as
    seen by the decoder): the expected gap is not there -> counted in resyncs, the new gap
    is adopted; the angles keep following the time (no slip)."""
    def missing_of(k):
        rev = k // 60
        pos = k % 60
        return pos in ((58, 59) if rev < 6 else (28, 29))
    _, stamps, m = analytic_edges(60, 2, 0.03, 200.0, 50.0, 0.5, missing_of=missing_of)
    dec = PulseDecoder(60, 2)
    s, a = decode(dec, stamps)
    c = dec.counters
    assert c['resyncs'] >= 1 and c['spurious'] == 0
    assert c['lost'] == 0
    assert np.allclose(a, expected_angles(m), atol=1e-9)
    assert dec.synchronised


def test_gap_shaped_loss_elsewhere_is_lost_edges():
    """Two consecutive edges lost mid-revolution look like a gap: counted as 2 lost edges,
    the real gap stays where it is (no resync)."""
    stamps, m = _base_stream(60, 2)
    j = int(np.flatnonzero(np.diff(m) == 3)[1]) + 20
    dec = PulseDecoder(60, 2)
    s, a = decode(dec, np.delete(stamps, [j, j + 1]))
    c = dec.counters
    assert c['lost'] == 2 and c['resyncs'] == 0 and c['gaps'] == gap_crossings(m)
    truth = _angles_by_stamp(60, stamps, m)
    assert all(abs(truth[int(x)] - y) < 1e-9 for x, y in zip(s, a))


# ----------------------------------------------------------------- standstill, bad input
def test_standstill_restart():
    """1 s without edges (the wheel stands still), then the wheel turns on: a restart,
    the next edge taken as +1 pitch, decoding goes on without errors."""
    _, st1, _ = analytic_edges(48, 0, 0.03, 15.0, 0.0, 0.5)
    _, st2, _ = analytic_edges(48, 0, 0.01, 12.0, 2.0, 0.5)
    stamps = np.concatenate([st1, st2 + st1[-1] + 1_000_000_000])
    dec = PulseDecoder(48, 0)
    s, a = decode(dec, stamps)
    c = dec.counters
    assert c['restarts'] == 1 and c['lost'] == c['spurious'] == 0 and c['accepted'] == len(stamps)
    assert np.allclose(np.diff(a), TWO_PI / 48)


def test_held_edge_released_by_now_ns():
    """A real edge 1.4 pitches after the previous (sudden slowdown) is ambiguous and held;
    once the batch stamp says no edge followed for 1.5 pitches, it is accepted."""
    period = 5_000_000
    st = [T0_NS + k * period for k in range(10)]
    st.append(st[-1] + int(1.4 * period))
    dec = PulseDecoder(48, 0)
    out = dec.push(st)
    assert len(out) == 10 and dec.counters['deferred'] == 1
    assert dec.push([], now_ns=st[-1] + int(0.5 * period)) == []
    out = dec.push([], now_ns=st[-1] + int(1.6 * period))
    assert out == [(st[-1], TWO_PI * 10 / 48)]


def test_bad_input_never_raises():
    dec = PulseDecoder(60, 2)
    out = dec.push([1000, float('nan'), 'x', 2.5, None, 3000, 3000, 2000, float('inf')])
    c = dec.counters
    assert c['invalid'] == 5 and c['duplicates'] == 2 and c['backwards'] == 1
    assert [s for s, _ in out] == [1000]
    assert dec.push(None) == [] and c['invalid'] == 6
    with pytest.raises(ValueError):
        PulseDecoder(60, 58)


def test_angles_always_increase_through_a_reversal():
    """Direction-blind sensor: the wheel turns back, the decoded angle still increases."""
    wheel = ToothWheel('wheel', 48, 0, 2e-6, 2)
    stamps = []
    for k in range(1000):                       # theta = 0.05 + 10 t - 10 t^2, turning at 0.5 s
        ta, tb = k * 1e-3, (k + 1) * 1e-3
        xa = [0, 0, 0.05 + 10 * ta - 10 * ta * ta, 10 - 20 * ta]
        xb = [0, 0, 0.05 + 10 * tb - 10 * tb * tb, 10 - 20 * tb]
        wheel.on_segment(Segment(T0_NS + k * 1_000_000, 1e-3, xa, xb))
        stamps.extend(wheel.drain())
    dec = PulseDecoder(48, 0)
    s, a = decode(dec, np.array(stamps))
    assert len(s) >= len(stamps) - 2
    assert np.all(np.diff(a) > 0)


def test_next_angle_knows_the_gap():
    _, stamps, m = analytic_edges(60, 2, 0.03, 200.0, 0.0, 0.2)
    j = int(np.flatnonzero(m % 60 == 57)[1])
    dec = PulseDecoder(60, 2)
    dec.push(stamps[:j + 1])
    n_last = m[j] - m[0]
    assert dec.last_index == n_last
    assert dec.next_angle == pytest.approx(TWO_PI * (n_last + 3) / 60)
    dec.push(stamps[j + 1:j + 2])
    assert dec.next_angle == pytest.approx(TWO_PI * (n_last + 4) / 60)
    assert dec.period_estimate() == pytest.approx(TWO_PI / 60 / 200.0, rel=0.01)
