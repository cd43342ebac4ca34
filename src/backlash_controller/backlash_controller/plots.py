"""Plots of closed-loop runs, like thesis Figs. 3.2, 3.5-3.6 and 5.2.

Each ``plot_*`` function writes a PNG and returns its path; the matching
``*_figure`` function builds the same figure and returns it (open: the
caller closes it). Conventions: every axis names its unit; the truth is
drawn thick and light underneath, the estimate thin and dark on top (so
both stay visible where they agree); an estimate's error has an axis of
its own; the title says what was run (law, states), on which manoeuvre or
drive, and which time window is shown.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import numpy as np

__all__ = ['plot_loop', 'plot_compare', 'plot_drive', 'loop_figure', 'compare_figure', 'drive_figure']

#: the truth under an estimate: thick and light; the estimate on top: thin and dark
TRUTH = dict(lw=3.0, alpha=0.35)
ESTIMATE = dict(lw=1.0)


def _mpl():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(fig, path, dpi: int) -> Path:
    """Write the PNG (its folder made) and close the figure; returns the path."""
    plt = _mpl()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path


def _laws(controllers: Sequence[str]) -> str:
    """The laws in the order they ran, repeats merged: 'industrial -> lq'."""
    seq: list = []
    for c in controllers:
        if not seq or seq[-1] != c:
            seq.append(c)
    return ' -> '.join(seq) if len(seq) <= 4 else ' -> '.join(seq[:2] + ['...'] + seq[-1:]) + \
        f' ({len(seq) - 1} changes)'


def _kind(res) -> str:
    """'tip-in' or 'tip-out' from the request against the acceleration before the step."""
    tr = res.truth
    before = tr['accel'][tr['t'] <= res.t0]
    a0 = float(before[-1]) if len(before) else 0.0
    return 'tip-in' if res.a_ref > a0 else 'tip-out'


def _theta_d_error_mrad(est: dict, truth: dict, sel) -> np.ndarray:
    """theta_d estimate - truth (mrad) at the estimate's instants ``sel``."""
    return 1e3 * (est['theta_d'][sel] - np.interp(est['t'][sel], truth['t'], truth['theta_d']))


def loop_figure(res, title: str = '', window: Optional[tuple] = None):
    """The figure of :func:`plot_loop` (open; the caller closes it)."""
    plt = _mpl()
    tr, st, est = res.truth, res.status, res.estimate
    t0 = res.t0
    lo, hi = window or (t0 - 0.3, float(tr['t'][-1]))
    sel = (tr['t'] >= lo) & (tr['t'] <= hi)
    ssel = (st['t'] >= lo) & (st['t'] <= hi)
    t = tr['t'][sel] - t0
    ts = st['t'][ssel] - t0
    n = 5 if est is not None else 4
    fig, axs = plt.subplots(n, 1, figsize=(8, 2.2 * n + 0.8), sharex=True)
    ax = list(axs)
    ax[0].plot(t, tr['accel'][sel], label='chassis acceleration')
    ax[0].plot(ts, st['a_ref'][ssel], '--', label='a_ref (pedal map)')
    ax[0].set_ylabel('acceleration [m/s$^2$]')
    ax[0].legend(loc='lower right', fontsize=8)
    ax[1].step(ts, st['u'][ssel], where='post', label='request u')
    ax[1].plot(t, tr['t_m'][sel], '--', label='delivered T_m')
    ax[1].set_ylabel('torque [Nm]')
    ax[1].legend(loc='lower right', fontsize=8)
    a = float(tr['alpha'][0])
    under = TRUTH if est is not None else {}     # light underneath only where an estimate lies on top
    ax[2].plot(t, tr['theta_d'][sel], color='C0', **under, label='theta_d (true)')
    ax[2].plot(t, tr['theta_b'][sel], color='C1', **under, label='theta_b (true)')
    for y in (-a, a):
        ax[2].axhline(y, color='grey', lw=0.6, ls='--')
    if est is not None:
        es = (est['t'] >= lo) & (est['t'] <= hi)
        te = est['t'][es] - t0
        ax[2].plot(te, est['theta_d'][es], color='k', **ESTIMATE, label='theta_d (estimate)')
        ax[2].plot(te, est['alpha'][es], color='C3', lw=0.8, ls=':', label='+-alpha_hat (in use)')
        ax[2].plot(te, -est['alpha'][es], color='C3', lw=0.8, ls=':')
        ax[3].plot(te, _theta_d_error_mrad(est, tr, es), color='k', lw=0.8, label='theta_d: estimate - true')
        ax[3].axhline(0.0, color='grey', lw=0.5)
        ax[3].set_ylabel('error [mrad]')
        ax[3].legend(loc='lower right', fontsize=8)
    ax[2].set_ylabel('angle [rad]')
    ax[2].legend(loc='best', fontsize=8, ncol=2, title=f'dashed: +-alpha (true, {a:.4f} rad)', title_fontsize=7)
    ax[-1].step(ts, st['backlash_mode'][ssel], where='post', label='backlash mode (1: gap law)')
    ax[-1].step(ts, st['fallback'][ssel] * 0.5, where='post', label='fallback to industrial (0.5)')
    ax[-1].set_ylabel('mode [0/1]')
    ax[-1].set_ylim(-0.1, 1.1)
    ax[-1].set_xlabel(f'time after the request step [s] (step at t0 = {t0:.2f} s)')
    ax[-1].legend(loc='upper right', fontsize=8)
    for x in ax:
        x.grid(True, alpha=0.3)
    m = res.metrics
    figs = []
    if m.get('rise_time') is not None:
        figs.append(f"rise {m['rise_time']:.3f} s")
    if m.get('contact_jerk') is not None:
        figs.append(f"contact jerk {m['contact_jerk']:.1f} m/s$^3$")
    laws = _laws(c for c, s in zip(st['controller'], ssel) if s)
    lines = [title.strip()] if title.strip() else []
    lines.append(f'{_kind(res)} to a_ref {res.a_ref:+.2f} m/s$^2$, {lo:.2f}-{hi:.2f} s '
                 f'(t0 {t0:.2f} s), law: {laws}')
    if figs:
        lines.append(', '.join(figs))
    fig.suptitle('\n'.join(lines), fontsize=10)
    fig.tight_layout()
    return fig


