"""Plots of manoeuvres, like the thesis figures (matplotlib, Agg backend).

:func:`plot_manoeuvre` writes a PNG and returns its path;
:func:`manoeuvre_figure` builds the same figure and returns it (open: the
caller closes it). Every axis names its unit; the title says what was run
and which time window is shown.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import jerk  # noqa: E402

__all__ = ['plot_manoeuvre', 'manoeuvre_figure']


def manoeuvre_figure(truth: dict, t0: float, a_ref_fn, window: Sequence[float],
                     request: Optional[tuple] = None, title: str = '', metrics: Optional[dict] = None,
                     jerk_window: float = 0.01):
    """The figure of :func:`plot_manoeuvre` (open; the caller closes it)."""
    t = np.asarray(truth['t'])
    sel = (t >= window[0]) & (t <= window[1])
    ts = t[sel]
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].plot(ts, truth['accel'][sel], 'b-', label='chassis acceleration')
    ax[0].plot(ts, [a_ref_fn(x) for x in ts], 'k--', label='driver request')
    ax[0].set_ylabel('Chassis acc. [m/s$^2$]')
    ax[0].legend(loc='lower right', fontsize=8)
    if request is not None:
        tr, ur = request
        tr = np.asarray(tr)
        ur = np.asarray(ur)
        s2 = (tr >= window[0]) & (tr <= window[1])
        ax[1].step(tr[s2], ur[s2], 'b-', where='post', label='requested u')
    else:
        ax[1].plot(ts, truth['u_delayed'][sel], 'b-', label='requested u (delayed)')
    ax[1].plot(ts, truth['t_m'][sel], 'r--', label='delivered $T_m$')
    ax[1].set_ylabel('Engine torque [Nm]')
    ax[1].legend(loc='lower right', fontsize=8)
    ax[2].plot(ts, jerk(t, truth['accel'], jerk_window)[sel], 'b-',
               label=f'(a(t) - a(t - {1e3 * jerk_window:g} ms)) / {1e3 * jerk_window:g} ms')
    ax[2].set_ylabel('Chassis jerk [m/s$^3$]')
    ax[2].legend(loc='lower right', fontsize=8)
    ax[2].set_xlabel('Time [s]')
    contact = metrics.get('t_contact') if metrics else None
    for a in ax:
        a.grid(True, alpha=0.3)
        a.axvline(t0, color='0.6', lw=0.8)
        if contact is not None:
            a.axvline(contact, color='g', lw=0.8, ls=':')
    marks = f'grey: step at t0 = {t0:.2f} s' + (f', green dotted: contact at {contact:.3f} s' if contact is not None
                                                else '')
    lines = [title] if title else []
    lines.append(f'window {window[0]:.2f}-{window[1]:.2f} s; {marks}')
    if metrics:
        parts = []
        for key, unit in (('time_to_contact', 's'), ('rise_time', 's'), ('contact_jerk', 'm/s³')):
            if metrics.get(key) is not None:
                parts.append(f'{key} {metrics[key]:.3g} {unit}')
        if parts:
            lines.append(', '.join(parts))
    fig.suptitle('\n'.join(lines), fontsize=10)
    fig.tight_layout()
    return fig


def plot_manoeuvre(truth: dict, path: str | Path, t0: float, a_ref_fn, window: Sequence[float],
                   request: Optional[tuple] = None, title: str = '', metrics: Optional[dict] = None,
                   jerk_window: float = 0.01) -> Path:
    """Three panels as thesis Fig. 3.1: acceleration with reference, torques, jerk.

    Parameters
    ----------
    truth : dict of arrays
        Plant truth ('t', 'accel', 't_m', 'u_delayed', ...).
    path : path-like
        PNG to write.
    t0 : float
        Instant of the driver's step (s).
    a_ref_fn : callable
        a_ref(t) (m/s^2).
    window : (float, float)
        Time axis limits (s).
    request : (t array, u array), optional
        The torque requests as sent (Nm); default the delayed request.
    title : str
        First title line (what was run); the window follows on the next.
    metrics : dict, optional
        Marks t_contact and writes the main figures in the title.
    """
    fig = manoeuvre_figure(truth, t0, a_ref_fn, window, request, title, metrics, jerk_window)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return path
