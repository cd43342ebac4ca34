"""The plant's per-mode propagation and event location (powertrain_sim.plant_modes) against hand-derived values."""
import math

import numpy as np
import pytest

from backlash_common.vehicle import default_vehicle
from powertrain_sim.model import BacklashModel, EngineMode, Mech, N_STATE, release_row
from powertrain_sim.plant_modes import ModeTable, hermite_first_crossing

V = default_vehicle()


def table() -> ModeTable:
    return ModeTable(V, BacklashModel.PHYSICAL, release_row(V, BacklashModel.PHYSICAL))


def test_hermite_crossing_of_a_straight_line_is_where_it_crosses():
    # g = -1 + 2 t on [0, 1]: value and slope at both ends; crosses at t = 0.5
    assert hermite_first_crossing(-1.0, 2.0, 1.0, 2.0, 1.0) == pytest.approx(0.5, abs=1e-11)
    # the same line over dt = 4 ms, slope 500 /s: at 2 ms
    assert hermite_first_crossing(-1.0, 500.0, 1.0, 500.0, 0.004) == pytest.approx(0.002, abs=1e-13)


def test_hermite_graze_counts_only_above_zero():
    # p(tau) = -1 + 4 tau - 4 tau^2 = -(2 tau - 1)^2 touches 0 at tau = 0.5: no crossing
    assert hermite_first_crossing(-1.0, 4.0, -1.0, -4.0, 1.0) is None
    # slopes 4.4: p = -1 + 4.4 tau - 4.4 tau^2 peaks at +0.1; first root (4.4 - sqrt(1.76)) / 8.8
    want = (4.4 - math.sqrt(4.4 ** 2 - 4 * 4.4)) / 8.8
    assert hermite_first_crossing(-1.0, 4.4, -1.0, -4.4, 1.0) == pytest.approx(want, abs=1e-11)


def test_stacked_matrix_gives_the_state_and_both_ends_events():
    t = table()
    rng = np.random.default_rng(1)
    for mech in Mech:
        for eng in EngineMode:
            r, n, far = t.stacked(mech, eng, 1_000_000)
            phi, gam = t.propagator(mech, eng, 1_000_000)
            evs, rows, offsets, _ = t.events[(mech, eng)]
            assert n == len(evs) == len(far)
            x, w = rng.normal(size=N_STATE), rng.normal(size=2)
            y = r @ np.concatenate([x, w, [1.0]])
            x1 = phi @ x + gam @ w
            np.testing.assert_allclose(y[:N_STATE], x1, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(y[N_STATE:N_STATE + n], rows @ x1 + offsets, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(y[N_STATE + n:], [e.value(x) for e in evs], rtol=1e-12, atol=1e-12)
    # the propagator over 1 ms is the matrix exponential's: the same as two 0.5 ms steps
    phi, gam = t.propagator(Mech.GAP, EngineMode.FREE, 1_000_000)
    p2, g2 = t.propagator(Mech.GAP, EngineMode.FREE, 500_000)
    np.testing.assert_allclose(phi, p2 @ p2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(gam, p2 @ g2 + g2, rtol=1e-10, atol=1e-12)


def test_first_event_lands_just_past_the_gap_closing():
    t = table()
    a = V.alpha
    # in the gap, theta_b 10 urad short of +alpha and the shaft relaxed (theta_d = theta_b), closing at
    # 0.02 rad/s (eq. 2.4: d theta_b/dt = d theta_d/dt = omega_m / i - omega_l): the contact about 0.5 ms ahead
    w_l = 5.0 / V.r_wheel
    x0 = np.array([V.i * (a - 1e-5), V.i * (w_l + 0.02), 0.0, w_l, 0.0, a - 1e-5])
    w = np.array([0.0, 0.0])
    dt = 0.001
    phi, gam = t.propagator(Mech.GAP, EngineMode.FREE, 1_000_000)
    hit = t.first_event(Mech.GAP, EngineMode.FREE, w, x0, phi @ x0 + gam @ w, dt)
    assert hit is not None
    s_ns, x_ev, ev = hit
    assert ev.kind == 'contact+'
    assert 450_000 < s_ns < 550_000
    assert x_ev[5] > a                                         # just past the boundary ...
    x_before = t.state_at(Mech.GAP, EngineMode.FREE, x0, w, (s_ns - 1) * 1e-9)
    assert x_before[5] <= a                                    # ... by at most one nanosecond
    # far from any boundary: no event
    x_mid = x0.copy()
    x_mid[5] = 0.0
    assert t.first_event(Mech.GAP, EngineMode.FREE, w, x_mid, phi @ x_mid + gam @ w, dt) is None
