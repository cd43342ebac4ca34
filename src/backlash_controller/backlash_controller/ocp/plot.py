"""The five panels of Paper II Fig. 2 for an :class:`~.result.OcpResult` (matplotlib, Agg).

Top to bottom: chassis acceleration; requested torque u (solid) and engine
torque T_m (dashed); chassis jerk da/dt of the model (solid; this project's
10 ms measure dotted); engine and wheel speeds as vehicle speeds
omega_m / i * r_wheel (solid) and omega_l * r_wheel (dashed); theta_d (solid)
and theta_b (dashed) with the gap limits +-alpha. Vertical lines: the phase
borders (gap opens, contact, end; with the delay also L_e).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np

from ..plots import _mpl, _save
from . import model as M
from .result import OcpResult

__all__ = ['traverse_figure', 'plot_traverse']


def traverse_figure(res: OcpResult, title: Optional[str] = None):
    """The figure (5 axes sharing time); returns the matplotlib Figure."""
    v = res.vehicle
    plt = _mpl()
    d = res.dense(2e-4)
    t, x, jw = d['t'], d['x'], d['jerk_window']
    fig, ax = plt.subplots(5, 1, figsize=(7.5, 10), sharex=True)
    # break the lines at phase borders (a steps at an impact)
    brk = np.flatnonzero(np.diff(d['phase']) != 0) + 1

    def line(axis, y, *args, **kw):
        for seg_t, seg_y in zip(np.split(t, brk), np.split(y, brk)):
            axis.plot(seg_t, seg_y, *args, **kw)
            kw.pop('label', None)

    line(ax[0], d['a'], 'b-')
    ax[0].axhline(res.a_final, color='0.6', ls=':', lw=1)
    ax[0].set_ylabel('Chassis acc. [m/s$^2$]')
    pts_t = np.concatenate([ph.t for ph in res.phases])
    pts_u = np.concatenate([ph.u[:, 0] for ph in res.phases])
    label = 'request u' + (' (sent L_e earlier)' if res.delay_s else '')
    ax[1].plot(pts_t - res.delay_s, pts_u, 'b-', lw=1, label=label)
    line(ax[1], x[:, M.T_M], 'r--', label='engine torque $T_m$')
    ax[1].set_ylabel('Engine torque [Nm]')
    ax[1].legend(loc='lower right', fontsize=7)
    line(ax[2], d['jerk'], 'b-', label='da/dt (model)')
    ax[2].plot(t, jw, ':', color='0.4', lw=1, label='(a(t) - a(t - 10 ms)) / 10 ms')
    ax[2].set_ylabel('Chassis jerk [m/s$^3$]')
    ax[2].legend(loc='upper right', fontsize=7)
    wm = M.omega_m(v, x.T)
    ax[3].plot(t, wm / v.i * v.r_wheel, 'b-', label=r'$\omega_m / i \cdot r$')
    ax[3].plot(t, x[:, M.OMEGA_L] * v.r_wheel, 'r--', label=r'$\omega_l \cdot r$')
    ax[3].set_ylabel('Speeds [m/s]')
    ax[3].legend(loc='lower right', fontsize=7)
    ax[4].plot(t, x[:, M.THETA_D], 'b-', label=r'$\theta_d$')
    ax[4].plot(t, x[:, M.THETA_B], 'r--', label=r'$\theta_b$')
    for s in (-1, 1):
        ax[4].axhline(s * v.alpha, color='0.6', ls=':', lw=1)
    ax[4].set_ylabel(r'$\theta_d$ and $\theta_b$ [rad]')
    ax[4].set_xlabel('Time [s]')
    ax[4].legend(loc='lower right', fontsize=7)
    for ph in res.phases:
        for a in ax:
            a.axvline(ph.t_end, color='k', lw=0.6)
    for a in ax:
        a.grid(True, alpha=0.3)
    f = res.figures
    fig.suptitle(title or f'Optimal traverse ({res.variant}): gap {f["t_enter"]:.3f}-{f["t_contact"]:.3f} s, '
                 f'a = {res.a_final:g} m/s$^2$ at {f["total_time"]:.3f} s', fontsize=10)
    fig.tight_layout()
    return fig


def plot_traverse(res: OcpResult, path, title: Optional[str] = None) -> Path:
    """Write :func:`traverse_figure` to ``path`` (PNG); returns the path."""
    return _save(traverse_figure(res, title), path, 110)
