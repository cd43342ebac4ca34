"""Estimation plots like thesis Figs. 4.4, 4.5 and Paper VI Figs. 4, 6, 7."""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ['plot_alpha', 'plot_switching', 'plot_theta_d', 'plot_theta_b', 'plot_startup']


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_alpha(est: dict, path, alpha_true: Optional[float] = None,
               traverse_times: Sequence[float] = ()) -> Path:
    """Backlash size estimate settling (thesis Fig. 4.4, Paper V Fig. 2)."""
    fig, ax = plt.subplots(figsize=(8, 3.8))
    ax.plot(est['t'], est['alpha_hat'], 'b-', lw=1, label=r'$\hat\alpha$ (raw)')
    ax.plot(est['t'], est['alpha_hat_filtered'], 'c-', lw=1.5, label=r'$\hat\alpha$ filtered (2 s)')
    if alpha_true is not None:
        ax.axhline(alpha_true, color='k', ls='--', lw=1, label=r'true $\alpha$')
        ax.axhspan(alpha_true * 0.97, alpha_true * 1.03, color='g', alpha=0.1, label='±3 %')
    for t in traverse_times:
        ax.axvline(t, color='0.85', lw=0.6, zorder=0)
    ax.set_xlabel('Time [s]')
    ax.set_ylabel(r'$\alpha$ [rad]')
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=8)
    ax.set_title('Backlash size estimate (grey: true traverses)', fontsize=10)
    return _save(fig, path)


def plot_switching(est: dict, path, u_t: np.ndarray, u: np.ndarray,
                   window: Optional[Sequence[float]] = None) -> Path:
    """Offsets and estimator mode against the torque sign (Paper VI Fig. 4)."""
    t = est['t']
    sel = np.ones(len(t), bool) if window is None else (t >= window[0]) & (t <= window[1])
    fig, ax = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    ax[0].plot(t[sel], est['theta_o_pos'][sel], 'r--', lw=1, label=r'$\theta_{o+}$')
    ax[0].plot(t[sel], est['theta_o_neg'][sel], 'm--', lw=1, label=r'$\theta_{o-}$')
    ax[0].plot(t[sel], est['alpha_hat'][sel], 'b-', lw=1.2, label=r'$\hat\alpha$')
    ax[0].set_ylabel('[rad]')
    ax[0].legend(fontsize=8, loc='best')
    ax[0].grid(True, alpha=0.3)
    mode = est['size_mode'][sel]
    level = np.where(mode == 2, 20, np.where(mode == 3, -20, 0))
    su = (u_t >= t[sel][0]) & (u_t <= t[sel][-1])
    ax[1].plot(u_t[su], u[su], 'k-', lw=1, label='torque request u [Nm]')
    ax[1].plot(t[sel], level, 'g--', lw=1.2, label='mode: 0 wait, +20 est+, -20 est-')
    ax[1].set_xlabel('Time [s]')
    ax[1].legend(fontsize=8, loc='best')
    ax[1].grid(True, alpha=0.3)
    fig.suptitle('Size estimator switching', fontsize=10)
    return _save(fig, path)


def _against_truth(est: dict, truth: dict, path, window: Sequence[float], alpha: float,
                   key: str, label: str, title: str, baseline: Optional[dict]) -> Path:
    """An estimate est[key + '_hat'] against truth[key], its error, +-alpha."""
    t = est['t']
    sel = (t >= window[0]) & (t <= window[1])
    tt = truth['t']
    st = (tt >= window[0]) & (tt <= window[1])
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(tt[st], truth[key][st], 'k--', lw=1, label=f'true {label}')
    ax.plot(t[sel], est[key + '_hat'][sel], 'b-', lw=1.2, label='estimate (prefilter)')
    ax.plot(t[sel], est[key + '_hat'][sel] - np.interp(t[sel], tt, truth[key]), 'b:', lw=0.8,
            label='error')
    if baseline is not None:
        bt = baseline['t']
        bs = (bt >= window[0]) & (bt <= window[1])
        ax.plot(bt[bs], baseline[key + '_hat'][bs], 'r-.', lw=0.8, label='estimate without prefilter')
    for s_ in (1, -1):
        ax.axhline(s_ * alpha, color='0.5', ls='--', lw=0.7)
    ax.set_xlabel('Time [s]')
    ax.set_ylabel(f'{label} [rad]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    return _save(fig, path)


def plot_theta_d(est: dict, truth: dict, path, window: Sequence[float], alpha: float,
                 baseline: Optional[dict] = None) -> Path:
    """Shaft displacement estimate against the truth (Paper VI Fig. 6)."""
    return _against_truth(est, truth, path, window, alpha, 'theta_d', r'$\theta_d$',
                          'Total shaft displacement', baseline)


def plot_theta_b(est: dict, truth: dict, path, window: Sequence[float], alpha: float,
                 baseline: Optional[dict] = None) -> Path:
    """Backlash position estimate through one traverse (Paper VI Fig. 7)."""
    return _against_truth(est, truth, path, window, alpha, 'theta_b', r'$\theta_b$',
                          'Position in the backlash gap', baseline)


def plot_startup(est: dict, path, alpha_true: Optional[float] = None,
                 truth: Optional[dict] = None) -> Path:
    """theta_b and +-alpha_hat over the whole drive (thesis Fig. 4.5)."""
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(est['t'], est['theta_b_hat'], 'b-', lw=0.8, label=r'$\hat\theta_b$')
    ax.plot(est['t'], est['alpha_hat_filtered'], 'c-.', lw=1, label=r'$\pm\hat\alpha$')
    ax.plot(est['t'], -est['alpha_hat_filtered'], 'c-.', lw=1)
    if alpha_true is not None:
        ax.axhline(alpha_true, color='k', ls='--', lw=0.8, label=r'$\pm\alpha$ true')
        ax.axhline(-alpha_true, color='k', ls='--', lw=0.8)
    ax.set_xlabel('Time [s]')
    ax.set_ylabel('[rad]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    ax.set_title('Backlash position and size estimates during start-up', fontsize=10)
    return _save(fig, path)