def plot_loop(res, path, title: str = '', window: Optional[tuple] = None) -> Path:
    """Acceleration, torque, theta_d / theta_b (and the estimate's error) and mode of one run
    (thesis Fig. 5.2); writes the PNG ``path`` and returns it.

    Parameters
    ----------
    res : LoopResult
        The run.
    path : path
        PNG to write.
    title : str
        First title line (e.g. the law and its states); the window, the manoeuvre and the
        laws that ran follow on the next.
    window : (float, float), optional
        Time window (s); default from 0.3 s before the manoeuvre to its end.
    """
    return _save(loop_figure(res, title, window), path, 110)


def compare_figure(results: Sequence, labels: Sequence[str], title: str = ''):
    """The figure of :func:`plot_compare` (open; the caller closes it)."""
    plt = _mpl()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6.3), sharex=True)
    ends = []
    for res, lab in zip(results, labels):
        tr, st = res.truth, res.status
        sel = (tr['t'] >= res.t0 - 0.2)
        ax[0].plot(tr['t'][sel] - res.t0, tr['accel'][sel], lw=1.0, label=lab)
        ss = st['t'] >= res.t0 - 0.2
        ax[1].step(st['t'][ss] - res.t0, st['u'][ss], where='post', lw=1.0, label=lab)
        ends.append(float(tr['t'][-1] - res.t0))
    if results:   # the request of the first run (the same scenario for all)
        st = results[0].status
        ss = st['t'] >= results[0].t0 - 0.2
        ax[0].step(st['t'][ss] - results[0].t0, st['a_ref'][ss], where='post', color='k', ls='--', lw=0.8,
                   label='a_ref')
    ax[0].set_ylabel('acceleration [m/s$^2$]')
    ax[1].set_ylabel('request u [Nm]')
    ax[1].set_xlabel('time after the request step [s]')
    ax[0].legend(fontsize=8)
    for x in ax:
        x.grid(True, alpha=0.3)
    lines = [title.strip()] if title.strip() else []
    if results:
        r0 = results[0]
        lines.append(f'{_kind(r0)} to a_ref {r0.a_ref:+.2f} m/s$^2$, -0.20 to {max(ends):.2f} s around '
                     f'the step at t0 = {r0.t0:.2f} s; {", ".join(labels)}')
    fig.suptitle('\n'.join(lines), fontsize=10)
    fig.tight_layout()
    return fig


