"""ROS-free cores of the real-time graph: input checks, stream alignment, pulse batches,
timing logs and figures, CPU metering and the prefilter's sensor channel.

Modules: backlash_common.inputs and .timing, backlash_estimator.align and .channel,
powertrain_sim.streams and .procstat, backlash_controller.rt_figures. Synthetic data is
seeded; the sensor channel runs on the tip-in of the reference car through
powertrain_sim.simulate (as tests/test_prefilter.py does).
"""
from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from backlash_common.inputs import SEQ_MOD, SeqCounter, StampGate, check_torque
from backlash_common.timing import Stats, TimingLog, load_timing
from backlash_controller.rt_figures import fallback_after_takeover, timing_figures
from backlash_estimator.align import StreamAligner, hermite
from backlash_estimator.channel import SensorChannel
from backlash_estimator.prefilter import make_prefilter
from backlash_estimator.pulses import PulseDecoder
from powertrain_sim.procstat import CpuMeter, cpu_seconds
from powertrain_sim.streams import PulseBatcher, StreamConfig, stream_lead_ns

S = 1_000_000_000
MS = 1_000_000
US = 1_000
TWO_PI = 2 * math.pi


# ================================================================= inputs: StampGate
def test_stamp_gate_future_tolerance_against_node_clock():
    """A stamp up to the tolerance (0.5 s) ahead of the node clock passes, 1 ns more is
    rejected and counted under '<name>_stamp_future'."""
    g = StampGate('pedal', 0.5)
    now = 10 * S
    assert g.accept(now + S // 2, now)            # exactly now + 0.5 s: accepted
    assert g.last_ns == now + S // 2
    g2 = StampGate('pedal', 0.5)
    assert not g2.accept(now + S // 2 + 1, now)
    assert g2.counters == {'pedal_stamp_future': 1, 'pedal_stamp_backwards': 0}
    assert g2.last_ns == -1 and g2.rejected == 1
    # zero tolerance: a stamp at the clock passes, one after it does not
    g0 = StampGate('x', 0.0)
    assert g0.accept(now, now) and not g0.accept(now + 1, now)


def test_stamp_gate_far_future_stamp_does_not_block_later_ones():
    """The fixed bug: one message stamped 100 s ahead is rejected and NOT taken as the last
    stamp, so the following normal messages (1 ms apart, on time) all pass."""
    g = StampGate('engine_angle', 0.5)
    t = 1 * S
    assert g.accept(t, t)
    assert not g.accept(t + 100 * S, t + MS)      # corrupted stamp
    for k in range(2, 12):
        assert g.accept(t + k * MS, t + k * MS), k
    assert g.last_ns == t + 11 * MS
    assert g.counters == {'engine_angle_stamp_future': 1, 'engine_angle_stamp_backwards': 0}


def test_stamp_gate_backwards_and_equal_stamps():
    """Backwards is judged against the last accepted stamp; an equal stamp counts as
    backwards unless allow_equal (a re-sent command)."""
    g = StampGate('batch', 0.5)
    now = 5 * S
    assert g.accept(2 * S, now)
    assert not g.accept(2 * S - 1, now)            # 1 ns back
    assert not g.accept(2 * S, now)                # equal
    assert g.counters['batch_stamp_backwards'] == 2 and g.last_ns == 2 * S
    assert g.accept(2 * S + 1, now)
    ge = StampGate('request', 0.5, allow_equal=True)
    assert ge.accept(2 * S, now) and ge.accept(2 * S, now)
    assert not ge.accept(2 * S - 1, now)
    assert ge.counters == {'request_stamp_future': 0, 'request_stamp_backwards': 1}


@pytest.mark.parametrize('now', [None, 0, -5])
def test_stamp_gate_without_node_clock_skips_future_check(now):
    """A simulated clock that has not started (None, 0 or negative) cannot judge the
    future: any stamp passes that check (the backwards check still applies)."""
    g = StampGate('wheel_angle', 0.5)
    assert g.accept(10 ** 18, now)
    assert not g.accept(10 ** 18 - 1, now)
    assert g.counters == {'wheel_angle_stamp_future': 0, 'wheel_angle_stamp_backwards': 1}


@pytest.mark.parametrize('tol', [-0.1, math.nan, math.inf])
def test_stamp_gate_rejects_bad_tolerance(tol):
    """The future tolerance must be a finite number >= 0."""
    with pytest.raises(ValueError):
        StampGate('x', tol)


# ================================================================= inputs: SeqCounter
def test_seq_counter_steps_gaps_repeats():
    """+1 is normal; 2 -> 5 means 3 and 4 were lost (returns 2); a repeat or an older
    message counts as repeated and the count goes on from the newest one."""
    s = SeqCounter('batches')
    assert [s.push(k) for k in (0, 1, 2)] == [0, 0, 0]
    assert s.push(5) == 2 and s.lost == 2
    assert s.push(5) == 0                  # repeated
    assert s.push(3) == 0                  # reordered (older)
    assert s.last == 5
    assert s.push(6) == 0                  # +1 from the newest: no loss
    assert s.push(8) == 1
    assert s.counters == {'batches_lost': 3, 'batches_repeated': 2, 'batches_restarts': 0}


def test_seq_counter_restart_at_zero_and_wrap_at_2_32():
    """Counting from 0 again is a restart (not a loss); 2^32 - 1 -> 0 is the uint32 wrap
    (+1, not a loss, not a restart); 2^32 - 2 -> 1 across the wrap loses 2^32 - 1 and 0; a
    jump of restart_gap (1e5) or more forward is a restart."""
    s = SeqCounter('m')
    for k in range(1000, 1010):
        s.push(k)
    assert s.push(0) == 0 and s.counters['m_restarts'] == 1 and s.lost == 0
    assert s.push(1) == 0
    w = SeqCounter('w')
    for k in (SEQ_MOD - 3, SEQ_MOD - 2, SEQ_MOD - 1, 0, 1):
        assert w.push(k) == 0
    assert w.counters == {'w_lost': 0, 'w_repeated': 0, 'w_restarts': 0}
    w2 = SeqCounter('w2')
    w2.push(SEQ_MOD - 2)
    assert w2.push(1) == 2 and w2.lost == 2
    assert w2.push(SEQ_MOD + 2) == 0       # taken modulo 2^32: 2, the next one
    j = SeqCounter('j')
    j.push(10)
    assert j.push(10 + 100_000) == 0 and j.counters['j_restarts'] == 1 and j.lost == 0
    j.push(10 + 100_001)
    assert j.push(10 + 100_001 + 99_999) == 99_998   # just below the gap: loss


def test_seq_counter_restart_whose_first_message_was_lost():
    """The docstring: a step of restart_gap or more, *either way*, is a restarted publisher.
    A publisher at 2e6 restarts; its message 0 is lost on the bus, 1..4 arrive, 5 is lost,
    6 arrives: one restart, nothing repeated, one message (5) lost."""
    s = SeqCounter('m')
    for k in range(2_000_000 - 5, 2_000_000):
        s.push(k)
    for k in (1, 2, 3, 4, 6):
        s.push(k)
    assert s.counters == {'m_lost': 1, 'm_repeated': 0, 'm_restarts': 1}


# ================================================================= inputs: check_torque
def test_check_torque_used_clamped_rejected():
    """Range [-50, 300] Nm, margin 50 Nm: inside used as it is, up to 50 Nm outside clamped
    to the range, further or non-finite rejected (value None) with the reason."""
    lo, hi, m = -50.0, 300.0, 50.0
    for u in (lo, 0.0, 123.4, hi):
        c = check_torque(u, lo, hi, m)
        assert c.value == u and c.reason == ''
    for u, v in ((300.5, hi), (350.0, hi), (-50.1, lo), (-100.0, lo)):
        c = check_torque(u, lo, hi, m)
        assert c.value == v and c.reason == 'clamped', u
    for u in (350.001, -100.001, 1e300, -1e300):
        c = check_torque(u, lo, hi, m)
        assert c.value is None and c.reason == 'out_of_range', u
    for u in (math.nan, math.inf, -math.inf, None, 'abc'):
        c = check_torque(u, lo, hi, m)
        assert c.value is None and c.reason == 'nonfinite', u
    assert check_torque(np.float32(12.5), lo, hi, m).value == 12.5


# ================================================================= align: StreamAligner
def _collect(al, chunks):
    """Feed (which, stamps, theta, omega) chunks in order, pairing after each."""
    out = []
    for which, st, th, om in chunks:
        al.add(which, st, th, om)
        out.extend(al.pairs())
    return out


def test_aligner_exact_pairs_on_common_grid():
    """Both streams on the 1 ms grid, sent in chunks of different sizes (10 and 7 samples):
    every instant both cover, 0..199 ms, is paired once, in order, with the samples as they
    are (no interpolation)."""
    n = 200
    t = np.arange(n, dtype=np.int64) * MS
    th_m, om_m = np.arange(n) * 0.1, np.arange(n) * 2.0 + 1
    th_l, om_l = np.arange(n) * -0.03, np.arange(n) * 0.5 - 7
    chunks = []
    for i in range(0, n, 10):
        chunks.append((StreamAligner.ENGINE, t[i:i + 10], th_m[i:i + 10], om_m[i:i + 10]))
    for i in range(0, n, 7):
        chunks.append((StreamAligner.WHEEL, t[i:i + 7], th_l[i:i + 7], om_l[i:i + 7]))
    # interleave: engine chunk, wheel chunk, ...
    eng = [c for c in chunks if c[0] == StreamAligner.ENGINE]
    whl = [c for c in chunks if c[0] == StreamAligner.WHEEL]
    order = [c for pair in zip(eng, whl) for c in pair] + eng[len(whl):] + whl[len(eng):]
    al = StreamAligner(0.001)
    out = _collect(al, order)
    assert [p[0] for p in out] == t.tolist()
    arr = np.array(out)
    assert np.array_equal(arr[:, 1], th_m) and np.array_equal(arr[:, 2], om_m)
    assert np.array_equal(arr[:, 3], th_l) and np.array_equal(arr[:, 4], om_l)
    assert al.counters == {'pairs': n, 'interpolated': 0, 'gaps': 0, 'unpaired': 0,
                           'backwards': 0, 'overflow': 0}


def _f_m(t):
    """Engine: theta = 80 t + 0.5 sin(2 pi 5 t) (rad), omega its derivative."""
    w = TWO_PI * 5
    return 80 * t + 0.5 * np.sin(w * t), 80 + 0.5 * w * np.cos(w * t)


def _f_l(t):
    """Wheel: theta = 6 t + 0.2 sin(2 pi 7 t + 0.3) (rad), omega its derivative."""
    w = TWO_PI * 7
    return 6 * t + 0.2 * np.sin(w * t + 0.3), 6 + 0.2 * w * np.cos(w * t + 0.3)


def test_aligner_interpolates_jittered_stream_within_hermite_bound():
    """Engine on the 1 ms grid, wheel at k ms + 0.37 ms + U(-0.2, 0.2) ms: the wheel's pairs
    are interpolated. Cubic Hermite error <= h^4/384 max|theta''''|, with h <= 1.4 ms and
    max|theta''''| = 0.2 (14 pi)^4 = 7.49e5 rad/s^4: 7.5e-9 rad (a linear interpolation would
    err up to h^2/8 * 0.2 (14 pi)^2 = 9.5e-5 rad). The speed is interpolated linearly: error
    <= h^2/8 max|theta'''| = 2.45e-7 * 0.2 (14 pi)^3 = 4.2e-3 rad/s. The engine's values are
    its samples, exactly."""
    rng = np.random.default_rng(42)
    n = 1000
    te = np.arange(n, dtype=np.int64) * MS
    tw = (np.arange(n) * MS + 370 * US + rng.integers(-200 * US, 200 * US + 1, n)).astype(np.int64)
    th_m, om_m = _f_m(te * 1e-9)
    th_l, om_l = _f_l(tw * 1e-9)
    chunks = []
    for i in range(0, n, 10):
        chunks.append((StreamAligner.ENGINE, te[i:i + 10], th_m[i:i + 10], om_m[i:i + 10]))
        chunks.append((StreamAligner.WHEEL, tw[i:i + 10], th_l[i:i + 10], om_l[i:i + 10]))
    al = StreamAligner(0.001)
    out = _collect(al, chunks)
    tol = 1000   # the aligner's default 1 us
    expect = [k * MS for k in range(n) if k * MS >= max(te[0], tw[0]) - tol
              and k * MS <= min(te[-1], tw[-1]) + tol]
    stamps = [p[0] for p in out]
    assert stamps == expect and len(expect) > 990
    arr = np.array(out)
    tp = arr[:, 0] * 1e-9
    em, wm = _f_m(tp)
    el, wl = _f_l(tp)
    assert np.array_equal(arr[:, 1], em) and np.array_equal(arr[:, 2], wm)
    h = np.diff(tw).max() * 1e-9
    assert h <= 1.4e-3
    bound_th = h ** 4 / 384 * 0.2 * (14 * math.pi) ** 4
    bound_om = h ** 2 / 8 * 0.2 * (14 * math.pi) ** 3
    err_th = np.abs(arr[:, 3] - el).max()
    err_om = np.abs(arr[:, 4] - wl).max()
    assert err_th <= bound_th + 1e-13, (err_th, bound_th)
    assert err_om <= bound_om, (err_om, bound_om)
    assert bound_th < 7.6e-9
    assert al.counters['interpolated'] == len(out) and al.counters['pairs'] == len(out)


def test_aligner_gap_longer_than_max_gap_not_bridged():
    """Engine on the 1 ms grid 0..200 ms; wheel (theta = 3 t, omega = 3: Hermite exact) missing
    51..119 ms (a 70 ms interval between samples > max_gap 50 ms: 69 instants skipped, counted
    in 'gaps') and 151..179 ms (30 ms: bridged, 29 interpolated pairs)."""
    te = np.arange(201, dtype=np.int64) * MS
    kw = [k for k in range(201) if k <= 50 or 120 <= k <= 150 or k >= 180]
    tw = np.array(kw, dtype=np.int64) * MS
    al = StreamAligner(0.001, max_gap=0.05)
    al.add(StreamAligner.ENGINE, te, te * 1e-9, np.ones(len(te)))
    al.add(StreamAligner.WHEEL, tw, 3 * tw * 1e-9, np.full(len(tw), 3.0))
    out = al.pairs()
    got = [p[0] // MS for p in out]
    assert got == [k for k in range(201) if k <= 50 or k >= 120]
    assert al.counters['gaps'] == 69 and al.counters['interpolated'] == 29
    assert al.counters['unpaired'] == 0
    arr = np.array(out)
    assert np.allclose(arr[:, 3], 3 * arr[:, 0] * 1e-9, rtol=0, atol=1e-12)
    assert np.allclose(arr[:, 4], 3.0, rtol=0, atol=1e-12)


def test_aligner_buffer_bounded_when_one_stream_stalls():
    """The wheel stops after 10 samples; the engine sends 100 000 more (1 ms apart, 10 per
    message, pairing after each). Each deque holds at most max_buffer = 100 samples; the
    engine's overflow is 1 (its last paired sample) + 100 000 - 100 = 99 901. The whole run
    takes well under a second (a cost growing with the backlog would need ~5e8 steps).
    When the wheel resumes, pairing resumes at its next sample."""
    al = StreamAligner(0.001, max_buffer=100)
    t0 = np.arange(10, dtype=np.int64) * MS
    al.add(StreamAligner.ENGINE, t0, np.zeros(10), np.zeros(10))
    al.add(StreamAligner.WHEEL, t0, np.zeros(10), np.zeros(10))
    assert len(al.pairs()) == 10
    n = 100_000
    te = (np.arange(n, dtype=np.int64) + 10) * MS
    z = np.zeros(10)
    longest = 0
    for i in range(0, n, 10):
        al.add(StreamAligner.ENGINE, te[i:i + 10], z, z)
        assert al.pairs() == []
        longest = max(longest, len(al.streams[0]), len(al.streams[1]))
    # (bounded buffers keep the cost per message constant; how long it takes is no unit test's
    # business: make bench's graph benchmark, graph.json, measures the estimator nodes that use
    # the aligner -- cpu_cores_vehicle, pulse_to_state_latency_p99_ms)
    assert longest <= 100
    assert al.counters['overflow'] == 1 + n - 100
    # the wheel comes back at the engine's last sample: the old wheel sample (9 ms) and the
    # new one are 100 s apart, so only the last instant is paired; the 99 999 instants from
    # 10 ms on are skipped, each counted once (the engine's dropped samples: unpaired; the
    # rest of the wheel's gap: gaps)
    last = int(te[-1])
    al.add(StreamAligner.WHEEL, [last], [1.0], [0.0])
    out = al.pairs()
    assert [p[0] for p in out] == [last]
    assert al.counters['unpaired'] + al.counters['gaps'] == (last - 10 * MS) // MS == 99_999
    assert al.counters['unpaired'] == 99_900 and al.counters['gaps'] == 99


def test_aligner_backwards_samples_dropped():
    """Samples not after the previous one of their stream (within a message or across
    messages) are dropped and counted; the pairs stay in time order."""
    al = StreamAligner(0.001)
    al.add(StreamAligner.ENGINE, [1 * MS, 2 * MS, 3 * MS, 2 * MS, 3 * MS, 4 * MS], [1, 2, 3, -2, -3, 4],
           [0] * 6)
    assert al.counters['backwards'] == 2
    al.add(StreamAligner.ENGINE, [4 * MS, 5 * MS], [-4, 5], [0, 0])
    assert al.counters['backwards'] == 3
    al.add(StreamAligner.WHEEL, [1 * MS, 2 * MS, 3 * MS, 4 * MS, 5 * MS], [10, 20, 30, 40, 50], [0] * 5)
    out = al.pairs()
    assert [(p[0], p[1], p[3]) for p in out] == [(k * MS, k, 10 * k) for k in range(1, 6)]


def test_aligner_phased_grid_through_set_phase():
    """phased: nothing is paired before set_phase(t); then the 10 ms grid goes through
    t = 45.3 ms: pairs at 5.3, 15.3, ... ms (linear motion, Hermite exact: theta = 50 t and
    4 t); a later set_phase(0) is ignored."""
    al = StreamAligner(0.01, phased=True)
    t = np.arange(0, 101, dtype=np.int64) * MS
    al.add(StreamAligner.ENGINE, t, 50 * t * 1e-9, np.full(len(t), 50.0))
    al.add(StreamAligner.WHEEL, t, 4 * t * 1e-9, np.full(len(t), 4.0))
    assert al.pairs() == [] and al.counters['pairs'] == 0
    al.set_phase(45_300_000)
    out = al.pairs()
    assert [p[0] for p in out] == [5_300_000 + k * 10 * MS for k in range(10)]
    assert 45_300_000 in [p[0] for p in out]
    al.set_phase(0)
    t2 = np.arange(101, 201, dtype=np.int64) * MS
    al.add(StreamAligner.ENGINE, t2, 50 * t2 * 1e-9, np.full(len(t2), 50.0))
    al.add(StreamAligner.WHEEL, t2, 4 * t2 * 1e-9, np.full(len(t2), 4.0))
    out += al.pairs()
    assert [p[0] for p in out] == [5_300_000 + k * 10 * MS for k in range(20)]
    arr = np.array(out)
    assert np.allclose(arr[:, 1], 50 * arr[:, 0] * 1e-9, rtol=0, atol=1e-12)
    assert np.allclose(arr[:, 3], 4 * arr[:, 0] * 1e-9, rtol=0, atol=1e-12)


def test_hermite_exact_for_a_cubic():
    """theta(t) = 1.5 - 2 t + 40 t^2 - 700 t^3 on [t0, t0 + h]: the interpolant through angle
    and speed at both ends is the cubic itself."""
    def f(t):
        return 1.5 - 2 * t + 40 * t ** 2 - 700 * t ** 3

    def df(t):
        return -2 + 80 * t - 2100 * t ** 2

    t0, h = 0.013, 0.0021
    for u in np.linspace(0, 1, 11):
        got = hermite(u, h, f(t0), df(t0), f(t0 + h), df(t0 + h))
        assert got == pytest.approx(f(t0 + u * h), abs=1e-13)
    # and not for a quartic (the test above would pass for any exact-for-cubics formula)
    g = lambda t: t ** 4  # noqa: E731
    assert abs(hermite(0.5, 1.0, g(0), 0.0, g(1), 4.0) - g(0.5)) == pytest.approx(1 / 16)


def test_aligner_long_pause_of_both_streams_costs_bounded_work():
    """Both streams pause 10 s and resume with one sample each: the 10 000 instants between
    are skipped (counted in 'gaps'), but the work should not scale with the pause: the
    module promises a bounded cost per sample. Counted as calls of _value."""
    al = StreamAligner(0.001)
    t = np.arange(10, dtype=np.int64) * MS
    al.add(StreamAligner.ENGINE, t, np.zeros(10), np.zeros(10))
    al.add(StreamAligner.WHEEL, t, np.zeros(10), np.zeros(10))
    assert len(al.pairs()) == 10
    calls = [0]

    def counting(buf, tt):
        calls[0] += 1
        return StreamAligner._value(al, buf, tt)

    al._value = counting
    late = 9 * MS + 10 * S
    al.add(StreamAligner.ENGINE, [late], [1.0], [0.0])
    al.add(StreamAligner.WHEEL, [late], [1.0], [0.0])
    out = al.pairs()
    assert [p[0] for p in out] == [late]
    assert al.counters['gaps'] == 9999
    assert calls[0] <= 50, calls[0]


def test_aligner_interpolated_counts_pairs():
    """Both streams 0.3 / 0.4 ms off the 1 ms grid: all 98 pairs are interpolated, and the
    counter of interpolated pairs cannot exceed the pairs."""
    al = StreamAligner(0.001)
    ts = np.arange(1, 100, dtype=np.int64) * MS + 300 * US
    al.add(StreamAligner.ENGINE, ts, ts * 1e-9, np.ones(99))
    al.add(StreamAligner.WHEEL, ts + 100 * US, ts * 1e-9, np.ones(99))
    out = al.pairs()
    assert len(out) == 98
    assert al.counters['interpolated'] == al.counters['pairs'] == 98


# ================================================================= streams: PulseBatcher
@pytest.mark.parametrize('kwargs', [
    dict(batch_period=0.0), dict(batch_period=-0.01), dict(batch_period=math.nan),
    dict(offset=0.01), dict(offset=-0.011), dict(offset=math.inf),
    dict(jitter=0.005), dict(jitter=-1e-6), dict(jitter=math.nan),
    dict(drop_rate=1.0), dict(drop_rate=-0.01), dict(drop_rate=math.nan)])
def test_stream_config_validation(kwargs):
    """Period > 0, |offset| < period, 0 <= jitter < period / 2, 0 <= drop rate < 1."""
    with pytest.raises(ValueError):
        StreamConfig(**kwargs)


def test_stream_config_limits_accepted():
    """Just inside the limits is a valid configuration."""
    StreamConfig(0.01, offset=-0.0099, jitter=0.0049, drop_rate=0.999)
    StreamConfig(0.01, offset=0.0099, jitter=0.0)


def test_stream_lead_ns():
    """lead = max(max offset, 0) + max jitter, in whole ns rounded up: 0.37 + 0.2 ms = 570 us;
    negative offsets do not lead; aligned jitter-free streams: 0."""
    a = StreamConfig(0.01, 0.0, 2e-4)
    b = StreamConfig(0.01, 3.7e-4, 2e-4)
    assert stream_lead_ns([a, b]) == 570_000
    assert stream_lead_ns([StreamConfig(0.01, -3e-4, 1e-4), StreamConfig(0.01, 0.0, 0.0)]) == 100_000
    assert stream_lead_ns([StreamConfig(), StreamConfig()]) == 0
    assert stream_lead_ns([StreamConfig(0.01, 1.5e-9)]) == 2


def _edges(seed, seconds, extra=()):
    """Sorted unique edge stamps (ns): gaps uniform in 0.1..2 ms, plus ``extra``."""
    rng = np.random.default_rng(seed)
    e = np.cumsum(rng.integers(100 * US, 2 * MS, size=int(seconds * 1000)))
    e = np.unique(np.concatenate([e[e <= seconds * S], np.asarray(extra, dtype=np.int64)]))
    return e.astype(np.int64)


def _run_batcher(batcher, edges, seconds, step_ns):
    """Advance the plant in steps of step_ns; cut() gets the edges of each step."""
    out = []
    j = 0
    n = len(edges)
    for t in range(step_ns, int(seconds * S) + 1, step_ns):
        k = j
        while k < n and edges[k] <= t:
            k += 1
        for b in batcher.cut(t, edges[j:k].tolist()):
            out.append((t, b))
        j = k
    return out


def test_batcher_aligned_batches_end_on_grid():
    """Zero offset and jitter: batch k (from 1) is stamped k * 10 ms exactly, holds the edges
    in ((k-1) 10 ms, k 10 ms] (an edge exactly on 20 ms is in batch 2), edge_count the edges
    so far, seq k - 1."""
    edges = _edges(1, 1.0, extra=[20 * MS, 30 * MS + 1])
    out = _run_batcher(PulseBatcher(StreamConfig(0.01), 0), edges, 1.0, MS)
    assert len(out) == 100
    for k, (t, b) in enumerate(out, start=1):
        assert b.stamp_ns == k * 10 * MS and t == b.stamp_ns
        exp = edges[(edges > (k - 1) * 10 * MS) & (edges <= k * 10 * MS)].tolist()
        assert b.edges == exp
        assert b.edge_count == int(np.sum(edges <= k * 10 * MS))
        assert b.seq == k - 1 and not b.dropped
    assert 20 * MS in out[1][1].edges and 30 * MS + 1 in out[3][1].edges


def test_batcher_offset_and_jitter_stamps_causal_and_in_window():
    """Engine offset 0, wheel offset 0.37 ms, jitter 0.2 ms, lead 0.57 ms: every stamp <= the
    simulated time of its cut() (plant steps of 1 ms), stamps strictly increase, batch k lies
    in k 10 ms - lead + offset +- jitter, the jitter is drawn (std near 0.2/sqrt(3) = 0.115 ms),
    and every edge up to the last stamp is delivered once, in the batch it belongs to."""
    cfgs = (StreamConfig(0.01, 0.0, 2e-4, 0.0, seed=3), StreamConfig(0.01, 3.7e-4, 2e-4, 0.0, seed=4))
    lead = stream_lead_ns(cfgs)
    for cfg, seed in zip(cfgs, (5, 6)):
        edges = _edges(seed, 2.0)
        out = _run_batcher(PulseBatcher(cfg, lead), edges, 2.0, MS)
        assert len(out) == 200
        stamps = np.array([b.stamp_ns for _, b in out])
        assert all(b.stamp_ns <= t for t, b in out)
        assert np.all(np.diff(stamps) > 0)
        off, jit = int(round(cfg.offset * S)), int(round(cfg.jitter * S))
        nominal = np.arange(1, 201) * 10 * MS - lead + off
        dev = stamps - nominal
        assert np.all(np.abs(dev) <= jit)
        assert 0.09e-3 < np.std(dev) * 1e-9 < 0.14e-3
        prev = -1
        got = []
        for _, b in out:
            assert all(prev < e <= b.stamp_ns for e in b.edges)
            got.extend(b.edges)
            prev = b.stamp_ns
        assert got == edges[edges <= stamps[-1]].tolist()


def test_batcher_drops_seq_and_edge_count():
    """drop_rate 0.05 over 20 000 batches (plant period 10 ms): about 5 % lost (binomial std
    0.0015; +-0.008 is 5 std). seq counts every batch (lost ones included), so a SeqCounter at
    the receiver sees exactly the lost batches between delivered ones; edge_count is
    cumulative over all batches, so the delivered count jumps by the lost batches' edges."""
    cfg = StreamConfig(0.01, 0.0, 0.0, 0.05, seed=9)
    b = PulseBatcher(cfg, 0)
    edges = _edges(7, 200.0)
    out = [x for _, x in _run_batcher(b, edges, 200.0, 10 * MS)]
    n = len(out)
    assert n == 20_000
    lost = [x.dropped for x in out]
    assert b.dropped == sum(lost) and b.sent == n - sum(lost)
    assert abs(sum(lost) / n - 0.05) < 0.008
    assert [x.seq for x in out] == list(range(n))
    rx = SeqCounter('batches')
    count = 0           # receiver's last edge_count (0 before any edge)
    seen_lost_edges = 0
    for x in out:
        if x.dropped:
            continue
        rx.push(x.seq)
        seen_lost_edges += (x.edge_count - count) - len(x.edges)
        count = x.edge_count
    last_delivered = max(i for i, x in enumerate(out) if not x.dropped)
    dropped_before = [x for x in out[:last_delivered] if x.dropped]
    assert rx.lost == len(dropped_before) - _leading_drops(out)
    assert seen_lost_edges == sum(len(x.edges) for x in dropped_before)
    assert seen_lost_edges > 0
    assert out[-1].edge_count == int(np.sum(edges <= out[-1].stamp_ns))


def _leading_drops(out):
    """Batches lost before the first delivered one (a receiver cannot see them by seq)."""
    k = 0
    while out[k].dropped:
        k += 1
    return k


def test_batcher_same_seed_same_batches():
    """Same configuration and seed: identical batches; another seed: other stamps and losses."""
    edges = _edges(2, 1.0)
    runs = []
    for seed in (11, 11, 12):
        cfg = StreamConfig(0.01, 3.7e-4, 2e-4, 0.2, seed=seed)
        runs.append([(x.stamp_ns, tuple(x.edges), x.edge_count, x.seq, x.dropped)
                     for _, x in _run_batcher(PulseBatcher(cfg, 570_000), edges, 1.0, MS)])
    assert runs[0] == runs[1]
    assert [r[0] for r in runs[0]] != [r[0] for r in runs[2]]
    assert [r[4] for r in runs[0]] != [r[4] for r in runs[2]]


# ================================================================= timing: Stats, TimingLog
def test_stats_percentiles_and_cap_keeps_newest():
    """1..100: p50 = 50.5, p99 = 99 + 0.01 = 99.01 (linear between ranks). With cap 10 and
    1000, 2..25 added, the ring keeps the newest 10: 16..25 (p0 = 16, p50 = 20.5, oldest first);
    the count and the max see all samples. Before the ring wraps: exactly what was added."""
    s = Stats()
    for v in range(1, 101):
        s.add(float(v))
    assert s.percentile(50) == pytest.approx(50.5) and s.percentile(99) == pytest.approx(99.01)
    summ = s.summary('lat', scale=1e-3)
    assert summ == pytest.approx({'lat_p50': 0.0505, 'lat_p99': 0.09901, 'lat_max': 0.1, 'lat_count': 100})
    c = Stats(cap=10)
    c.add(1000.0)
    for v in range(2, 26):
        c.add(float(v))
    assert c.values == [float(v) for v in range(16, 26)]
    assert c.percentile(0) == 16 and c.percentile(50) == 20.5
    assert c.percentiles((0, 50, 100)) == [16.0, 20.5, 25.0]
    assert c.count == 25 and c.max == 1000.0
    d = Stats(cap=10)
    for v in (3.0, 1.0, 2.0):
        d.add(v)
    assert d.values == [3.0, 1.0, 2.0] and d.percentile(50) == 2.0
    for v in range(4, 11):                       # exactly full: 3, 1, 2, 4..10
        d.add(float(v))
    assert d.values == [3.0, 1.0, 2.0] + [float(v) for v in range(4, 11)]
    with pytest.raises(ValueError, match='cap'):
        Stats(cap=0)
    e = Stats()
    assert math.isnan(e.percentile(50))
    es = e.summary('x')
    assert math.isnan(es['x_p50']) and math.isnan(es['x_max']) and es['x_count'] == 0


def test_timing_log_disabled_without_folder(tmp_path, monkeypatch):
    """folder '': nothing kept, save() writes nothing and returns None."""
    monkeypatch.chdir(tmp_path)
    log = TimingLog('', 'plant')
    log.record('ecs', 1, 2, 3)
    assert not log.enabled and log.rows == {} and log.save() is None
    assert list(tmp_path.iterdir()) == []


def test_timing_log_save_and_load_round_trip(tmp_path, monkeypatch):
    """save() writes FOLDER/<name>_timing.npz (folder created); load_timing gives the same
    int64 rows (ns of 2023 are 1.7e18: exact), 'overflow' counts the rows past the cap, no
    temporary file is left. A save that fails half-way leaves the previous file intact."""
    folder = tmp_path / 'logs' / 'run1'
    log = TimingLog(str(folder), 'plant', cap=3)
    big = 1_700_000_000_123_456_789
    rows = [(0, big, big + 250_001), (1, big + 10 * MS, big + 10 * MS + 7),
            (2, big + 20 * MS, big + 20 * MS + 9)]
    for r in rows:
        log.record('ecs', *r)
    log.record('ecs', 3, 0, 0)               # past the cap
    log.record('request', 0, big + 900_000)
    path = log.save()
    assert path == folder / 'plant_timing.npz' and path.exists()
    assert sorted(p.name for p in folder.iterdir()) == ['plant_timing.npz']
    data = load_timing(path)
    assert set(data) == {'ecs', 'request', 'overflow'}
    assert data['ecs'].dtype == np.int64 and data['ecs'].tolist() == [list(r) for r in rows]
    assert data['request'].tolist() == [[0, big + 900_000]]
    assert data['overflow'].tolist() == [1]

    def broken(file, **arrays):
        with open(file, 'wb') as f:
            f.write(b'half a file')
        raise OSError('disk full')

    log.record('request', 1, big + 10_900_000)
    monkeypatch.setattr(np, 'savez', broken)
    with pytest.raises(OSError):
        log.save()
    monkeypatch.undo()
    assert load_timing(path)['request'].tolist() == [[0, big + 900_000]]


# ================================================================= rt_figures
EPOCH = 1_700_000_000_000_000_000   # a multiple of 1 ms


def _write_plant_log(folder, ecs, request, engine, wheel):
    np.savez(folder / 'plant_timing.npz', ecs=np.asarray(ecs, dtype=np.int64),
             request=np.asarray(request, dtype=np.int64), engine=np.asarray(engine, dtype=np.int64),
             wheel=np.asarray(wheel, dtype=np.int64), overflow=np.zeros(1, dtype=np.int64))


@pytest.fixture
def timing_folder(tmp_path):
    """ECS samples c = 0..5 every 10 ms, published 0.2, 0.5, 1.5, 0.3, 0.4, 0.6 ms after their
    stamp; requests 0.8, 2.0, (none), 12.0, 1.0, 0.5 ms after the publication. Pulse batches:
    engine at 10, 20, 30, 40 ms, wheel at 19.63, 29.63 ms; state messages covering 1..10,
    11..20, 21..29, 30..30 ms, published at 11, 22, 29.95, 31.5 ms (rows stored out of order)."""
    lags = [200, 500, 1500, 300, 400, 600]               # us
    ecs = [(c, EPOCH + c * 10 * MS, EPOCH + c * 10 * MS + lags[c] * US) for c in range(6)]
    reply = {0: 800, 1: 2000, 3: 12000, 4: 1000, 5: 500}  # us after publication
    req = [(c, ecs[c][2] + d * US) for c, d in reply.items()]
    engine = [(EPOCH + 10 * MS, EPOCH + 10_200 * US), (EPOCH + 20 * MS, EPOCH + 20_300 * US),
              (EPOCH + 30 * MS, EPOCH + 30_100 * US), (EPOCH + 40 * MS, EPOCH + 40_100 * US)]
    wheel = [(EPOCH + 19_630 * US, EPOCH + 19_800 * US), (EPOCH + 29_630 * US, EPOCH + 29_900 * US)]
    _write_plant_log(tmp_path, ecs, req, engine, wheel)
    state = [(EPOCH + 11 * MS, EPOCH + 20 * MS, EPOCH + 22 * MS),
             (EPOCH + 1 * MS, EPOCH + 10 * MS, EPOCH + 11 * MS),
             (EPOCH + 30 * MS, EPOCH + 30 * MS, EPOCH + 31_500 * US),
             (EPOCH + 21 * MS, EPOCH + 29 * MS, EPOCH + 29_950 * US)]
    np.savez(tmp_path / 'state_estimator_timing.npz', state=np.asarray(state, dtype=np.int64))
    return tmp_path


def test_timing_figures_hand_computed(timing_folder):
    """Whole run. plant lag max 1.5 ms, p99 = 0.6 + 0.95 (1.5 - 0.6) = 1.455 ms. Request
    latencies 0.8, 2.0, 12.0, 1.0, 0.5 ms: p50 1.0, p99 = 2.0 + 0.96 * 10 = 11.6, max 12.0;
    one missing (c = 2). Late: c = 2 (never came) and c = 3 (12.3 ms after its stamp, the
    next sample left at 10.4 ms); c = 5 has no next sample. Pulse -> state: engine 10 ms ->
    the state up to 10 ms, published 11 ms: 0.8 ms; 20 -> 22 - 20.3 = 1.7; 30 -> 31.5 - 30.1
    = 1.4; 40 ms: no state covers it (left out); wheel 19.63 ms -> its last grid instant 19 ms
    -> state up to 20 ms: 22 - 19.8 = 2.2; 29.63 -> 29 ms -> the state up to 29 ms (not the one
    up to 30 ms): 29.95 - 29.9 = 0.05. Sorted 0.05, 0.8, 1.4, 1.7, 2.2: p50 1.4,
    p99 = 1.7 + 0.96 * 0.5 = 2.18, max 2.2."""
    f = timing_figures(timing_folder)
    assert f['ecs_samples'] == 6 and f['window_s'] == pytest.approx([0.0, 0.05])
    assert f['plant_lag_max_ms'] == pytest.approx(1.5)
    assert f['plant_lag_p99_ms'] == pytest.approx(1.455)
    assert f['requests_answered'] == 5 and f['requests_missing'] == 1
    assert f['request_latency_p50_ms'] == pytest.approx(1.0)
    assert f['request_latency_p99_ms'] == pytest.approx(11.6)
    assert f['request_latency_max_ms'] == pytest.approx(12.0)
    assert f['late_requests'] == 2
    assert f['pulse_to_state_latency_p50_ms'] == pytest.approx(1.4)
    assert f['pulse_to_state_latency_p99_ms'] == pytest.approx(2.18)
    assert f['pulse_to_state_latency_max_ms'] == pytest.approx(2.2)


def test_timing_figures_window_and_missing_state_log(timing_folder):
    """Window 25..100 ms: ECS c = 3, 4, 5 (lag max 0.6 ms; latencies 12, 1, 0.5 ms; late: c = 3);
    pulse batches 29.63 (0.05 ms), 30 (1.4 ms) and 40 ms (not covered). Without the state
    estimator's log there is no pulse -> state figure."""
    f = timing_figures(timing_folder, t_from=0.025, t_to=0.1)
    assert f['ecs_samples'] == 3 and f['window_s'] == pytest.approx([0.025, 0.05])
    assert f['plant_lag_max_ms'] == pytest.approx(0.6)
    assert f['requests_missing'] == 0 and f['late_requests'] == 1
    assert f['request_latency_p50_ms'] == pytest.approx(1.0)
    assert f['request_latency_max_ms'] == pytest.approx(12.0)
    assert f['pulse_to_state_latency_p50_ms'] == pytest.approx(0.725)
    assert f['pulse_to_state_latency_max_ms'] == pytest.approx(1.4)
    (timing_folder / 'state_estimator_timing.npz').unlink()
    g = timing_figures(timing_folder)
    assert not any(k.startswith('pulse_to_state') for k in g)


def test_timing_figures_without_ecs_samples(tmp_path):
    """No ECS sample: nothing to measure against, an error."""
    _write_plant_log(tmp_path, np.zeros((0, 3)), np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)))
    with pytest.raises(ValueError):
        timing_figures(tmp_path)


def test_timing_figures_empty_window(timing_folder):
    """A window after the last ECS sample (1..2 s of a 0.05 s run): no samples to measure; the
    figures say so (or a clear error does), not numpy's reduction error."""
    try:
        f = timing_figures(timing_folder, t_from=1.0, t_to=2.0)
    except ValueError as e:
        assert 'zero-size' not in str(e), str(e)
    else:
        assert f['ecs_samples'] == 0 and f['window_s'][1] is None


def test_fallback_after_takeover():
    """The law takes over at its first period off the fallback (0.02 s; 0.01 s was 'lq' but on
    the fallback); from then on 2 periods are on the fallback, one switch '-> industrial'."""
    rows = [(0.00, 'industrial', 'track', 0.0, 10.0, False, ''),
            (0.01, 'lq', 'track', 0.0, 10.0, True, 'waiting for the estimate'),
            (0.02, 'lq', 'track', 0.1, 12.0, False, 'industrial -> lq'),
            (0.03, 'lq', 'track', 0.1, 12.0, True, 'lq -> industrial: estimate stale'),
            (0.04, 'lq', 'track', 0.1, 12.0, True, ''),
            (0.05, 'lq', 'track', 0.1, 12.0, False, 'industrial -> lq')]
    n, t, reasons = fallback_after_takeover(rows, 'lq')
    assert (n, t) == (2, 0.02)
    assert reasons == [(0.03, 'lq -> industrial: estimate stale')]
    assert fallback_after_takeover(rows, 'mpc') == (0, None, [])
    assert fallback_after_takeover(rows[:2], 'lq') == (0, None, [])


# ================================================================= procstat
def _busy(cpu_s):
    """Spin until this process has used cpu_s more CPU seconds."""
    t0 = time.process_time()
    x = 0
    while time.process_time() - t0 < cpu_s:
        x += 1
    return x


def _missing_pid():
    with open('/proc/sys/kernel/pid_max') as f:
        return int(f.read()) + 1          # above the largest pid the kernel gives


def test_cpu_seconds_grows_and_none_for_missing_pid():
    """0.3 s of busy work adds 0.3 s (+- a 10 ms tick) to this process's user + system time;
    a pid that cannot exist gives None."""
    c0 = cpu_seconds(os.getpid())
    _busy(0.3)
    c1 = cpu_seconds(os.getpid())
    assert c0 is not None and 0.25 < c1 - c0 < 0.5
    assert cpu_seconds(_missing_pid()) is None


def test_cpu_meter_cores():
    """Hand-made samples (wall, simulated, cpu): between simulated 0 and 2 s, a used 4 s in 4
    wall s: 1 core; b is gone at the last sample: measured over its own two (0.25 core: a vehicle side
    that ended its drive before the graph's last sample; left out, the HIL run missed its figure in CI),
    c in one sample only: left out. Between 0 and 1.5 s: a 0.5, b 0.25.
    Fewer than two samples in the window: an error. And measured: a busy process's cores
    times the wall time is the CPU time it used, at most one core; a missing one is not listed."""
    m = CpuMeter()
    m.samples = [(10.0, 0.0, {'a': 1.0, 'b': 2.0}), (12.0, 1.0, {'a': 2.0, 'b': 2.5}),
                 (14.0, 2.0, {'a': 5.0, 'c': 1.0})]
    assert m.cores(0.0, 2.0) == ({'a': 1.0, 'b': 0.25}, 4.0)
    assert m.cores(0.0, 1.5) == ({'a': 0.5, 'b': 0.25}, 2.0)
    with pytest.raises(ValueError):
        m.cores(1.5, 3.0)
    live = CpuMeter()
    pids = {'me': os.getpid(), 'gone': _missing_pid()}
    live.sample(pids, 0.0)
    _busy(0.3)
    live.sample(pids, 1.0)
    cores, wall = live.cores(0.0, 1.0)
    assert set(cores) == {'me'} and wall >= 0.25
    # cores x wall is the CPU time used (0.3 s +- ticks, whatever the machine's load);
    # one thread cannot use more than one core
    assert 0.25 < cores['me'] * wall < 0.5
    assert cores['me'] < 1.3


# ================================================================= channel: SensorChannel
@pytest.fixture(scope='module')
def tip_in_edges(tip_in_sim):
    """Tip-in of tests/test_prefilter.py (same sensors and seeds), 1.5 s."""
    return tip_in_sim


SENSORS = {'engine': (60, 2, 1e-3 / 3, 'theta_m', 'omega_m', 'engine_edges_ns'),
           'wheel': (48, 0, 1e-3, 'theta_l', 'omega_l', 'wheel_edges_ns')}


def _channel(sensor, v):
    teeth, missing, err = SENSORS[sensor][:3]
    return SensorChannel(teeth, missing, v.pulse_timer_resolution, sensor, {'tooth_error_std': err}, {})


def _feed(ch, edges, stamps):
    """Batches at the given stamps, edges in (previous stamp, stamp]; the returned samples."""
    outs = []
    prev = -1
    for s in stamps:
        e = edges[(edges > prev) & (edges <= s)].tolist()
        prev = s
        o = ch.push(e, int(s))
        outs.append(o)
    return outs


def _concat(outs):
    outs = [o for o in outs if o is not None]
    return (np.concatenate([o.stamps_ns for o in outs]), np.concatenate([o.theta for o in outs]),
            np.concatenate([o.omega for o in outs]))


@pytest.mark.parametrize('sensor', ['engine', 'wheel'])
def test_channel_samples_on_absolute_grid_once_in_order(tip_in_edges, sensor):
    """10 ms batches: every message holds the 1 ms grid instants in (previous stamp, stamp],
    ending at its stamp; across messages the instants run 1 ms apart, each once, to 1.5 s.
    The values are those of the offline chain (decoder on all edges, prefilter updated with
    the edges up to each instant before sampling it): exactly."""
    v, rec = tip_in_edges
    edges = getattr(rec, SENSORS[sensor][5])
    ch = _channel(sensor, v)
    stamps = np.arange(1, 151, dtype=np.int64) * 10 * MS
    outs = _feed(ch, edges, stamps)
    prev = 0
    for s, o in zip(stamps, outs):
        if o is not None:
            assert o.stamps_ns[-1] == s and np.all(o.stamps_ns > prev) and np.all(o.stamps_ns % MS == 0)
            assert len(o) == len(o.theta) == len(o.stale) and not any(o.stale)
        prev = s
    st, th, om = _concat(outs)
    assert np.all(np.diff(st) == MS) and st[-1] == 1500 * MS and st[0] < 50 * MS
    assert ch.counters == {'samples': len(st), 'samples_skipped': 0, 'teeth_rejected': 0, 'teeth_restarts': 0}
    # the offline chain (as tests/test_prefilter.py::_through_chain)
    teeth, missing, err = SENSORS[sensor][:3]
    dec = PulseDecoder(teeth, missing, timer_resolution=v.pulse_timer_resolution)
    pf = make_prefilter(teeth, missing, v.pulse_timer_resolution, err, sensor=sensor)
    dec_edges = dec.push(edges)
    ref = np.empty((len(st), 2))
    j = 0
    for k, tk in enumerate(st.tolist()):
        while j < len(dec_edges) and dec_edges[j][0] <= tk:
            pf.edge_ns(*dec_edges[j])
            j += 1
        pf.set_next_angle(dec.next_angle)
        ref[k] = pf.estimate_at(tk * 1e-9)[0][:2]
    assert np.allclose(th, ref[:, 0], rtol=0, atol=1e-9) and np.allclose(om, ref[:, 1], rtol=0, atol=1e-9)


@pytest.mark.parametrize('sensor,bound_th,bound_w', [('engine', 3.3e-4, 0.13), ('wheel', 1.3e-3, 0.075)])
def test_channel_tracks_truth(tip_in_edges, sensor, bound_th, bound_w):
    """Against the 1 kHz truth from 0.1 s, the decoded angle's constant offset removed: the
    bounds of tests/test_prefilter.py (measured there 2.2e-4 rad / 0.085 rad/s engine,
    8.6e-4 rad / 0.050 rad/s wheel, +50 %); the count-based angle alone errs by
    pitch/sqrt(12) = 0.030 / 0.038 rad."""
    v, rec = tip_in_edges
    _, _, _, kth, kom, kedges = SENSORS[sensor]
    ch = _channel(sensor, v)
    st, th, om = _concat(_feed(ch, getattr(rec, kedges), np.arange(1, 151, dtype=np.int64) * 10 * MS))
    tt = np.rint(rec.truth['t'] * 1e9).astype(np.int64)
    _, a, b = np.intersect1d(st, tt, return_indices=True)
    sel = tt[b] >= 100 * MS
    assert sel.sum() == 1401
    e = (rec.truth[kth][b] - th[a])[sel]
    rms_th = float(np.std(e))
    rms_w = math.sqrt(np.mean((rec.truth[kom][b] - om[a])[sel] ** 2))
    assert rms_th < bound_th and rms_w < bound_w, (rms_th, rms_w)


@pytest.mark.parametrize('sensor', ['engine', 'wheel'])
def test_channel_batching_does_not_change_samples(tip_in_edges, sensor):
    """The same edges in 1 ms batches, 10 ms batches and 10 ms batches stamped off the grid
    (PulseBatcher, offset 0.37 ms, jitter 0.2 ms, lead 0.57 ms) give the same samples at the
    same instants: the edges up to an instant are used before it, the later ones after."""
    v, rec = tip_in_edges
    edges = getattr(rec, SENSORS[sensor][5])
    st1, th1, om1 = _concat(_feed(_channel(sensor, v), edges, np.arange(1, 1501, dtype=np.int64) * MS))
    st10, th10, om10 = _concat(_feed(_channel(sensor, v), edges, np.arange(1, 151, dtype=np.int64) * 10 * MS))
    assert np.array_equal(st1, st10)
    assert np.allclose(th1, th10, rtol=0, atol=1e-9) and np.allclose(om1, om10, rtol=0, atol=1e-9)
    cfgs = (StreamConfig(0.01, 0.0, 2e-4, seed=1), StreamConfig(0.01, 3.7e-4, 2e-4, seed=2))
    cfg = cfgs[0] if sensor == 'engine' else cfgs[1]
    batches = [b for _, b in _run_batcher(PulseBatcher(cfg, stream_lead_ns(cfgs)), edges, 1.5, MS)]
    assert any(b.stamp_ns % MS for b in batches)
    ch = _channel(sensor, v)
    sj, tj, oj = _concat([ch.push(b.edges, b.stamp_ns) for b in batches])
    assert np.all(np.diff(sj) == MS) and np.all(sj % MS == 0)
    common, i1, ij = np.intersect1d(st1, sj, return_indices=True)
    assert len(common) == len(sj) and len(sj) > len(st1) - 10
    assert np.allclose(th1[i1], tj[ij], rtol=0, atol=1e-9)
    assert np.allclose(om1[i1], oj[ij], rtol=0, atol=1e-9)


def test_channel_long_pause_returns_at_most_max_samples(tip_in_edges):
    """After 0.5 s of 10 ms batches, one batch stamped 5 s later (no edges): 5000 grid
    instants are due, max_samples = 1000 come out (the newest: 4.501 .. 5.5 s, 1 ms apart,
    flagged stale), 4000 are counted as skipped."""
    v, rec = tip_in_edges
    ch = _channel('engine', v)
    _feed(ch, rec.engine_edges_ns, np.arange(1, 51, dtype=np.int64) * 10 * MS)
    n0 = ch.counters['samples']
    far = 500 * MS + 5 * S
    o = ch.push([], far)
    assert len(o) == 1000
    assert o.stamps_ns[0] == 4501 * MS and o.stamps_ns[-1] == far and np.all(np.diff(o.stamps_ns) == MS)
    assert ch.counters == {'samples': n0 + 1000, 'samples_skipped': 4000, 'teeth_rejected': 0, 'teeth_restarts': 0}
    assert all(o.stale) and o.time_since_edge > 4.9


def test_channel_predict_stale_never_goes_back(tip_in_edges):
    """predict_stale gives one sample flagged stale; asked for an instant before the last
    sample (300 ms, last 500 ms) it is moved just after it (500 ms + 1 ns); the grid then
    resumes after the prediction (501 ms ...; after a prediction at 505.5 ms: 506 ms ...).
    Before the prefilter is ready there is nothing to predict."""
    v, rec = tip_in_edges
    assert _channel('engine', v).predict_stale(10 * MS) is None
    ch = _channel('engine', v)
    outs = _feed(ch, rec.engine_edges_ns, np.arange(1, 51, dtype=np.int64) * 10 * MS)
    assert outs[-1].stamps_ns[-1] == 500 * MS
    p = ch.predict_stale(300 * MS)
    assert p.stamps_ns.tolist() == [500 * MS + 1] and p.stale == [True]
    assert len(p.theta) == len(p.omega) == len(p.accel) == 1 and p.covariance.shape == (3, 3)
    assert abs(p.theta[0] - outs[-1].theta[-1]) < 1e-3    # 1 ns after the last sample: continuous
    o = ch.push([], 510 * MS)
    assert o.stamps_ns.tolist() == [k * MS for k in range(501, 511)]
    p2 = ch.predict_stale(515_500_000)
    assert p2.stamps_ns.tolist() == [515_500_000]
    o2 = ch.push([], 520 * MS)
    assert o2.stamps_ns.tolist() == [k * MS for k in range(516, 521)]
    seq = ([500 * MS] + p.stamps_ns.tolist() + o.stamps_ns.tolist() + p2.stamps_ns.tolist()
           + o2.stamps_ns.tolist())
    assert all(b > a for a, b in zip(seq, seq[1:]))


# ----------------------------------------------------------------- RequestHorizon
def _pairs(*ms):
    return [(int(m * 1e6), 0.0, 0.0, 0.0, 0.0) for m in ms]


def test_request_horizon_holds_pairs_a_missing_request_could_change():
    """L_e = 10 ms, requests every 10 ms: with the newest request at 20 ms, a missing
    one is stamped >= 30 ms and changes u(t - L_e) from t = 40 ms on (40 ms included: the
    DelayLine takes the last request at or before t - L_e). Releasing the 40 ms pair (before)
    made a lockstep run depend on whether its request or its angles came first: a bag's
    replay with the requests delivered 3 messages late differed by 3.5e-5 rad."""
    from backlash_estimator.align import RequestHorizon
    h = RequestHorizon(delay=0.010, timeout=0.05)
    assert h.offer(_pairs(1), now=0.0) == []           # no request yet: nothing is final
    h.request(10_000_000)
    h.request(20_000_000)
    assert h.horizon_ns() == 40_000_000 - 1
    assert [p[0] for p in h.release(now=0.001)] == [1_000_000]
    out = h.offer(_pairs(39, 40, 41, 42), now=0.002)
    assert [p[0] for p in out] == [39_000_000]
    assert h.counters['waited'] == 4 and h.counters['held_max'] == 3
    h.request(30_000_000)                                # the request for 30 ms arrives
    assert [p[0] for p in h.release(now=0.003)] == [40_000_000, 41_000_000, 42_000_000]
    assert h.counters['released_on_timeout'] == 0


def test_request_horizon_releases_after_the_timeout_when_requests_stop():
    from backlash_estimator.align import RequestHorizon
    h = RequestHorizon(delay=0.010, timeout=0.05)
    h.request(0)
    h.request(10_000_000)
    assert h.offer(_pairs(35, 36), now=1.0) == []
    assert h.release(now=1.049) == []
    assert [p[0] for p in h.release(now=1.05)] == [35_000_000, 36_000_000]
    assert h.counters['released_on_timeout'] == 2
    # later pairs keep their order behind held ones
    assert h.offer(_pairs(37), now=2.0) == []
    h.request(40_000_000)
    assert [p[0] for p in h.offer(_pairs(38), now=2.001)] == [37_000_000, 38_000_000]


def test_request_horizon_bounds_its_buffer():
    from backlash_estimator.align import RequestHorizon
    h = RequestHorizon(delay=0.010, timeout=math.inf, max_held=3)
    h.request(0)
    out = h.offer(_pairs(100, 101, 102, 103, 104), now=0.0)
    assert [p[0] for p in out] == [100_000_000, 101_000_000]   # the oldest, beyond 3 held
    assert h.counters['released_on_overflow'] == 2
    assert h.release(now=1e9) == []                            # no timeout in lockstep
