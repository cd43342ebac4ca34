"""The replay's estimation metrics against a drive's truth (SPEC section 5), in bounded memory.

The estimates come as a column store (:mod:`.column_store`, 1 kHz on disk),
the size estimates as the size estimator's own rate; the truth as a mapping
of columns of which only ``t`` and ``theta_b`` are loaded whole (16 bytes a
truth row: 58 MB for an hour). The theta_b RMS error runs over truth blocks
of :data:`RMS_BLOCK` rows with the estimates of each block's span, so no
1 kHz estimate column is held for it; a drive up to that many truth rows is
one block, the very arithmetic of :func:`.est_metrics.theta_b_rms_error`.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from .est_metrics import _as_truth, _side, estimation_summary

__all__ = ['traverse_switches', 'CONVERGED_TOL', 'held_series', 'theta_b_rms_error_stored', 'truth_metrics']

#: truth rows per block of the theta_b RMS error (17 min at 1 kHz)
RMS_BLOCK = 1 << 20

#: alpha error (-) the state estimator's alpha must stay within for the
#: ``*_converged`` figures: the size estimator's accuracy target (issue 3).
CONVERGED_TOL = 0.03


def traverse_switches(contacts) -> list:
    """Contact instants of the estimator that change the contact side.

    A re-contact on the side just left (a bounce or a flicker of the mode at
    the start of a traverse) is not the traverse's contact.
    """
    out = []
    last = None
    for t, side in contacts:
        if side != last:
            out.append(t)
        last = side
    return out


def held_series(size_table: np.ndarray, column: int, last_row: dict, name: str) -> Tuple[np.ndarray, np.ndarray]:
    """A size output as the held signal of the 1 kHz columns: its size-rate samples plus the last row.

    Between size steps the 1 kHz rows repeat the last step's value, so the value held at any instant
    is the same; the last row keeps the signal's end (the instant of the last estimate) where it was.
    """
    t, y = size_table[:, 0], size_table[:, column]
    if len(t) and last_row['t'] > t[-1]:
        t = np.append(t, last_row['t'])
        y = np.append(y, last_row[name])
    return t, y


def theta_b_rms_error_stored(truth_t, theta_b_true, alpha, est, block: Optional[int] = None) -> Optional[float]:
    """:func:`.est_metrics.theta_b_rms_error` with the estimates in a column store (``t``,
    ``theta_b_hat``), over truth blocks of ``block`` rows (default :data:`RMS_BLOCK`).

    Returns
    -------
    float or None
        RMS of theta_b_hat - theta_b over the truth's gap samples within the estimates' span, over
        alpha (-); None when there is no such sample.
    """
    t, tb, a = _as_truth(truth_t, theta_b_true, alpha)
    block = block or RMS_BLOCK
    n = est.rows
    if not n:
        raise ValueError('est_t and theta_b_hat must be 1-D arrays of one length >= 1, got (0,) and (0,)')
    first, last = est.first()['t'], est.last()['t']
    total, count = 0.0, 0
    for b0 in range(0, len(t), block):
        tc, tbc, ac = t[b0:b0 + block], tb[b0:b0 + block], a[b0:b0 + block]
        inside = (_side(tbc, ac) == 0) & (tc >= first) & (tc <= last)
        if not np.any(inside):
            continue
        # the estimates bracketing the block (np.interp takes the same two neighbours as over all)
        i0 = max(est.index(float(tc[0]), 'right') - 1, 0)
        i1 = min(est.index(float(tc[-1]), 'left') + 1, n)
        w = est.rows_between(i0, i1, ('t', 'theta_b_hat'))
        e = np.interp(tc, w['t'], w['theta_b_hat'])
        rel = (e[inside] - tbc[inside]) / ac[inside]
        if not np.all(np.isfinite(rel)):
            raise ValueError('theta_b_hat is not finite inside a gap episode of the truth')
        total += np.add.reduce(rel * rel)
        count += len(rel)
    if not count:
        return None
    return float(np.sqrt(total / count))


def truth_metrics(truth, est, size_table: np.ndarray, contacts: Sequence, tol: float = CONVERGED_TOL) -> dict:
    """Every estimation metric of SPEC section 5 and the ``*_converged`` figures.

    Parameters
    ----------
    truth : mapping
        Truth columns (``t``, ``theta_b``, ``alpha``; arrays or a column store).
    est : ColumnStore or MemoryColumns
        The chain's 1 kHz columns.
    size_table : ndarray, shape (n, 6)
        The size estimator's outputs at its rate (:attr:`.chain.ChainResult.size_table`).
    contacts : sequence of (float, int)
        The state estimator's contact instants and sides.
    tol : float
        Convergence bound of the filtered alpha for the ``*_converged`` figures (-).

    Returns
    -------
    dict
        ``alpha_true`` and the keys of :func:`.est_metrics.estimation_summary`, then
        ``theta_b_rms_error_converged``, ``contact_time_error_median_converged``,
        ``contact_time_error_max_converged``, ``converged_from_t``, ``traverses_to_converge_filtered``.
    """
    t = np.asarray(truth['t'], dtype=float)
    tb = np.asarray(truth['theta_b'], dtype=float)
    alpha_true = float(truth.first()['alpha']) if hasattr(truth, 'first') else float(np.asarray(truth['alpha'])[0])
    last = est.last()
    a_t, a_hat = held_series(size_table, 1, last, 'alpha_hat')
    f_t, f_hat = held_series(size_table, 2, last, 'alpha_hat_filtered')
    switches = traverse_switches(contacts)
    m = estimation_summary(t, tb, alpha_true, alpha_t=a_t, alpha_hat=a_hat, switch_times=switches)
    m['theta_b_rms_error'] = theta_b_rms_error_stored(t, tb, alpha_true, est)
    out = {'alpha_true': alpha_true}
    out.update(m)
    # from the first traverse after which the filtered alpha (the state estimator's) stays within tol
    mf = estimation_summary(t, tb, alpha_true, alpha_t=f_t, alpha_hat=f_hat, switch_times=switches, tol=tol)
    conv = mf.get('traverses_to_converge')
    trav = m.get('traverses') or []
    if conv is None or conv >= len(trav):
        out.update({'theta_b_rms_error_converged': None, 'contact_time_error_median_converged': None,
                    'contact_time_error_max_converged': None, 'converged_from_t': None,
                    'traverses_to_converge_filtered': conv})
        return out
    t_from = trav[conv]['t_enter'] - 0.05
    sel = t >= t_from
    t_s, tb_s = t[sel], tb[sel]
    mc = estimation_summary(t_s, tb_s, alpha_true, alpha_t=a_t, alpha_hat=a_hat,
                            switch_times=[s for s in switches if s >= t_from])
    out.update({'theta_b_rms_error_converged': theta_b_rms_error_stored(t_s, tb_s, alpha_true, est),
                'contact_time_error_median_converged': mc['contact_time_error_median'],
                'contact_time_error_max_converged': mc['contact_time_error_max'],
                'converged_from_t': t_from, 'traverses_to_converge_filtered': conv})
    return out