def plot_compare(results: Sequence, labels: Sequence[str], path, title: str = '') -> Path:
    """Chassis acceleration and torque request of several runs over each other (Paper I Figs. 2-5);
    writes the PNG ``path`` and returns it."""
    return _save(compare_figure(results, labels, title), path, 110)


def drive_figure(res, title: str = ''):
    """The figure of :func:`plot_drive` (open; the caller closes it)."""
    plt = _mpl()
    tr, st, est = res.truth, res.status, res.estimate
    n = 6 if est is not None else 4
    fig, axs = plt.subplots(n, 1, figsize=(11, 1.9 * n + 1.2), sharex=True,
                            gridspec_kw={'height_ratios': [1.4, 1.4, 1] + [0.8] * (n - 3)})
    ax = list(axs)
    ax[0].plot(tr['t'], tr['accel'], lw=0.8, label='chassis acceleration')
    ax[0].step(st['t'], st['a_ref'], where='post', lw=0.8, ls='--', label='a_ref (pedal map)')
    for r in res.manoeuvres:
        if r.get('contact_jerk') is not None:
            ax[0].annotate(f"{r['contact_jerk']:.0f}", (r['t0'], 0.0), fontsize=7, color='C3',
                           xytext=(2, 8 if r['kind'] == 'tip_in' else -12), textcoords='offset points')
    ax[0].set_ylabel('acceleration [m/s$^2$]')
    ax[0].legend(loc='upper right', fontsize=8, title='red: contact jerk [m/s$^3$]', title_fontsize=7)
    ax[1].step(st['t'], st['u'], where='post', lw=0.8, label='request u')
    ax[1].plot(tr['t'], tr['t_m'], lw=0.8, label='delivered T_m')
    ax[1].set_ylabel('torque [Nm]')
    ax[1].legend(loc='upper right', fontsize=8)
    a = float(tr['alpha'][0])
    ax[2].plot(tr['t'], tr['alpha'], color='C2', **(TRUTH if est is not None else {}),
               label=f'true alpha ({a:.4f} rad)')
    if est is not None:
        ax[2].plot(est['t'], est['alpha'], color='k', **ESTIMATE, label='alpha in use (alpha_hat)')
        ax[3].plot(est['t'], 100.0 * (est['alpha'] - a) / a, color='k', lw=0.8,
                   label='alpha_hat: (alpha_hat - alpha) / alpha')
        ax[3].axhline(0.0, color='grey', lw=0.5)
        ax[3].set_ylabel('error [%]')
        ax[3].legend(loc='upper right', fontsize=8)
        ax[4].plot(est['t'], _theta_d_error_mrad(est, tr, slice(None)), color='k', lw=0.6,
                   label='theta_d: estimate - true')
        ax[4].axhline(0.0, color='grey', lw=0.5)
        ax[4].set_ylabel('error [mrad]')
        ax[4].legend(loc='lower right', fontsize=8)
    ax[2].set_ylabel('alpha [rad]')
    ax[2].legend(loc='lower right', fontsize=8)
    ax[-1].step(st['t'], st['backlash_mode'], where='post', lw=0.8, label='backlash mode (1: gap law)')
    ax[-1].step(st['t'], st['fallback'] * 0.5, where='post', lw=0.8, label='fallback to industrial (0.5)')
    ax[-1].set_ylabel('mode [0/1]')
    ax[-1].set_ylim(-0.1, 1.1)
    ax[-1].set_xlabel('time [s]')
    ax[-1].legend(loc='upper right', fontsize=8)
    for x in ax:
        x.grid(True, alpha=0.3)
    kinds = [r['kind'] for r in res.manoeuvres]
    lines = [title.strip()] if title.strip() else []
    lines.append(f"{float(tr['t'][0]):.1f}-{float(tr['t'][-1]):.1f} s, {kinds.count('tip_in')} tip-ins and "
                 f"{kinds.count('tip_out')} tip-outs, {'estimated' if est is not None else 'true'} states, "
                 f"law: {_laws(st['controller'])}")
    fig.suptitle('\n'.join(lines), fontsize=10)
    fig.tight_layout()
    return fig


def plot_drive(res, path, title: str = '') -> Path:
    """A whole drive: acceleration and a_ref with each manoeuvre's contact jerk, request and
    delivered torque, alpha in use against the true one (and, on estimates, the errors of
    alpha_hat and theta_d), law and mode; writes the PNG ``path`` and returns it."""
    return _save(drive_figure(res, title), path, 100)
