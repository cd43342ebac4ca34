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
               traverse_times: Sequence[float] = (), uncertainty: Optional[dict] = None,
               quality: Optional[str] = None) -> Path:
    """Backlash size estimate settling (thesis Fig. 4.4, Paper V Fig. 2).

    With ``uncertainty`` (:func:`.quality.alpha_uncertainty`) the final value
    is drawn with its band (filter sigma and per-traverse spread combined,
    and separately the shift of a +-10 % stiffness error), and the
    per-traverse estimates it rests on are marked.
    """
    fig, ax = plt.subplots(figsize=(8, 3.8))
    t = np.asarray(est['t'])
    if alpha_true is not None:  # underneath, wide and light: stays visible under the estimate
        ax.axhline(alpha_true, color='0.55', ls='-', lw=4, alpha=0.5, zorder=1,
                   label=rf'true $\alpha$ = {alpha_true:.4f} rad')
    ax.plot(t, est['alpha_hat'], 'b-', lw=1, zorder=3, label=r'$\hat\alpha$ (raw)')
    ax.plot(t, est['alpha_hat_filtered'], 'c-', lw=1.2, zorder=3,
            label=r'$\hat\alpha$ filtered (2 s)')
    for tt in traverse_times:
        ax.axvline(tt, color='0.85', lw=0.6, zorder=0)
    if uncertainty and uncertainty.get('alpha_traverses', 0) > 0:
        a = uncertainty['alpha_hat_rad']
        sig = uncertainty.get('alpha_sigma_filter_rad') or 0.0
        spread = uncertainty.get('alpha_spread_rad') or 0.0
        band = float(np.hypot(sig, spread))
        t_end = t[-1]
        t0 = t_end - 0.12 * (t_end - t[0])
        ax.fill_between([t0, t_end], a - band, a + band, color='tab:orange', alpha=0.35, zorder=2,
                        label=rf'final {a:.4f} rad $\pm${band:.4f} (filter $\sigma$, spread)')
        shift = uncertainty.get('alpha_stiffness_shift_rad') or {}
        if shift:
            lo, hi = a + min(shift.values()), a + max(shift.values())
            ax.plot([t_end, t_end], [lo, hi], color='tab:red', lw=3, zorder=4,
                    label=rf'k $\pm$10 %: {lo:.4f}..{hi:.4f} rad')
        per = uncertainty.get('alpha_per_traverse') or []
        if per:
            ax.plot([q['t_s'] for q in per], [q['alpha_rad'] for q in per], 'o', ms=3,
                    color='tab:orange', mec='k', mew=0.4, zorder=5,
                    label=f'estimate after each traverse ({len(per)})')
    elif uncertainty is not None:
        ax.text(0.5, 0.5, 'NO ESTIMATE: both contact sides never estimated\n'
                '(the line is the initial guess)', transform=ax.transAxes, ha='center',
                va='center', color='tab:red', fontsize=11)
    ax.set_xlabel('Time [s]')
    ax.set_ylabel(r'$\alpha$ (half gap, load side) [rad]')
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc='lower right', fontsize=7)
    verdict = f'; quality: {quality.upper()}' if quality else ''
    ax.set_title(f'Backlash size estimate over the whole drive, {t[0]:.1f}-{t[-1]:.1f} s '
                 f'(grey lines: true traverses){verdict}', fontsize=9)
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
    ax[0].set_ylabel(r'$\theta_o$, $\hat\alpha$ [rad]')
    ax[0].legend(fontsize=8, loc='best')
    ax[0].grid(True, alpha=0.3)
    mode = est['size_mode'][sel]
    level = np.where(mode == 2, 20, np.where(mode == 3, -20, 0))
    su = (u_t >= t[sel][0]) & (u_t <= t[sel][-1])
    ax[1].plot(u_t[su], u[su], 'k-', lw=1, label='torque request u [Nm]')
    ax[1].plot(t[sel], level, 'g--', lw=1.2, label='mode: 0 wait, +20 est+, -20 est-')
    ax[1].set_ylabel('u [Nm]; mode [-]')
    ax[1].set_xlabel('Time [s]')
    ax[1].legend(fontsize=8, loc='best')
    ax[1].grid(True, alpha=0.3)
    fig.suptitle(f'Size estimator switching, {t[sel][0]:.1f}-{t[sel][-1]:.1f} s', fontsize=10)
    return _save(fig, path)


def _against_truth(est: dict, truth: dict, path, window: Sequence[float], alpha: float,
                   key: str, label: str, title: str, baseline: Optional[dict]) -> Path:
    """An estimate est[key + '_hat'] against truth[key], +-alpha; the error on its own axes."""
    t = est['t']
    sel = (t >= window[0]) & (t <= window[1])
    tt = truth['t']
    st = (tt >= window[0]) & (tt <= window[1])
    fig, (ax, ax_e) = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True,
                                   gridspec_kw={'height_ratios': [2.2, 1]})
    # truth wide and light underneath, the estimate thin on top: both stay visible
    ax.plot(tt[st], truth[key][st], '-', color='0.6', lw=4, alpha=0.6, zorder=1,
            label=f'true {label}')
    ax.plot(t[sel], est[key + '_hat'][sel], 'b-', lw=1.1, zorder=3, label='estimate (prefilter)')
    err = est[key + '_hat'][sel] - np.interp(t[sel], tt, truth[key])
    ax_e.plot(t[sel], 1e3 * err, 'b-', lw=0.9, label='estimate (prefilter)')
    if baseline is not None:
        bt = baseline['t']
        bs = (bt >= window[0]) & (bt <= window[1])
        ax.plot(bt[bs], baseline[key + '_hat'][bs], 'r-.', lw=0.8, zorder=2,
                label='estimate without prefilter')
        ax_e.plot(bt[bs], 1e3 * (baseline[key + '_hat'][bs] - np.interp(bt[bs], tt, truth[key])),
                  'r-.', lw=0.8, label='without prefilter')
    for s_ in (1, -1):
        ax.axhline(s_ * alpha, color='0.5', ls='--', lw=0.7)
    ax_e.axhline(0.0, color='0.5', lw=0.6)
    ax_e.set_xlabel('Time [s]')
    ax.set_ylabel(f'{label} [rad]')
    ax_e.set_ylabel('error [mrad]')
    for a in (ax, ax_e):
        a.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f'{title}, {window[0]:.2f}-{window[1]:.2f} s (a traverse late in the drive; '
                 r'dashed: $\pm\alpha$ true)', fontsize=9)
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
    t = np.asarray(est['t'])
    if alpha_true is not None:  # underneath, wide and light
        for sgn in (1, -1):
            ax.axhline(sgn * alpha_true, color='0.6', lw=4, alpha=0.5, zorder=1,
                       label=r'$\pm\alpha$ true' if sgn > 0 else None)
    ax.plot(t, est['theta_b_hat'], 'b-', lw=0.8, zorder=3, label=r'$\hat\theta_b$')
    ax.plot(t, est['alpha_hat_filtered'], 'c-.', lw=1, zorder=3, label=r'$\pm\hat\alpha$ (filtered)')
    ax.plot(t, -est['alpha_hat_filtered'], 'c-.', lw=1, zorder=3)
    ax.set_xlabel('Time [s]')
    ax.set_ylabel(r'$\theta_b$, $\pm\alpha$ [rad]')
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc='lower right')
    ax.set_title(f'Backlash position and size estimates from the start, {t[0]:.1f}-{t[-1]:.1f} s '
                 '(the whole drive)', fontsize=9)
    return _save(fig, path)
