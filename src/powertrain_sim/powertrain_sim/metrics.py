"""Driveability metrics of a tip-in or tip-out (SPEC.md section 5).

All metrics come from the truth sampled at >= 1 kHz. Jerk is the
derivative of the chassis acceleration taken over a window of
``jerk_window`` (default 10 ms, the ECS period at which the thesis plots its
jerk): at contact the physical backlash model steps the shaft torque by
c * (impact speed), so a jerk differentiated over one 1 ms sample would
scale with the sampling rate instead of describing the vehicle.

For a tip-out the gap opens at +alpha and closes at -alpha; the metrics are
defined by symmetry (a_ref < 0: "reaching a_ref" means a <= 0.9 a_ref).
"""
from __future__ import annotations

from typing import Mapping, Optional

import numpy as np

__all__ = ['manoeuvre_metrics', 'jerk', 'METRIC_KEYS', 'gap_episodes']

METRIC_KEYS = ('t0', 't_enter', 't_contact', 'traverse_time', 'time_to_contact',
               'impact_speed', 'contact_jerk', 'rise_time', 'settling_time', 'max_jerk')


def jerk(t: np.ndarray, accel: np.ndarray, window: float = 0.01) -> np.ndarray:
    """Jerk (m/s^3): (a(t) - a(t - window)) / window, on the samples of t.

    The first ``window`` seconds use the first sample as a(t - window).
    """
    t = np.asarray(t, dtype=float)
    accel = np.asarray(accel, dtype=float)
    if len(t) < 2:
        return np.zeros_like(accel)
    back = np.interp(t - window, t, accel, left=accel[0])
    return (accel - back) / window


def _first(mask: np.ndarray, start: int = 0) -> Optional[int]:
    idx = np.flatnonzero(mask[start:])
    return int(idx[0]) + start if len(idx) else None


def manoeuvre_metrics(truth: Mapping[str, np.ndarray], t0: float, a_ref: float,
                      t_end: Optional[float] = None, alpha: Optional[float] = None,
                      i_gear: float = 12.0, jerk_window: float = 0.01,
                      contact_window: float = 0.05, settle_band: float = 0.05) -> dict:
    """SPEC section 5 metrics of one manoeuvre.

    Parameters
    ----------
    truth : mapping of arrays
        't', 'theta_b', 'omega_m', 'omega_l', 'accel' (and 'alpha' when
        ``alpha`` is not given).
    t0 : float
        Step of the driver's request (s).
    a_ref : float
        Requested acceleration after t0 (m/s^2); its sign tells tip-in
        (> 0) from tip-out (< 0).
    t_end : float, optional
        End of the manoeuvre (next request change or end of data) (s).
    alpha : float, optional
        Half backlash gap of the plant (rad).
    i_gear : float
        Gear ratio, for the impact speed omega_m/i - omega_l.
    jerk_window : float
        Differentiation window of the jerk (s).
    contact_window : float
        Window after contact for ``contact_jerk`` (s).
    settle_band : float
        Relative band of ``settling_time``.

    Returns
    -------
    dict
        Keys :data:`METRIC_KEYS`; times in s, speeds in rad/s, jerks in m/s^3.
        A metric whose event does not happen is None.
    """
    t = np.asarray(truth['t'], dtype=float)
    if alpha is None:
        alpha = float(np.asarray(truth['alpha'])[0])
    if t_end is None:
        t_end = float(t[-1])
    sel = (t >= t0 - 1e-9) & (t <= t_end + 1e-9)
    if not np.any(sel):
        raise ValueError(f'no truth samples in [{t0}, {t_end}] s')
    tt = t[sel]
    tb = np.asarray(truth['theta_b'], dtype=float)[sel]
    acc = np.asarray(truth['accel'], dtype=float)[sel]
    jk_all = jerk(t, np.asarray(truth['accel'], dtype=float), jerk_window)
    jk = jk_all[sel]
    wm = np.asarray(truth['omega_m'], dtype=float)[sel]
    wl = np.asarray(truth['omega_l'], dtype=float)[sel]
    sign = 1.0 if a_ref >= 0 else -1.0
    # contact side before (start) and after (target)
    eps = 1e-9 + 1e-6 * alpha
    out: dict = {k: None for k in METRIC_KEYS}
    out['t0'] = float(t0)
    k_enter = _first(sign * tb > -alpha + eps)
    if k_enter is not None:
        out['t_enter'] = float(tt[k_enter])
        k_contact = _first(sign * tb >= alpha - eps, k_enter)
        if k_contact is not None:
            tc = float(tt[k_contact])
            out['t_contact'] = tc
            out['traverse_time'] = tc - out['t_enter']
            out['time_to_contact'] = tc - t0
            # relative speed just before the contact sample (the approach speed)
            kk = max(k_contact - 1, 0)
            out['impact_speed'] = float(wm[kk] / i_gear - wl[kk])
            win = (tt >= tc) & (tt <= tc + contact_window)
            out['contact_jerk'] = float(np.max(np.abs(jk[win]))) if np.any(win) else None
    if a_ref != 0:
        k_rise = _first(sign * acc >= 0.9 * abs(a_ref))
        if k_rise is not None:
            out['rise_time'] = float(tt[k_rise]) - t0
        outside = np.abs(acc - a_ref) > settle_band * abs(a_ref)
        idx = np.flatnonzero(outside)
        if len(idx) == 0:
            out['settling_time'] = 0.0
        elif idx[-1] < len(tt) - 1:
            out['settling_time'] = float(tt[idx[-1] + 1]) - t0
    out['max_jerk'] = float(np.max(np.abs(jk)))
    return out


def gap_episodes(t: np.ndarray, theta_b: np.ndarray, alpha: float) -> list[tuple[float, float]]:
    """Intervals (s) during which the true theta_b is inside the gap."""
    t = np.asarray(t, dtype=float)
    inside = np.abs(np.asarray(theta_b, dtype=float)) < alpha * (1 - 1e-6)
    edges = np.diff(inside.astype(int))
    starts = list(np.flatnonzero(edges == 1) + 1)
    stops = list(np.flatnonzero(edges == -1) + 1)
    if inside[0]:
        starts.insert(0, 0)
    if inside[-1]:
        stops.append(len(t) - 1)
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, stops)]
