"""Tooth angles from CAN pulse frames (backlash_estimator.counted_pulses; issue 11).

Hand-made frame sequences come from the analytic trajectory theta(t) = w0 t + a t^2 / 2:
flank m (angle 2 pi m / N, m mod N < N - missing) is crossed at t_m; a 1 ms pulse frame
carries the cumulative count of the edges so far and the stamp of the latest one, as the
sensor ECU sends them. The decoded angle of a stamped edge must be exactly 2 pi m / N minus a
constant. The end-to-end test runs the CAN plant on a virtual bus and decodes its frames.
"""
from __future__ import annotations

import math
import uuid

import can
import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from backlash_common.can_codec import FrameDecoder, PulseFrameStream, SensorTimer, load_dbc
from backlash_common.vehicle import default_vehicle
from backlash_estimator.counted_pulses import COUNTED_COUNTER_KEYS, CountedPulseDecoder
from backlash_estimator.prefilter import make_prefilter
from powertrain_sim.can_plant import CanPlant, EcuTimer

TWO_PI = 2 * math.pi
FRAME_NS = 1_000_000


def frames(teeth, missing, w0, acc, seconds, count0=0, m0=7, bits=None):
    """Pulse frames of an analytic run: lists of (count, stamp ns, flank index m) per frame with new edges.

    The run starts at flank ``m0`` (t = 0) and the count is ``count0`` there; ``bits`` wraps the count.
    """
    th1 = w0 * seconds + 0.5 * acc * seconds ** 2
    m = np.arange(m0, m0 + math.floor(th1 * teeth / TWO_PI) + 1)
    m = m[m % teeth < teeth - missing]
    d = TWO_PI * (m - m0) / teeth
    t = d / w0 if acc == 0 else (-w0 + np.sqrt(w0 * w0 + 2 * acc * d)) / acc
    t_ns = np.floor(t * 1e9).astype(np.int64) + 1      # every edge after t = 0
    out = []
    k = np.searchsorted(t_ns, np.arange(1, int(seconds * 1000) + 1) * FRAME_NS, side='right')
    last = 0
    for j in k:
        if j > last:
            c = count0 + j - 1
            out.append((c % (1 << bits) if bits else c, int(t_ns[j - 1]), int(m[j - 1])))
            last = j
    return out


def decode(dec, seq):
    """Push every frame; (stamp, angle, m) of the edges returned (m looked up by stamp)."""
    m_of = {s: m for _, s, m in seq}
    out = []
    for c, s, _ in seq:
        out += [(st, a, m_of[st]) for st, a in dec.push(c, s)]
    return out


def assert_exact(rows, teeth, offset=None):
    """Angles are 2 pi m / N minus one constant (a whole number of pitches)."""
    m = np.array([r[2] for r in rows])
    a = np.array([r[1] for r in rows])
    ref = TWO_PI * m / teeth
    off = ref[0] - a[0] if offset is None else offset
    assert np.allclose(a + off, ref, atol=1e-9, rtol=0)
    assert np.all(np.diff(a) > 0)
    return off


# --------------------------------------------------------------------------- hand-made sequences
def test_wheel_is_exact_from_the_first_frame_with_multi_edge_steps_and_the_16_bit_wrap():
    seq = frames(48, 0, w0=60.0, acc=400.0, seconds=1.0, count0=65536 - 300, bits=16)   # 0.5 .. 1.2 edges/ms
    steps = np.diff([c for c, _, _ in seq]) % 65536
    assert steps.max() >= 2 and min(c for c, _, _ in seq) < 300          # multi-edge frames; it wrapped
    dec = CountedPulseDecoder(48, 0, 'wheel', 1e-6)
    rows = decode(dec, seq)
    assert len(rows) == len(seq) and rows[0][1] == 0.0
    assert_exact(rows, 48)
    assert dec.counters['wraps'] == 1 and dec.counters['accepted'] == len(seq)
    assert set(dec.counters) == set(COUNTED_COUNTER_KEYS)
    # the same counts unwrapped give the same angles
    dec2 = CountedPulseDecoder(48, 0)
    rows2 = decode(dec2, frames(48, 0, 60.0, 400.0, 1.0, count0=65536 - 300))
    assert [r[1] for r in rows2] == [r[1] for r in rows] and dec2.counters['wraps'] == 1
    assert dec.next_angle == pytest.approx(rows[-1][1] + TWO_PI / 48)


