"""Tooth-wheel sensors (SPEC sections 1 and 3; thesis Paper VI eq. 8).

Segments are synthetic: the exact angle and speed of theta(t) = th0 + w0 t + a t^2/2 at
both ends of each segment, state index 0/1 (engine) or 2/3 (ABS wheel).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from powertrain_sim.plant import Segment, steady_state
from backlash_common.road import RoadLoad, RoadParams
from powertrain_sim.scenarios import OpenLoopTorque, tip_in
from powertrain_sim.sensors import ToothWheel, ToothWheelConfig, abs_wheel, engine_wheel
from powertrain_sim.simulate import simulate

TWO_PI = 2 * math.pi
T0_NS = 7_000_123  # arbitrary start of the synthetic trajectory (ns), off any grid


def drive(wheel, th0, w0, acc, seconds, seg_dt=1e-3, index=0, t0_ns=T0_NS):
    """Feed theta(t) = th0 + w0 t + acc t^2/2 in segments of seg_dt; return the stamps."""
    n = int(math.ceil(seconds / seg_dt - 1e-9))
    seg_ns = int(round(seg_dt * 1e9))
    stamps = []

    def state(t):
        x = [0.0] * (index + 2)
        x[index] = th0 + w0 * t + 0.5 * acc * t * t
        x[index + 1] = w0 + acc * t
        return x

    for k in range(n):
        ta = k * seg_dt
        tb = min((k + 1) * seg_dt, seconds)
        wheel.on_segment(Segment(t0_ns + k * seg_ns, tb - ta, state(ta), state(tb)))
        stamps.extend(wheel.drain())
    return np.array(stamps, dtype=np.int64)


def flank_crossings(teeth, missing, th0, w0, acc, seconds):
    """Analytic edge times (s) and flank indices m: theta(t) = 2 pi m / teeth."""
    th1 = th0 + w0 * seconds + 0.5 * acc * seconds ** 2
    out = []
    lo, hi = sorted((th0, th1))
    for m in range(math.floor(lo * teeth / TWO_PI) - 1, math.ceil(hi * teeth / TWO_PI) + 2):
        if m % teeth >= teeth - missing:
            continue
        target = TWO_PI * m / teeth
        if acc == 0:
            t = (target - th0) / w0
        else:
            disc = w0 * w0 + 2 * acc * (target - th0)
            if disc < 0:
                continue
            t = (-w0 + math.copysign(math.sqrt(disc), w0)) / acc if w0 != 0 else math.sqrt(disc) / acc
        if 0 < t <= seconds:
            out.append((t, m))
    out.sort()
    return np.array([t for t, _ in out]), np.array([m for _, m in out])


def expected_stamps(times_s, res_ns, t0_ns=T0_NS):
    exact = t0_ns + times_s * 1e9
    stamps = np.floor(exact).astype(np.int64)
    if res_ns > 1:
        stamps -= stamps % res_ns
    return exact, stamps


def assert_stamps(got, exact, want, res_ns):
    assert len(got) == len(want)
    bad = got != want
    if np.any(bad):
        # only admissible where the exact time lies within 1e-3 ns of a quantisation step
        q = max(res_ns, 1)
        near = np.abs(exact[bad] / q - np.round(exact[bad] / q)) * q < 1e-3
        assert np.all(near), (got[bad][:5], want[bad][:5])


# ----------------------------------------------------------------- 60-2 engine wheel
def test_engine_60_2_constant_speed(ref_vehicle):
    """w = 100 rad/s: tooth period 2 pi/60/100 = 1.0472 ms; 3 revolutions from just before
    tooth 0 give 3 * 58 = 174 edges; stamps floor(t / 2 us) * 2 us."""
    wheel = engine_wheel(ref_vehicle)
    assert wheel.res_ns == 2000
    w, th0 = 100.0, -1e-3
    seconds = (3 * TWO_PI - 0.5 * TWO_PI / 60 - th0) / w
    got = drive(wheel, th0, w, 0.0, seconds)
    times, m = flank_crossings(60, 2, th0, w, 0.0, seconds)
    assert len(times) == 174 and m[0] == 0 and m[-1] == 177
    exact, want = expected_stamps(times, 2000)
    assert_stamps(got, exact, want, 2000)
    assert np.all(got % 2000 == 0)
    assert wheel.edge_count == 174
    # per revolution: 58 edges; edge 57 -> next edge 0 spans 3 tooth periods
    period = TWO_PI / 60 / w
    d = np.diff(got) * 1e-9
    gaps = np.flatnonzero(d > 2 * period)
    assert list(gaps) == [57, 57 + 58]
    assert np.allclose(d[gaps], 3 * period, atol=2.001e-6)
    normal = np.delete(d, gaps)
    assert np.allclose(normal, period, atol=2.001e-6)


def test_engine_gap_exact_without_quantisation():
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    w = 150.0
    got = drive(wheel, -1e-3, w, 0.0, 2 * TWO_PI / w)
    period_ns = TWO_PI / 60 / w * 1e9
    d = np.diff(got)
    assert len(got) == 116
    # stamps floor to whole ns: differences exact to +-1 ns
    assert abs(d[57] - 3 * period_ns) <= 1.0
    assert np.all(np.abs(np.delete(d, 57) - period_ns) <= 1.0)


def test_abs_wheel_48_teeth(ref_vehicle):
    wheel = abs_wheel(ref_vehicle)
    assert wheel.index == 2 and wheel.teeth == 48 and wheel.missing == 0
    w = 15.0  # 5 m/s / 0.33 m
    seconds = (2 * TWO_PI - 0.5 * TWO_PI / 48 + 1e-3) / w
    got = drive(wheel, -1e-3, w, 0.0, seconds, index=2)
    assert len(got) == 96
    times, _ = flank_crossings(48, 0, -1e-3, w, 0.0, seconds)
    exact, want = expected_stamps(times, 2000)
    assert_stamps(got, exact, want, 2000)
    assert np.allclose(np.diff(got) * 1e-9, TWO_PI / 48 / w, atol=2.001e-6)


@pytest.mark.parametrize('w0,acc,seg_dt', [(50.0, 400.0, 1e-3), (200.0, -300.0, 1e-3),
                                           (30.0, 1500.0, 1e-2), (120.0, -100.0, 3.7e-3)])
def test_constant_acceleration_edge_times(w0, acc, seg_dt):
    """Edge at theta(t) = th0 + w0 t + a t^2/2 = 2 pi m/60:
    t = (-w0 + sqrt(w0^2 + 2 a (2 pi m/60 - th0)))/a; res 0 stamps floor to whole ns."""
    th0, seconds = 0.3, 0.2
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    got = drive(wheel, th0, w0, acc, seconds, seg_dt=seg_dt)
    times, m = flank_crossings(60, 2, th0, w0, acc, seconds)
    assert len(got) == len(times) > 50
    exact = T0_NS + times * 1e9
    err = exact - got
    assert np.all(err > -1e-3) and np.all(err < 1.0 + 1e-3)


def test_flank_on_segment_boundary_counted_once():
    # one tooth per millisecond: every segment boundary is (up to rounding) on a flank;
    # the half-open segments must neither lose nor duplicate an edge
    w = TWO_PI / 60 / 1e-3
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    got = drive(wheel, 0.0, w, 0.0, 0.1205)
    # flanks m = 1..120 (m = 0 at t = 0 belongs to the segment before), minus 58, 59,
    # 118, 119 -> 116 edges, about one per ms
    assert len(got) == 116
    assert np.all(np.diff(got) > 0)


@pytest.mark.parametrize('w', [100.0, -100.0])
def test_edge_at_segment_start_belongs_to_previous(w):
    # theta(0) = 0 exactly on flank 0: that edge is the previous segment's, not produced
    # here. Forward the first edge is flank 1 at (2 pi/60)/w; backward flanks -1, -2 are
    # the missing teeth 59, 58, so the first edge is flank -3 at 3 (2 pi/60)/|w|.
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    got = drive(wheel, 0.0, w, 0.0, 0.49 * TWO_PI / abs(w))   # 29.4 teeth
    first = (1 if w > 0 else 3) * TWO_PI / 60 / abs(w)
    assert abs(got[0] - (T0_NS + first * 1e9)) <= 1.0
    assert len(got) == (29 if w > 0 else 27)  # flanks 1..29 resp. -3..-29 (-1, -2 missing)


@pytest.mark.parametrize('direction', [1.0, -1.0])
def test_turning_point_inside_one_segment(direction):
    """theta = th_p + direction * (1000 (t - 0.5 ms)^2 - 1e-4) around flank 5: with
    direction -1 it rises to 1e-4 rad past the flank and turns back, with +1 it dips 1e-4
    below and turns. Both crossings, at 0.5 ms -+ sqrt(1e-4/1000) = 0.5 -+ 0.3162 ms, fall
    inside the single 1 ms segment."""
    th_f = TWO_PI * 5 / 60
    acc = direction * 2000.0
    tp = 0.5e-3
    th0 = th_f - direction * 1e-4 + 0.5 * acc * tp ** 2
    w0 = -acc * tp
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    got = drive(wheel, th0, w0, acc, 1e-3)
    dt = math.sqrt(1e-4 / 1000)
    want = T0_NS + np.array([tp - dt, tp + dt]) * 1e9
    assert len(got) == 2
    assert np.all(np.abs(got - want) <= 1.0)


# ----------------------------------------------------------------- imperfections
def test_position_error_pattern_fixed_per_tooth():
    cfg = ToothWheelConfig(position_error_std=0.003, seed=5)
    wheel = ToothWheel('wheel', 48, 0, 0.0, 0, cfg)
    w, th0 = 20.0, -0.02
    seconds = (3 * TWO_PI - 0.05) / w
    got = drive(wheel, th0, w, 0.0, seconds)
    assert len(got) == 3 * 48
    angle = th0 + w * (got - T0_NS) * 1e-9          # angle at each edge (exact to w * 1 ns)
    err = angle - TWO_PI * np.arange(len(got)) / 48
    pattern = err.reshape(3, 48)
    assert np.max(np.abs(pattern[1] - pattern[0])) < 1e-7
    assert np.max(np.abs(pattern[2] - pattern[0])) < 1e-7
    assert np.std(pattern[0]) > 0.001                 # the pattern is really there
    flanks = wheel.flank_angles - TWO_PI * np.arange(48) / 48
    assert np.allclose(pattern[0], flanks, atol=1e-7)


def test_position_error_std_over_many_teeth():
    # 4000 teeth, std 1e-4 rad (spacing 1.57e-3 rad, so no reordering): the sample std of
    # 4000 normals is within +-1.1 % (one sigma) of the requested value
    std = 1e-4
    wheel = ToothWheel('big', 4000, 0, 0.0, 0, ToothWheelConfig(position_error_std=std, seed=11))
    w, th0 = 100.0, -2e-4
    got = drive(wheel, th0, w, 0.0, (TWO_PI - 7e-4) / w)
    assert len(got) == 4000
    err = th0 + w * (got - T0_NS) * 1e-9 - TWO_PI * np.arange(4000) / 4000
    assert np.std(err) == pytest.approx(std, rel=0.06)
    assert abs(np.mean(err)) < 4 * std / math.sqrt(4000)


def test_sensor_seeding():
    def stamps(seed, jitter=0.0):
        cfg = ToothWheelConfig(position_error_std=0.002, jitter_std=jitter, seed=seed)
        return drive(ToothWheel('engine', 60, 2, 2e-6, 0, cfg), 0.01, 120.0, 50.0, 0.1)
    a, b, c = stamps(3), stamps(3), stamps(4)
    assert np.array_equal(a, b)
    assert len(a) == len(c) and not np.array_equal(a, c)
    j1, j2 = stamps(3, 1e-5), stamps(3, 1e-5)
    assert np.array_equal(j1, j2) and not np.array_equal(j1, a)


def test_jitter_changes_stamps_keeps_order():
    w, th0, seconds = 150.0, 0.01, 0.5
    clean = drive(ToothWheel('engine', 60, 2, 0.0, 0), th0, w, 0.0, seconds)
    jit = 5e-6
    noisy = drive(ToothWheel('engine', 60, 2, 0.0, 0, ToothWheelConfig(jitter_std=jit, seed=2)),
                  th0, w, 0.0, seconds)
    assert len(noisy) == len(clean) > 500
    d = (noisy - clean) * 1e-9
    assert np.mean(d != 0) > 0.99
    assert np.all(np.diff(noisy) >= 0)
    assert np.std(d) == pytest.approx(jit, rel=0.15)
    assert np.max(np.abs(d)) < 6 * jit
    # a jitter larger than the tooth period would reorder edges: stamps stay non-decreasing
    huge = drive(ToothWheel('engine', 60, 2, 2e-6, 0, ToothWheelConfig(jitter_std=2e-3, seed=2)),
                 th0, w, 0.0, seconds)
    assert len(huge) == len(clean)
    assert np.all(np.diff(huge) >= 0)
    assert np.all(huge % 2000 == 0)


# ----------------------------------------------------------------- direction
def test_backwards_rotation_produces_edges():
    w = -100.0
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    th0 = 1e-3
    seconds = (2 * TWO_PI - 0.5 * TWO_PI / 60) / abs(w)
    got = drive(wheel, th0, w, 0.0, seconds)
    assert len(got) == 2 * 58
    # crossing of flank m (m = 0, -1, -2, ...) at t = (th0 - 2 pi m/60)/|w|
    times, m = flank_crossings(60, 2, th0, w, 0.0, seconds)
    assert len(times) == 116 and m[0] == 0 and m[1] == -3  # -1, -2 are the missing 59, 58
    exact = T0_NS + times * 1e9
    assert np.all((exact - got > -1e-3) & (exact - got < 1 + 1e-3))


def test_reversal_gives_each_edge_twice():
    """theta = 0.05 + 10 t - 10 t^2: forward to 2.55 rad at t = 0.5 s, back to 0.05 at 1 s.
    Flanks m = 1..24 (2 pi 24/60 = 2.513 < 2.55) are crossed twice, at t and 1 - t."""
    wheel = ToothWheel('engine', 60, 2, 0.0, 0)
    got = drive(wheel, 0.05, 10.0, -20.0, 1.0, seg_dt=1.3e-3)  # turning point inside a segment
    assert len(got) == 48
    t = (got - T0_NS) * 1e-9
    assert np.allclose(t[:24] + t[::-1][:24], 1.0, atol=3e-9)
    assert np.all(t[:24] < 0.5) and np.all(t[24:] > 0.5)
    m = np.arange(1, 25)
    t_fwd = (10 - np.sqrt(100 - 40 * (TWO_PI * m / 60 - 0.05))) / 20
    assert np.allclose(t[:24], t_fwd, atol=1.5e-9)


def test_tooth_wheel_refuses_bad_counts():
    with pytest.raises(ValueError):
        ToothWheel('engine', 60, 58, 0.0, 0)
    with pytest.raises(ValueError):
        ToothWheel('engine', 2, 0, 0.0, 0)
    with pytest.raises(ValueError, match='position_error_std'):
        ToothWheelConfig(position_error_std=-1.0)
    with pytest.raises(ValueError, match='jitter_std'):
        ToothWheelConfig(jitter_std=math.nan)


# ----------------------------------------------------------------- full simulation
def test_simulated_edges_match_true_angles(ref_vehicle):
    """Over a tip-in the engine gives 58/(2 pi) * delta theta_m edges (+-3: one for the
    ends, two for the phase of the missing teeth), the ABS wheel 48/(2 pi) delta theta_l
    (+-1), and every engine edge lies at a true flank angle 2 pi m/60 with m mod 60 < 58."""
    v = ref_vehicle
    prof = tip_in(t0=0.3, duration=1.2)
    driver = OpenLoopTorque(v, RoadParams(), prof)
    rec = simulate(v, lambda t, s: driver(t), 1.2)
    x0, _ = steady_state(v, RoadLoad(RoadParams(), v.r_wheel, v.J_l), 5.0, -0.5)
    tr = rec.truth
    d_m = tr['theta_m'][-1] - x0[0]
    d_l = tr['theta_l'][-1] - x0[2]
    assert d_m > 100  # ~5-6 m/s * 12 / 0.33 * 1.2 s
    assert abs(len(rec.engine_edges_ns) - 58 / TWO_PI * d_m) <= 3
    assert abs(len(rec.wheel_edges_ns) - 48 / TWO_PI * d_l) <= 1
    e = rec.engine_edges_ns
    assert np.all(np.diff(e) > 0) and np.all(e % 2000 == 0)
    t = np.concatenate([[0.0], tr['t']])
    th = np.concatenate([[x0[0]], tr['theta_m']])
    z = np.interp(e * 1e-9 + 1e-6, t, th) * 60 / TWO_PI  # +1 us: half the 2 us truncation
    m = np.round(z)
    # interpolation (1 ms, |theta''| < 200 rad/s^2: 2.5e-5 rad) + 1 us * 200 rad/s
    assert np.max(np.abs(z - m)) < 0.01
    assert np.all(np.mod(m, 60) < 58)
    assert np.all(np.diff(m) == np.where(np.mod(m[:-1], 60) == 57, 3, 1))
