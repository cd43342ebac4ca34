"""Plots of manoeuvres, like the thesis figures (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .metrics import jerk  # noqa: E402

__all__ = ['plot_manoeuvre']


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
    metrics : dict, optional
        Marks t_contact and writes the main figures in the title.
    """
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
    ax[2].plot(ts, jerk(t, truth['accel'], jerk_window)[sel], 'b-')
    ax[2].set_ylabel('Chassis jerk [m/s$^3$]')
    ax[2].set_xlabel('Time [s]')
    for a in ax:
        a.grid(True, alpha=0.3)
        a.axvline(t0, color='0.6', lw=0.8)
        if metrics and metrics.get('t_contact') is not None:
            a.axvline(metrics['t_contact'], color='g', lw=0.8, ls=':')
    if metrics:
        parts = []
        for key, unit in (('time_to_contact', 's'), ('rise_time', 's'), ('contact_jerk', 'm/s³')):
            if metrics.get(key) is not None:
                parts.append(f'{key} {metrics[key]:.3g} {unit}')
        title = (title + '\n' if title else '') + ', '.join(parts)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
