"""The plots a person reads: every axis labelled with its unit, the window in the title.

Each plot function of backlash_controller.plots and powertrain_sim.plots is
called on a short real run; the figure it draws (its ``*_figure`` twin,
which the ``plot_*`` function saves) is checked with matplotlib: every
axes has a y label with a unit in brackets or parentheses, and an x label
with its unit -- its own or, for axes that share the x axis, the one of
the bottom axes, which matplotlib shows for all of them -- and the title
names the time window. The ``plot_*`` functions write a PNG and leave no
figure open.
"""
from __future__ import annotations

import re

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from backlash_common.vehicle import default_vehicle  # noqa: E402
from backlash_controller import plots as cplots  # noqa: E402
from backlash_controller.closed_loop import run_closed_loop, run_drive  # noqa: E402
from backlash_controller.config import load_law_params  # noqa: E402
from powertrain_sim import plots as pplots  # noqa: E402

V = default_vehicle()
LAWS = load_law_params()
UNIT = re.compile(r'[\[(][^\])]+[\])]')          # '[m/s$^2$]', '(rad)', '[0/1]', '[%]'
WINDOW = re.compile(r'\d+\.\d+ ?(-|to) ?\d+\.\d+ s')   # '20.70-23.50 s', '-0.20 to 2.50 s'


@pytest.fixture(scope='module')
def runs():
    """A tip-out on true states, a tip-in on estimates (4 s warm-up), an 8 s drive on estimates."""
    return {'true': run_closed_loop(V, 'pid_comp', LAWS, scenario='tip_out', after=1.0),
            'estimated': run_closed_loop(V, 'lq', LAWS, estimated=True, warmup=4.0, after=1.0),
            'drive': run_drive(V, 'lq', LAWS, estimated=True, seconds=8.0, seed=0)}


def _x_label(ax) -> str:
    """The x label that applies to ``ax``: its own, else the one shown for its shared x axis."""
    if ax.get_xlabel():
        return ax.get_xlabel()
    return next((s.get_xlabel() for s in ax.get_shared_x_axes().get_siblings(ax)
                 if s.get_xlabel() and s.xaxis.label.get_visible()), '')


def check_labels(fig, n_axes: int) -> str:
    """Every axes labelled with units; returns the title (suptitle) text."""
    axes = fig.get_axes()
    assert len(axes) == n_axes, [a.get_ylabel() for a in axes]
    for k, ax in enumerate(axes):
        y, x = ax.get_ylabel(), _x_label(ax)
        assert y and UNIT.search(y), f'axes {k}: y label {y!r} without a unit'
        assert x and UNIT.search(x), f'axes {k} ({y!r}): x label {x!r} without a unit'
    title = fig._suptitle.get_text() if fig._suptitle is not None else ''
    assert WINDOW.search(title), f'the title names no time window: {title!r}'
    return title


def _closed(fn, *args, **kw):
    """Call a plot_* function; it writes a PNG and leaves no figure open."""
    before = set(plt.get_fignums())
    path = fn(*args, **kw)
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and path.stat().st_size > 10_000
    assert set(plt.get_fignums()) == before, 'the figure was left open'
    return path


def test_loop_plot_true_states(runs, tmp_path):
    res = runs['true']
    fig = cplots.loop_figure(res, 'pid_comp (true states)')
    try:
        # acceleration, torque, angles, mode: no estimate, so no error axes
        title = check_labels(fig, 4)
    finally:
        plt.close(fig)
    assert 'pid_comp (true states)' in title and 'tip-out' in title and 'law: pid_comp' in title
    _closed(cplots.plot_loop, res, tmp_path / 'loop.png', 'pid_comp (true states)')


def test_loop_plot_estimated_has_an_error_axis(runs, tmp_path):
    res = runs['estimated']
    fig = cplots.loop_figure(res, 'lq (estimated states)')
    try:
        title = check_labels(fig, 5)
        angle, err = fig.get_axes()[2], fig.get_axes()[3]
        # the estimate's error on an axis of its own (mrad), not on the signal's (rad)
        assert 'rad' in angle.get_ylabel() and 'mrad' in err.get_ylabel()
        # the truth underneath (thick, light), the estimate on top (thin, opaque)
        lines = {ln.get_label(): ln for ln in angle.get_lines()}
        truth, est = lines['theta_d (true)'], lines['theta_d (estimate)']
        assert truth.get_linewidth() > 2 * est.get_linewidth() and truth.get_alpha() < 0.5
        assert angle.get_lines().index(truth) < angle.get_lines().index(est)
    finally:
        plt.close(fig)
    assert 'lq (estimated states)' in title and 'tip-in' in title and 'law: ' in title
    _closed(cplots.plot_loop, res, tmp_path / 'loop_est.png', 'lq (estimated states)')


def test_compare_plot(runs, tmp_path):
    results = [run_closed_loop(V, n, LAWS, after=1.0) for n in ('industrial', 'lq')]
    fig = cplots.compare_figure(results, ['industrial', 'lq'], 'every controller on tip_in (true states)')
    try:
        title = check_labels(fig, 2)
    finally:
        plt.close(fig)
    assert 'tip-in' in title and 'industrial, lq' in title
    _closed(cplots.plot_compare, results, ['industrial', 'lq'], tmp_path / 'cmp.png', 'tip_in')


def test_drive_plot_has_alpha_and_theta_d_error_axes(runs, tmp_path):
    res = runs['drive']
    fig = cplots.drive_figure(res, 'lq (estimated states) on an estimation drive (seed 0)')
    try:
        title = check_labels(fig, 6)
        ylabels = [a.get_ylabel() for a in fig.get_axes()]
        assert ylabels[2] == 'alpha [rad]' and ylabels[3] == 'error [%]' and ylabels[4] == 'error [mrad]'
    finally:
        plt.close(fig)
    assert '0.0-8.0 s' in title and 'law: industrial -> lq' in title
    _closed(cplots.plot_drive, res, tmp_path / 'drive.png', 'drive')


def test_manoeuvre_plot(tip_in_sim, tmp_path):
    v, rec = tip_in_sim
    from powertrain_sim.scenarios import tip_in
    prof = tip_in(t0=0.3, duration=1.5)
    args = (rec.truth, 0.3, prof.a_ref, (0.1, 1.1))
    fig = pplots.manoeuvre_figure(*args, title='Open-loop tip-in', metrics={'t_contact': 0.46})
    try:
        title = check_labels(fig, 3)
    finally:
        plt.close(fig)
    assert title.startswith('Open-loop tip-in') and 'step at t0 = 0.30 s' in title
    _closed(pplots.plot_manoeuvre, rec.truth, tmp_path / 'm.png', 0.3, prof.a_ref, (0.1, 1.1),
            title='Open-loop tip-in')
