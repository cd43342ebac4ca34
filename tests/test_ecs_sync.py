"""ECS-to-pulse time alignment (thesis Paper VI section 3.3): backlash_estimator.ecs_sync."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from backlash_estimator.dataset_io import load_dataset
from backlash_estimator.ecs_sync import (EdgeAngle, apply_offset, box_smoothed_angle,
                                         ecs_period, edge_angle, estimate_dataset_offset,
                                         estimate_ecs_offset, pulse_speed_model)
from powertrain_sim.generate import main as generate

PITCH = 2 * math.pi / 60


def wheel_edges(theta_fn, t_end, teeth=60, missing=2, dt=1e-5):
    """Edge instants of a tooth wheel whose angle is theta_fn(t) (increasing), by
    interpolating the inverse on a fine grid; teeth ``teeth-missing..teeth-1`` absent."""
    t = np.arange(0.0, t_end, dt)
    z = theta_fn(t) * teeth / (2 * math.pi)
    flanks = np.arange(math.ceil(z[0]), math.floor(z[-1]) + 1)
    flanks = flanks[(flanks % teeth) < teeth - missing]
    return np.interp(flanks, z, t), flanks


def speed_profile(t):
    """Engine speed (rad/s): 200 + 20 sin(2 pi 0.7 t) + 10 sin(2 pi 2.9 t)."""
    return 200 + 20 * np.sin(2 * np.pi * 0.7 * t) + 10 * np.sin(2 * np.pi * 2.9 * t)


def angle_profile(t):
    """Integral of speed_profile (rad)."""
    return (200 * t + 20 * (1 - np.cos(2 * np.pi * 0.7 * t)) / (2 * np.pi * 0.7)
            + 10 * (1 - np.cos(2 * np.pi * 2.9 * t)) / (2 * np.pi * 2.9))


@pytest.fixture(scope='module')
def synthetic_edges():
    edges, flanks = wheel_edges(angle_profile, 8.0)
    return edges, flanks


# ----------------------------------------------------------------- angle from edges
def test_edge_angle_counts_the_gap(synthetic_edges):
    edges, flanks = synthetic_edges
    a = edge_angle(edges, 60, 2)
    # every interval 1 pitch except 3 across each gap; angle = pitches from the first edge
    assert np.array_equal(a.pitches, np.diff(flanks))
    assert a.gaps == np.count_nonzero(np.diff(flanks) == 3) > 50
    assert a.lost == 0 and a.spurious == 0
    assert np.allclose(a.theta, (flanks - flanks[0]) * PITCH, atol=1e-12)


def test_edge_angle_lost_and_spurious_edges(synthetic_edges):
    edges, flanks = synthetic_edges
    bad = edges.copy()
    lost = [500, 501 + 300, 2000]         # single lost edges (one of them may sit by the gap)
    bad = np.delete(bad, lost)
    p = np.diff(bad)
    extra = [bad[1000] + 0.5 * p[1000],   # splits one tooth period in halves
             bad[1500] + 0.2 * p[1500],   # near the start of a period
             bad[2500] + 0.93 * p[2500]]  # near its end
    k_gap = int(np.flatnonzero(np.diff(bad) > 2.5 * np.median(np.diff(bad)))[10])
    extra.append(bad[k_gap] + 0.5 * (bad[k_gap + 1] - bad[k_gap]))  # 1.5 + 1.5 pitches in the gap
    bad = np.sort(np.concatenate([bad, extra]))
    a = edge_angle(bad, 60, 2)
    assert a.spurious == 4 and a.lost == 3
    kept = np.delete(edges, lost)
    assert np.array_equal(a.t, kept)
    # the angle at every kept edge is the clean one
    clean = edge_angle(edges, 60, 2)
    assert np.allclose(a.theta, np.interp(kept, clean.t, clean.theta), atol=1e-9)


def test_edge_angle_rejects_bad_input():
    with pytest.raises(ValueError, match='at least 3'):
        edge_angle(np.array([0.0, 1.0]), 60, 2)
    with pytest.raises(ValueError, match='strictly increasing'):
        edge_angle(np.array([0.0, 1.0, 1.0, 2.0]), 60, 2)
    with pytest.raises(ValueError, match='tooth wheel'):
        edge_angle(np.arange(10.0), 60, 58)


def test_box_smoothed_angle_of_linear_and_quadratic():
    t = np.linspace(0.0, 1.0, 101)
    lin = EdgeAngle(t, 3.0 * t, np.ones(100, int), 0, 0, 0)
    f = box_smoothed_angle(lin, 0.05)
    x = np.array([0.2, 0.5, 0.77])
    assert np.allclose(f(x), 3.0 * x, atol=1e-12)  # the mean of a line is its centre value
    quad = EdgeAngle(t, t ** 2, np.ones(100, int), 0, 0, 0)
    # mean of the linear interpolant of t^2 (step h = 0.01) over [x - w/2, x + w/2] with
    # w = 0.04 (whole steps, x on a knot): x^2 + w^2/12 + h^2/6 (interpolation excess)
    w, h = 0.04, 0.01
    assert np.allclose(box_smoothed_angle(quad, w)(np.array([0.3, 0.6])),
                       np.array([0.3, 0.6]) ** 2 + w ** 2 / 12 + h ** 2 / 6, atol=1e-12)


def test_interval_index_equals_the_binary_search():
    """The bucket index gives searchsorted(t, x, 'right') - 1 exactly: on the edges themselves,
    between them, on bucket boundaries, outside the span, on a wheel with a tooth gap and
    bursts of close edges, and for non-finite instants."""
    from backlash_estimator.ecs_sync import _IntervalIndex
    rng = np.random.default_rng(3)
    gaps = rng.exponential(1.0, 5000)
    gaps[::60] *= 3.0                       # a tooth gap every 60 edges
    gaps[100:400] *= 1e-3                   # a burst of edges 1000x closer than the rest
    t = np.cumsum(gaps)
    index = _IntervalIndex(t)
    span = t[-1] - t[0]
    bounds = t[0] + span * np.arange(2 * len(t) + 1) / (2 * len(t))     # the buckets' edges
    queries = np.concatenate([t, np.nextafter(t, -np.inf), np.nextafter(t, np.inf), bounds,
                              rng.uniform(t[0] - 5, t[-1] + 5, 20000), [t[0] - 1, t[-1] + 1]])
    assert np.array_equal(index(queries), np.searchsorted(t, queries, side='right') - 1)
    grid = queries[:4000].reshape(1000, 4)  # the shape the speed model asks for
    assert np.array_equal(index(grid), np.searchsorted(t, grid, side='right') - 1)
    odd = np.array([np.nan, np.inf, -np.inf, t[5]])
    assert np.array_equal(index(odd), np.searchsorted(t, odd, side='right') - 1)


def test_speed_model_slope_equals_two_evaluations(synthetic_edges):
    """The model's interleaved, blocked slope of the smoothed angle gives the very numbers of the
    two separate evaluations (the alignment's results must not move by a bit)."""
    from backlash_estimator import ecs_sync
    edges, _ = synthetic_edges
    f = box_smoothed_angle(edge_angle(edges, 60, 2), 0.002)
    y = np.sort(np.random.default_rng(1).uniform(edges[0] - 0.5, edges[-1] + 0.5, 3 * ecs_sync._CHUNK + 7))
    assert np.array_equal(f.slope(y, 0.0, 0.01, 0.01), (f(y + 0.0) - f(y - 0.01)) / 0.01)
    assert np.array_equal(f.slope(y, 0.0025, 0.0025, 0.005), (f(y + 0.0025) - f(y - 0.0025)) / 0.005)


def test_pulse_speed_models(synthetic_edges):
    edges, _ = synthetic_edges
    a = edge_angle(edges, 60, 2)
    x = np.linspace(1.0, 7.0, 500)
    inst, before, after = pulse_speed_model(a, 0.0, smoothing=0.004)
    assert before == after == pytest.approx(0.003)
    # central difference over 4 ms of a speed with 2.9 Hz content: error < w^2 w''/24 ~ 0.02
    assert np.max(np.abs(inst(x) - speed_profile(x))) < 0.05
    mean, before, after = pulse_speed_model(a, 0.01)
    assert (before, after) == pytest.approx((0.011, 0.001))
    exact = (angle_profile(x) - angle_profile(x - 0.01)) / 0.01
    assert np.max(np.abs(mean(x) - exact)) < 0.05


# ----------------------------------------------------------------- the offset fit
def synthetic_ecs(edges_range, shift, jitter, speed_window=0.0, seed=0, quantum=0.0):
    """ECS stamps on a clock ``shift`` s ahead; speed instantaneous or a window mean."""
    rng = np.random.default_rng(seed)
    t_true = np.arange(edges_range[0] + 0.05, edges_range[1] - 0.05, 0.01)
    if speed_window:
        s = (angle_profile(t_true) - angle_profile(t_true - speed_window)) / speed_window
    else:
        s = speed_profile(t_true)
    if quantum:
        s = np.round(s / quantum) * quantum
    return t_true + shift + jitter * rng.standard_normal(len(t_true)), s


@pytest.mark.parametrize('shift', [0.137, -0.42, 0.0])
def test_offset_synthetic_instantaneous(synthetic_edges, shift):
    edges, _ = synthetic_edges
    ecs_t, s = synthetic_ecs((edges[0], edges[-1]), shift, jitter=0.0005)
    r = estimate_ecs_offset(edges, 60, 2, ecs_t, s, speed_window=0.0)
    assert r.ok, r.reason
    assert r.offset == pytest.approx(-shift, abs=2e-4)
    assert r.ecs_clock_offset == pytest.approx(shift, abs=2e-4)
    assert r.speed_gain == pytest.approx(1.0, abs=1e-3) and r.n_used > 500
    assert r.residual_rms < 0.2 and r.contrast > 10


def test_offset_synthetic_window_mean_needs_the_window(synthetic_edges):
    """A speed averaged over the last 10 ms, quantised to 0.1 rad/s: with the right model the
    shift is found; taken as instantaneous the fit is as good but W/2 = 5 ms off."""
    edges, _ = synthetic_edges
    ecs_t, s = synthetic_ecs((edges[0], edges[-1]), 0.25, 0.0003, speed_window=0.01,
                             quantum=0.1)
    right = estimate_ecs_offset(edges, 60, 2, ecs_t, s, speed_window=0.01)
    assert right.ok and right.offset == pytest.approx(-0.25, abs=2e-4)
    wrong = estimate_ecs_offset(edges, 60, 2, ecs_t, s, speed_window=0.0)
    assert wrong.ok and wrong.offset == pytest.approx(-0.255, abs=3e-4)
    assert wrong.residual_rms == pytest.approx(right.residual_rms, rel=0.5)


def test_offset_refuses_what_it_cannot_fit(synthetic_edges):
    edges, _ = synthetic_edges
    ecs_t, s = synthetic_ecs((edges[0], edges[-1]), 0.1, 0.0)
    r = estimate_ecs_offset(edges, 60, 2, ecs_t, np.full_like(s, np.nan))
    assert not r.ok and 'no engine_speed' in r.reason and math.isnan(r.offset)
    r = estimate_ecs_offset(edges, 60, 2, ecs_t, None)
    assert not r.ok and 'no engine_speed' in r.reason
    r = estimate_ecs_offset(edges, 60, 2, ecs_t, np.full_like(s, 200.0))
    assert not r.ok and 'constant' in r.reason
    # speed logged in rpm
    r = estimate_ecs_offset(edges, 60, 2, ecs_t, s * 60 / (2 * math.pi))
    assert not r.ok and 'rpm' in r.reason
    assert r.speed_gain == pytest.approx(60 / (2 * math.pi), rel=0.01)
    # the true shift lies outside the search range
    ecs_far, s_far = synthetic_ecs((edges[0], edges[-1]), 0.6, 0.0)
    r = estimate_ecs_offset(edges, 60, 2, ecs_far, s_far, max_offset=0.3)
    assert not r.ok and 'edge of the search range' in r.reason
    # almost no overlap with the edges
    r = estimate_ecs_offset(edges, 60, 2, ecs_t[:20], s[:20])
    assert not r.ok and 'overlap' in r.reason
    # a flat speed with noise: no shift is better than another
    rng = np.random.default_rng(1)
    flat_edges, _ = wheel_edges(lambda t: 200 * t, 8.0)
    r = estimate_ecs_offset(flat_edges, 60, 2, ecs_t, 200 + 0.5 * rng.standard_normal(len(s)))
    assert not r.ok and ('not determined' in r.reason or 'poor fit' in r.reason)


def test_offset_rejects_malformed_input(synthetic_edges):
    edges, _ = synthetic_edges
    with pytest.raises(ValueError, match='one length'):
        estimate_ecs_offset(edges, 60, 2, np.arange(5.0), np.arange(4.0))
    with pytest.raises(ValueError, match='strictly increasing'):
        estimate_ecs_offset(edges, 60, 2, np.array([0.0, 1.0, 0.5]), np.ones(3))
    with pytest.raises(ValueError, match='max_offset'):
        estimate_ecs_offset(edges, 60, 2, np.arange(5.0), np.ones(5), max_offset=0.0)


def test_apply_offset_and_period():
    ecs = {'t': np.array([1.0, 1.01, 1.02]), 'engine_torque': np.array([1.0, 2.0, 3.0])}
    out = apply_offset(ecs, -0.137)
    assert np.allclose(out['t'], [0.863, 0.873, 0.883]) and ecs['t'][0] == 1.0
    assert out['engine_torque'] is not ecs['engine_torque']
    assert ecs_period(ecs['t']) == pytest.approx(0.01)
    with pytest.raises(ValueError):
        apply_offset(ecs, math.nan)


# ----------------------------------------------------------------- generated and external data
@pytest.fixture(scope='module')
def generated_137(tmp_path_factory):
    out = tmp_path_factory.mktemp('sync') / 'drive'
    assert generate([str(out), '--seconds', '20', '--ecs-clock-offset', '0.137',
                     '--ecs-jitter', '0.0005', '--seed', '3', '--quiet']) == 0
    return load_dataset(out)


def test_offset_on_generated_data(generated_137):
    ds = generated_137
    v = ds.vehicle
    r = estimate_ecs_offset(ds.engine_t, v.engine_teeth, v.engine_missing_teeth, ds.ecs['t'],
                            ds.ecs['engine_speed'])
    assert r.ok, r.reason
    assert r.ecs_clock_offset == pytest.approx(0.137, abs=1e-3)
    assert r.offset == pytest.approx(-0.137, abs=1e-4)
    assert r.edges.gaps > 500 and r.edges.lost == 0 and r.edges.spurious == 0
    assert estimate_dataset_offset(ds).offset == r.offset
    no_speed = dataclasses.replace(ds, has_engine_speed=False)
    assert 'no engine_speed' in estimate_dataset_offset(no_speed).reason
    # aligned, the ECS speed is the true mean omega_m over the last 10 ms period
    aligned = apply_offset(ds.ecs, r.offset)
    th = ds.truth['theta_m']
    true = (np.interp(aligned['t'], ds.truth['t'], th)
            - np.interp(aligned['t'] - 0.01, ds.truth['t'], th)) / 0.01
    sel = (aligned['t'] > 0.01) & (aligned['t'] < 19.9)
    assert np.sqrt(np.mean((true[sel] - aligned['engine_speed'][sel]) ** 2)) < 0.05


def truth_offset(ds, window):
    """Shift that best matches the ECS speed to the TRUE engine speed (window mean)."""
    tr = ds.truth
    t, s = ds.ecs['t'][100:-100], ds.ecs['engine_speed'][100:-100]

    def rms(o):
        m = (np.interp(t + o, tr['t'], tr['theta_m'])
             - np.interp(t + o - window, tr['t'], tr['theta_m'])) / window
        return np.sqrt(np.mean((m - s) ** 2))

    return minimize_scalar(rms, bounds=(-0.02, 0.02), method='bounded',
                           options={'xatol': 1e-7}).x


def test_offset_on_external_drive(external_drive_a):
    """The external ECS logs the mean speed over its last 10 ms period, quantised to
    0.1 rad/s, on the pulse clock (its truth: best shift ~0). With that model the pulse-based
    shift agrees with the truth-based one; read as an instantaneous speed it is 5 ms off."""
    ds = load_dataset(external_drive_a)
    v = ds.vehicle
    ref = truth_offset(ds, 0.01)
    assert abs(ref) < 2e-4
    mean = estimate_ecs_offset(ds.engine_t, v.engine_teeth, v.engine_missing_teeth,
                               ds.ecs['t'], ds.ecs['engine_speed'],
                               speed_window=ecs_period(ds.ecs['t']))
    assert mean.ok, mean.reason
    assert mean.offset == pytest.approx(ref, abs=3e-4)
    # lost and spurious edges were handled (the README: rare ones). Measured: 2 lost and
    # 6 spurious of the 93 010 edges; every spurious one dropped, and one missing-tooth gap per
    # revolution of the 60-2 wheel (58 edges): 1604
    e = mean.edges
    assert 1 <= e.spurious <= 20 and 1 <= e.lost <= 20, (e.spurious, e.lost)
    assert len(e.t) == len(ds.engine_t) - e.spurious
    assert e.gaps == pytest.approx((len(ds.engine_t) - e.spurious + e.lost) / 58, abs=2)
    inst = estimate_ecs_offset(ds.engine_t, v.engine_teeth, v.engine_missing_teeth,
                               ds.ecs['t'], ds.ecs['engine_speed'], speed_window=0.0)
    # the default model is the mean over one ECS period
    default = estimate_ecs_offset(ds.engine_t, v.engine_teeth, v.engine_missing_teeth,
                                  ds.ecs['t'], ds.ecs['engine_speed'])
    assert default.offset == pytest.approx(mean.offset, abs=1e-6)
    assert inst.ok and inst.offset == pytest.approx(ref - 0.005, abs=5e-4)
