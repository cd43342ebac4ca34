"""Distance to the limit (backlash_controller.limit): closed-loop tip-ins against the optimal traverse."""
from __future__ import annotations

import pytest

from backlash_common.vehicle import default_vehicle

from backlash_controller.closed_loop import run_closed_loop
from backlash_controller.limit import IMPACT_STEP, LimitTable, add_limit_columns, plot_traverses, trace
from backlash_controller.ocp import impact_speed_for_jerk


def test_impact_bound_is_the_rounded_impact_speed_of_the_jerk():
    v = default_vehicle()
    t = LimitTable(v)
    # jerk = r (c + k w) omega / (J_l w), w = 10 ms: 35 m/s^3 -> 35 * 140 * 0.01 / (0.33 * 220) = 0.675 rad/s
    assert impact_speed_for_jerk(v, 35.0) == pytest.approx(35 * 140 * 0.01 / (0.33 * (120 + 1e4 * 0.01)))
    assert t.impact_bound(1.0, 35.0) == pytest.approx(0.68)
    assert t.impact_bound(1.0, 0.1) == 0.0                     # below half a step: the soft traverse
    b = t.impact_bound(1.0, 35.0)
    assert round(b / IMPACT_STEP) * IMPACT_STEP == pytest.approx(b, abs=1e-9)   # a multiple of the step
    assert t.impact_bound(1.0, 37.0) == pytest.approx(0.72)     # 0.714 rad/s: the next step up
    assert t.impact_bound(1.0, 35.0, 0.83) == pytest.approx(0.84)    # a faster impact than its jerk says
    assert t.impact_bound(1.0, 35.0, 0.1) == pytest.approx(0.68)


def test_no_feedback_law_beats_its_limit_and_rows_without_contact_get_none(tmp_path):
    v = default_vehicle()
    res = run_closed_loop(v, 'lq')
    m = res.metrics
    table = LimitTable(v)
    rows = [{'controller': 'lq', 'states': 'true', 'alpha_scale': 1.0, 'noise': 0.0, **m},
            {'controller': 'lq', 'states': 'true', 'alpha_scale': 2.0, 'noise': 0.0, 'contact_jerk': None,
             'time_to_contact': None, 'rise_time': None}]
    add_limit_columns(rows, table)
    lim = rows[0]['limit']
    assert lim['status'] == 'Solve_Succeeded' and lim['variant'] == 'jerk'
    assert lim['impact_speed_bound'] == table.impact_bound(1.0, m['contact_jerk'], m['impact_speed'])
    # the optimum may hit no slower than the law did, nor than its jerk allows (within half a step)
    w_jerk = impact_speed_for_jerk(v, m['contact_jerk'])
    assert max(w_jerk, m['impact_speed']) - IMPACT_STEP / 2 <= lim['impact_speed_bound'] \
        <= max(w_jerk, m['impact_speed']) + IMPACT_STEP / 2
    # the optimum (with the 10 ms engine delay) reaches contact and 0.9 a_ref sooner than the feedback law
    assert 1.0 < rows[0]['time_to_contact_over_limit'] < 3.0
    assert 1.0 < rows[0]['rise_time_over_limit'] < 3.0
    assert rows[0]['time_to_contact_over_limit'] == pytest.approx(m['time_to_contact'] / lim['time_to_contact'])
    assert rows[1]['limit'] is None and rows[1]['rise_time_over_limit'] is None
    # the same (alpha, bound) is solved once
    n = len(table.solved)
    assert table.limit(1.0, m['contact_jerk'], m['impact_speed']) is lim and len(table.solved) == n == 1
    png = tmp_path / 'limit.png'
    plot_traverses({'lq': trace(res, res.t0)}, table, png, rows)
    assert png.stat().st_size > 10_000
