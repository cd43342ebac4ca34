"""Plots of closed-loop runs, like thesis Figs. 3.2, 3.5-3.6 and 5.2."""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence


__all__ = ['plot_loop', 'plot_compare', 'plot_drive']


def _mpl():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def _save(plt, fig, title: str, path, dpi: int) -> Path:
    """Title, layout, write the PNG (its folder made), close; returns the path."""
    fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def plot_loop(res, path, title: str = '', window: Optional[tuple] = None) -> Path:
    """Acceleration, torque, theta_d / theta_b and mode of one run (thesis Fig. 5.2).

    Parameters
    ----------
    res : LoopResult
        The run.
    path : path
        PNG to write.
    window : (float, float), optional
        Time window (s); default from 0.3 s before the manoeuvre to its end.
    """
    plt = _mpl()
    tr, st = res.truth, res.status
    t0 = res.t0
    lo, hi = window or (t0 - 0.3, float(tr['t'][-1]))
    sel = (tr['t'] >= lo) & (tr['t'] <= hi)
    ssel = (st['t'] >= lo) & (st['t'] <= hi)
    t = tr['t'][sel] - t0
    ts = st['t'][ssel] - t0
    fig, ax = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    ax[0].plot(t, tr['accel'][sel], label='chassis acceleration')
    ax[0].plot(ts, st['a_ref'][ssel], '--', label='a_ref')
    ax[0].set_ylabel('a [m/s$^2$]')
    ax[0].legend(loc='lower right')
    ax[1].step(ts, st['u'][ssel], where='post', label='request u')
    ax[1].plot(t, tr['t_m'][sel], '--', label='delivered T_m')
    ax[1].set_ylabel('torque [Nm]')
    ax[1].legend(loc='lower right')
    ax[2].plot(t, tr['theta_d'][sel], label='theta_d (true)')
    ax[2].plot(t, tr['theta_b'][sel], label='theta_b (true)')
    if res.estimate is not None:
        es = (res.estimate['t'] >= lo) & (res.estimate['t'] <= hi)
        ax[2].plot(res.estimate['t'][es] - t0, res.estimate['theta_d'][es], ':', label='theta_d (estimate)')
    a = float(tr['alpha'][0])
    for y in (-a, a):
        ax[2].axhline(y, color='grey', lw=0.5)
    ax[2].set_ylabel('angle [rad]')
    ax[2].legend(loc='lower right')
    ax[3].step(ts, st['backlash_mode'][ssel], where='post', label='backlash mode')
    ax[3].step(ts, st['fallback'][ssel] * 0.5, where='post', label='fallback (industrial)')
    ax[3].set_ylabel('mode')
    ax[3].set_xlabel(f'time after the request step [s] (t0 = {t0:.2f} s)')
    ax[3].legend(loc='upper right')
    m = res.metrics
    ttl = title or ''
    if m.get('rise_time') is not None:
        ttl += f"  rise {m['rise_time']:.3f} s"
    if m.get('contact_jerk') is not None:
        ttl += f", contact jerk {m['contact_jerk']:.1f} m/s$^3$"
    return _save(plt, fig, ttl.strip(), path, 110)


def plot_compare(results: Sequence, labels: Sequence[str], path, title: str = '') -> Path:
    """Chassis acceleration and torque request of several runs over each other (Paper I Figs. 2-5)."""
    plt = _mpl()
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for res, lab in zip(results, labels):
        tr, st = res.truth, res.status
        sel = (tr['t'] >= res.t0 - 0.2)
        ax[0].plot(tr['t'][sel] - res.t0, tr['accel'][sel], label=lab)
        ss = st['t'] >= res.t0 - 0.2
        ax[1].step(st['t'][ss] - res.t0, st['u'][ss], where='post', label=lab)
    ax[0].set_ylabel('a [m/s$^2$]')
    ax[1].set_ylabel('request u [Nm]')
    ax[1].set_xlabel('time after the request step [s]')
    ax[0].legend(fontsize=8)
    return _save(plt, fig, title, path, 110)


def plot_drive(res, path, title: str = '') -> Path:
    """A whole drive: acceleration and a_ref with each manoeuvre's contact jerk,
    request and delivered torque, alpha in use, law and mode."""
    plt = _mpl()
    tr, st = res.truth, res.status
    fig, ax = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    ax[0].plot(tr['t'], tr['accel'], lw=0.8, label='chassis acceleration')
    ax[0].step(st['t'], st['a_ref'], where='post', lw=0.8, label='a_ref (pedal map)')
    for r in res.manoeuvres:
        if r.get('contact_jerk') is not None:
            ax[0].annotate(f"{r['contact_jerk']:.0f}", (r['t0'], 0.0), fontsize=7, color='C3',
                           xytext=(2, 8 if r['kind'] == 'tip_in' else -12), textcoords='offset points')
    ax[0].set_ylabel('a [m/s$^2$]')
    ax[0].legend(loc='upper right', fontsize=8, title='red: contact jerk [m/s$^3$]', title_fontsize=7)
    ax[1].step(st['t'], st['u'], where='post', lw=0.8, label='request u')
    ax[1].plot(tr['t'], tr['t_m'], lw=0.8, label='delivered T_m')
    ax[1].set_ylabel('torque [Nm]')
    ax[1].legend(loc='upper right', fontsize=8)
    if res.estimate is not None:
        ax[2].plot(res.estimate['t'], res.estimate['alpha'], lw=0.8, label='alpha in use (alpha_hat)')
    ax[2].axhline(float(tr['alpha'][0]), color='k', ls='--', lw=0.8, label='true alpha')
    ax[2].set_ylabel('alpha [rad]')
    ax[2].legend(loc='lower right', fontsize=8)
    ax[3].step(st['t'], st['backlash_mode'], where='post', lw=0.8, label='backlash mode')
    ax[3].step(st['t'], st['fallback'] * 0.5, where='post', lw=0.8, label='fallback (industrial)')
    ax[3].set_ylabel('mode')
    ax[3].set_xlabel('time [s]')
    ax[3].legend(loc='upper right', fontsize=8)
    return _save(plt, fig, title, path, 100)