def test_engine_syncs_at_idle_and_stays_exact_across_the_gap_at_high_speed():
    # 80 rad/s (740 edges/s: one edge per frame) accelerating at 1000 rad/s^2 to 880 rad/s (8 edges/ms)
    seq = frames(60, 2, w0=80.0, acc=1000.0, seconds=0.8, count0=65536 - 2000, m0=45, bits=16)
    dec = CountedPulseDecoder(60, 2, 'engine', 1e-6)
    rows = decode(dec, seq)
    c = dec.counters
    assert c['gaps_found'] >= 1 and c['resyncs'] == 0 and c['wraps'] == 1
    assert rows[0][2] % 60 == 0 and rows[0][1] == 0.0                   # synchronised on tooth 0
    # at most one revolution (+ the edges around the gap) before the phase is known
    assert 0 < c['waiting_for_sync'] <= 58 + 3
    assert c['waiting_for_sync'] + c['accepted'] == len(seq)
    assert_exact(rows, 60, offset=0.0 + TWO_PI * rows[0][2] / 60)
    # the fast part: several edges per frame, frames whose step crosses the gap
    m = np.array([r[2] for r in rows])
    steps = np.diff(m)
    assert steps.max() >= 8 + 2
    crossing = [(a, b) for a, b in zip(m, m[1:]) if b // 60 > a // 60 and b - a > 3]
    assert len(crossing) > 10
    # next_angle: the next real tooth (missing + 1 pitches after the tooth before the gap)
    dec3 = CountedPulseDecoder(60, 2)
    for cnt, s, mm in seq:
        out = dec3.push(cnt, s)
        if out and mm % 60 == 57:
            assert dec3.next_angle == pytest.approx(out[-1][1] + 3 * TWO_PI / 60)
        elif out:
            assert dec3.next_angle == pytest.approx(out[-1][1] + TWO_PI / 60)


def test_engine_at_high_speed_only_waits_for_sync_and_says_so():
    seq = frames(60, 2, w0=300.0, acc=0.0, seconds=0.5)                 # 2.8 edges per frame
    dec = CountedPulseDecoder(60, 2)
    assert decode(dec, seq) == [] and not dec.synchronised
    assert dec.counters['waiting_for_sync'] == len(seq) and dec.next_angle is None


@pytest.mark.parametrize('acc', [0.0, 300.0, -150.0])
def test_gap_found_under_speed_change(acc):
    seq = frames(60, 2, w0=70.0, acc=acc, seconds=0.25)
    dec = CountedPulseDecoder(60, 2)
    rows = decode(dec, seq)
    assert dec.counters['resyncs'] == 0 and dec.counters['gaps_found'] >= 2
    assert rows[0][2] % 60 == 0
    assert_exact(rows, 60)


@pytest.mark.parametrize('shift', [-1, +1])
def test_a_wrong_phase_is_detected_as_resync(shift):
    """From 0.1 s on the count is off by one (an edge lost, or a spurious one): the phase is wrong."""
    seq = frames(60, 2, w0=70.0, acc=0.0, seconds=0.8)                  # 650 edges/s
    t_err = 100 * FRAME_NS
    bad = [(c + (shift if s > t_err else 0), s, m) for c, s, m in seq]
    dec = CountedPulseDecoder(60, 2)
    rows = decode(dec, bad)
    c = dec.counters
    assert c['resyncs'] == 1 and c['gap_checks_ignored'] == dec.confirm - 1
    # before the error and (confirm = 3 contradicting checks, one or two per revolution of 90 ms at
    # 70 rad/s) 0.4 s after it the angles are exact
    before = [r for r in rows if r[0] <= t_err]
    after = [r for r in rows if r[0] > t_err + 400 * FRAME_NS]
    assert_exact(before, 60)
    assert_exact(after, 60)
    assert np.all(np.diff([r[1] for r in rows]) > 0)
    if shift == -1:          # the true gap is seen off the phase: re-anchored at once, nothing dropped
        assert c['waiting_for_sync'] + c['accepted'] + c['duplicates'] == len(seq) and c['gaps_found'] >= 4
    else:                    # the phase expects the gap where there is none: drops it until the next gap
        assert c['waiting_for_sync'] > 2


def test_an_isolated_stamp_error_does_not_move_the_phase():
    """The edge after the gap stamped 1.2 ms early (a sensor timer not converged yet) makes the gap
    check there misfire (the interval is 0.73 of a gap); the count is authoritative, so the phase
    stays and every other angle stays exact (before: the phase was dropped at once)."""
    seq = frames(60, 2, w0=70.0, acc=0.0, seconds=0.4)
    k = next(j for j in range(60, len(seq)) if seq[j][2] % 60 == 0)     # the first edge after a gap
    bad = list(seq)
    c, s, m = bad[k]
    bad[k] = (c, s - 1_200_000, m)
    dec = CountedPulseDecoder(60, 2)
    rows = decode(dec, bad)
    assert dec.counters['resyncs'] == 0 and dec.counters['gap_checks_ignored'] >= 1, dec.counters
    assert_exact([r for r in rows if r[0] != s - 1_200_000], 60)


def test_bad_frames_are_counted_and_dropped():
    dec = CountedPulseDecoder(48, 0)
    assert dec.push(100, 1_000_000) == [(1_000_000, 0.0)]
    assert dec.push(100, 2_000_000) == []                                # no new edge
    assert dec.push(99, 3_000_000) == []                                 # count went back
    assert dec.push(102, 500_000) == []                                  # stamp went back
    assert dec.push(1.5, 4_000_000) == [] and dec.push(103, None) == [] and dec.push(True, 5) == []
    assert dec.push(np.int64(104), np.int64(5_000_000)) == [(5_000_000, pytest.approx(4 * TWO_PI / 48))]
    c = dec.counters
    assert (c['duplicates'], c['count_backwards'], c['stamp_backwards'], c['invalid'], c['accepted']) == \
        (1, 1, 1, 3, 2)
    dec.reset()
    assert dec.push(7, 6_000_000) == [(6_000_000, 0.0)]                  # new reference
    with pytest.raises(ValueError):
        CountedPulseDecoder(60, 58)
    with pytest.raises(ValueError):
        CountedPulseDecoder(60, 2, gap_tolerance=0.6)


# --------------------------------------------------------------------------- end to end: CAN plant
SECONDS = 4.0
ECU_OFFSET_US = 2 ** 32 - 1_000_000          # the sensor ECU timer wraps 1 s into the run


@pytest.fixture(scope='module')
def can_run():
    """4 s of CAN plant from 1.5 m/s in first gear accelerating at 1 m/s^2 (engine 520 -> 1740 rpm).

    Per pulse frame name: (frame time ns, PulseEvent with the SensorTimer stamp, ideal stamp ns): the
    ideal stamp maps LastEdgeTime back with the plant's own ECU timer (exact within 1 us).
    """
    channel = f'test-counted-{uuid.uuid4().hex[:8]}'
    plant_bus = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    rx_bus = can.Bus(interface='virtual', channel=channel, receive_own_messages=False)
    ecu = EcuTimer(ECU_OFFSET_US, 0.0)
    plant = CanPlant(plant_bus, default_vehicle(), engine_timer=ecu, count_offset=(65536 - 1500, 65536 - 50),
                     v0=1.5, a0=1.0, keep_edges=True)
    decoder = FrameDecoder(load_dbc())
    streams = {'ENGINE_PULSES': PulseFrameStream(SensorTimer()), 'WHEEL_PULSES': PulseFrameStream(SensorTimer())}
    events = {name: [] for name in streams}
    try:
        plant.start()
        for _ in range(int(SECONDS * 1000)):
            plant.step()
            while (msg := rx_bus.recv(timeout=0)) is not None:
                msg.timestamp = plant.t_ns * 1e-9                # receive on simulated time
                frame = decoder.decode(msg)
                if frame is not None and frame.name in streams:
                    ev = streams[frame.name].update(frame)
                    if ev is not None:
                        raw = int(frame.signals['LastEdgeTime'])
                        ticks = raw if raw >= ECU_OFFSET_US else raw + 2 ** 32      # one wrap in the run
                        events[frame.name].append((plant.t_ns, ev, round(ecu.to_plant_ns(ticks))))
    finally:
        plant_bus.shutdown()
        rx_bus.shutdown()
    truth = np.array(plant.truth()[1])
    return plant, events, streams, truth


def _truth_spline(truth, col):
    return CubicHermiteSpline(truth[:, 0], truth[:, col], truth[:, col + 1])


def _decode_events(dec, evs, ideal=True):
    rows = []                                                    # (frame t ns, stamp ns, angle, next_angle)
    for t_frame, ev, ideal_ns in evs:
        for s, a in dec.push(ev.count, ideal_ns if ideal else ev.stamp_ns):
            rows.append((t_frame, s, a, dec.next_angle))
    return rows


def _angle_errors(rows, truth, col):
    stamps = np.array([r[1] for r in rows]) * 1e-9
    angles = np.array([r[2] for r in rows])
    ok = stamps > truth[0, 0]
    return angles[ok] - _truth_spline(truth, col)(stamps[ok])


@pytest.mark.parametrize('name, teeth, missing, col', [('ENGINE_PULSES', 60, 2, 1), ('WHEEL_PULSES', 48, 0, 3)])
def test_can_plant_frames_decode_to_the_true_angles(can_run, name, teeth, missing, col):
    plant, events, streams, truth = can_run
    pitch = TWO_PI / teeth
    dec = CountedPulseDecoder(teeth, missing, name, 1e-6)
    rows = _decode_events(dec, events[name])
    assert dec.counters['resyncs'] == 0 and streams[name].resyncs == 0
    err = _angle_errors(rows, truth, col)
    # one constant offset, a whole number of pitches (the edges sit on the teeth), within 1 % of a pitch
    assert np.ptp(err) < 0.01 * pitch
    assert abs(err[0] / pitch - round(err[0] / pitch)) < 0.01
    if missing:
        assert dec.counters['gaps_found'] > 10 and streams[name].unstamped > 1000   # multi-edge frames too
        assert dec.counters['waiting_for_sync'] <= 58 + 3
    # the same frames with the bridge's SensorTimer stamps: same angles; the stamps' clock error
    # (lower envelope, slow to converge at low edge rates) shows as an angle error of a fraction of a pitch
    dec_st = CountedPulseDecoder(teeth, missing, name, 1e-6)
    rows_st = _decode_events(dec_st, events[name], ideal=False)
    assert [r[2] for r in rows_st] == [r[2] for r in rows] and dec_st.counters == dec.counters
    err_st = _angle_errors(rows_st, truth, col)
    print(f'\n{name}: {len(rows)} stamped edges, angle error vs truth: ideal clock {np.ptp(err) / pitch:.4f} pitch '
          f'peak-to-peak, SensorTimer clock {np.max(np.abs(err_st - err[0])) / pitch:.3f} pitch max')
    assert np.max(np.abs(err_st - err[0])) < 0.5 * pitch


def _prefilter_rms(edges, teeth, missing, res, truth, col, t0, offset):
    """RMS and mean (rad) at 1 kHz of the prefilter angle fed with (ready t ns, stamp ns, angle, next) vs truth."""
    pf = make_prefilter(teeth, missing, res, sensor='engine')
    spline = _truth_spline(truth, col)
    i = 0
    err = []
    for k in range(int(t0 * 1000), int(SECONDS * 1000) + 1):
        t_ns = k * FRAME_NS
        while i < len(edges) and edges[i][0] <= t_ns:
            pf.edge_ns(edges[i][1], edges[i][2], edges[i][3])
            i += 1
        err.append(pf.theta_omega_at(t_ns * 1e-9)[0] + offset - float(spline(t_ns * 1e-9)))
    err = np.array(err)
    return float(np.sqrt(np.mean(err ** 2))), float(np.mean(err))


def test_prefilter_on_counted_sparse_edges_follows_as_well_as_on_every_edge(can_run):
    plant, events, _, truth = can_run
    pitch = TWO_PI / 60
    spline = _truth_spline(truth, 1)
    rows = _decode_events(CountedPulseDecoder(60, 2, 'engine', 1e-6), events['ENGINE_PULSES'])
    rows_st = _decode_events(CountedPulseDecoder(60, 2, 'engine', 1e-6), events['ENGINE_PULSES'], ideal=False)
    err = _angle_errors(rows, truth, 1)
    off_c = -round(float(np.median(err)) / pitch) * pitch        # whole pitches: decoded + off_c = true
    # every edge (keep_edges, plant time, 2 us stamps): the exact tooth angle of each from the truth
    e_ns = np.asarray(plant.edges['ENGINE_PULSES'], dtype=np.int64)
    e_ns = e_ns[e_ns * 1e-9 > truth[0, 0]]
    e_ang = np.round(spline(e_ns * 1e-9) / pitch) * pitch
    every = [(int(s), int(s), float(a), float(n)) for s, a, n in zip(e_ns, e_ang, np.append(e_ang[1:], 0.0))]
    every[-1] = every[-1][:3] + (None,)
    t0 = max(rows[0][1], every[0][1]) * 1e-9 + 0.2               # both synchronised and settled
    rms_c, bias_c = _prefilter_rms(rows, 60, 2, 1e-6, truth, 1, t0, off_c)
    rms_s, bias_s = _prefilter_rms(rows_st, 60, 2, 1e-6, truth, 1, t0, off_c)
    rms_e, bias_e = _prefilter_rms(every, 60, 2, 2e-6, truth, 1, t0, 0.0)
    stamped = len(rows) / len(e_ns)
    print(f'\nprefilter RMS angle error at 1 kHz over {t0:.2f}-{SECONDS:.0f} s (pitch {pitch:.4f} rad): '
          f'counted, stamped edges only ({100 * stamped:.0f} % of the edges), ideal clock {rms_c:.3e} rad '
          f'(mean {bias_c:.1e}); same with SensorTimer stamps {rms_s:.3e} rad (mean {bias_s:.1e}); '
          f'every edge {rms_e:.3e} rad (mean {bias_e:.1e}); counted / every {rms_c / rms_e:.2f}')
    assert stamped < 0.8
    assert rms_c <= 2.0 * rms_e
    assert rms_c < 0.01 * pitch


@pytest.mark.parametrize('name,since_s,bound_us', [('ENGINE_PULSES', 1.0, 20.0), ('WHEEL_PULSES', 2.0, 80.0)])
def test_can_plant_sensor_timer_stamps_settle_within_bounds(can_run, name, since_s, bound_us):
    """The SensorTimer stamps against the ideal ones (the plant's own ECU timer) on can_plant's frames:
    within ``bound_us`` once the timer has settled (``since_s``; the wheel's fewer edges per frame settle
    later). Measured (2026-12-25): engine max 632 / 7.0 / 1.8 us over 0-1 / 1-2 / 2-4 s, wheel
    962 / 43 / 67 us. The figures per span are printed."""
    _, events, streams, _ = can_run
    t = np.array([t_frame for t_frame, _, _ in events[name]]) * 1e-9
    err = np.array([ev.stamp_ns - ideal for _, ev, ideal in events[name]]) / 1000.0     # us
    spans = [(0.0, 1.0), (1.0, 2.0), (2.0, SECONDS + 1)]
    figures = ', '.join(f'{a:.0f}-{min(b, SECONDS):.0f} s max {np.max(np.abs(err[(t >= a) & (t < b)])):.1f} us'
                        for a, b in spans)
    late = getattr(streams[name].timer, 'late', None)
    print(f'\n{name}: SensorTimer stamp error vs the ECU timer: {figures}; late {late}')
    settled = err[t >= since_s]
    assert len(settled) >= 100, (name, len(settled))      # (measured: 2993 engine, 208 wheel stamps)
    assert np.max(np.abs(settled)) < bound_us, (name, figures)


# ============================================ SensorChannel with the sender's tooth indexes
def _channel_counted(teeth, missing):
    from backlash_estimator.channel import SensorChannel
    return SensorChannel(teeth, missing, 1e-6, 'engine' if missing else 'wheel', {}, {})


def test_channel_takes_tooth_indexes_angle_by_eq8_and_next_tooth_skips_the_gap():
    ch = _channel_counted(60, 2)
    ms = 1_000_000
    # teeth 55, 56, 57 then 60 (57 is the last before the gap: 58 and 59 are missing)
    dec = ch._counted([1 * ms, 2 * ms, 3 * ms], [55, 56, 57])
    assert [a for _, a in dec] == pytest.approx([TWO_PI * n / 60 for n in (55, 56, 57)], rel=1e-15)
    assert ch._counted_next == pytest.approx(TWO_PI * 60 / 60)
    dec = ch._counted([4 * ms], [61])
    assert ch._counted_next == pytest.approx(TWO_PI * 62 / 60)
    # not after the previous one: dropped and counted; a length mismatch drops the batch
    assert ch._counted([5 * ms], [61]) == [] and ch.counters['teeth_rejected'] == 1
    assert ch._counted([6 * ms, 7 * ms], [62]) == [] and ch.counters['teeth_rejected'] == 3
    # more than a revolution on: the sender restarted -> a restart item
    dec = ch._counted([8 * ms], [61 + 61])
    assert len(dec[0]) == 3


@pytest.mark.parametrize('teeth,missing', [(60, 2), (48, 0)])
def test_channel_on_counted_edges_tracks_as_well_as_on_every_edge(teeth, missing):
    """One stamped edge per 1 ms frame (the CAN bridge) vs every edge stamped (the topic plant).

    Analytic run w0 = 400 rad/s + 20 rad/s^2 (3.7 edges per ms on the 60-2 wheel, 3.1 on the
    48-tooth one), exact flanks: the counted channel's angle error on the 1 ms grid stays
    within 2x of the all-edge channel's (measured: equal, 2.3e-6 rad, the 1 us timer), and
    both below a tenth of a pitch after 0.2 s.
    """
    w0, acc, seconds = 400.0, 20.0, 1.0
    seq = frames(teeth, missing, w0, acc, seconds, m0=0)
    # all edges: the flank times of the same run
    th1 = w0 * seconds + 0.5 * acc * seconds ** 2
    m = np.arange(0, math.floor(th1 * teeth / TWO_PI) + 1)
    m = m[m % teeth < teeth - missing]
    d = TWO_PI * m / teeth
    t_all = np.floor((-w0 + np.sqrt(w0 * w0 + 2 * acc * d)) / acc * 1e9).astype(np.int64) + 1
    rms = {}
    for mode in ('counted', 'all'):
        ch = _channel_counted(teeth, missing)
        t_out, th_out = [], []
        for b in range(1, int(seconds * 100) + 1):
            lo, hi = (b - 1) * 10 * FRAME_NS, b * 10 * FRAME_NS
            if mode == 'counted':
                rows = [(s, mm) for _, s, mm in seq if lo < s <= hi]
                o = ch.push([s for s, _ in rows], hi, 0, [mm for _, mm in rows] or None)
            else:
                o = ch.push(t_all[(t_all > lo) & (t_all <= hi)].tolist(), hi)
            if o is not None:
                t_out += o.stamps_ns.tolist()
                th_out += o.theta.tolist()
        t = np.array(t_out) * 1e-9
        th = np.array(th_out)
        late = t > 0.2
        true = w0 * t + 0.5 * acc * t * t
        err = th[late] - true[late]
        err -= np.mean(err)     # the count-based angle has the constant of the first edge
        rms[mode] = float(np.sqrt(np.mean(err ** 2)))
    pitch = TWO_PI / teeth
    assert rms['all'] < 0.1 * pitch and rms['counted'] < 0.1 * pitch, rms
    assert rms['counted'] < 2.0 * rms['all'] + 1e-6, rms
