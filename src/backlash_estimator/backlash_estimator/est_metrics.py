"""Estimation metrics of SPEC.md section 5, from the truth and the estimates.

Pure functions on arrays: the truth sampled at >= 1 kHz (``t``, ``theta_b``,
``alpha`` of ``truth.csv`` or ``sim/truth``) and the estimator outputs on
their own time bases.

Definitions and decisions
-------------------------
- **Contact and gap.** The true theta_b is in the gap while
  ``|theta_b| < alpha (1 - 1e-6)`` (as :func:`powertrain_sim.metrics.gap_episodes`),
  in positive (negative) contact at ``+alpha`` (``-alpha``). A *gap
  episode* is a maximal run of gap samples. A *traverse* is an episode that
  leaves one side and reaches the other: ``side = +1`` from -alpha to
  +alpha (tip-in), ``-1`` from +alpha to -alpha (tip-out). An episode that
  returns to the side it left (a bounce) is a gap episode, not a traverse;
  so is one cut by the start or the end of the data.
- **Instants.** ``t_enter`` and ``t_contact`` are the sub-sample instants
  at which theta_b crosses the contact levels: extrapolated linearly from the
  two gap samples next to the crossing (the contact samples are clipped at
  +-alpha, so they say nothing about the instant), kept within the sample
  interval of the crossing. ``k_enter`` / ``k_contact`` are the first gap
  and first contact samples, i.e. the sample-based instants
  ``t[k_enter]``, ``t[k_contact]`` of :func:`powertrain_sim.metrics.manoeuvre_metrics`
  (0..1 sample later). A traverse's ``t_enter`` is its own departure, so when
  the gap re-closes on the old side before the crossing, it is the last
  departure, not the first after the driver's step as in the per-manoeuvre
  metric.
- **alpha_error after a traverse** is ``|alpha_hat - alpha| / alpha`` with
  alpha_hat held from its last sample at or before the evaluation instant:
  by default just before the next traverse starts (``t_enter`` of the next
  one; the size estimator has then had the whole contact period that
  followed the traverse), and at the end of the estimate for the last
  traverse. ``at=d`` (a number of seconds) evaluates at ``t_contact + d``
  instead, capped the same way. The end value ``alpha_error`` uses the last
  alpha_hat sample.
- **traverses_to_converge** is the first traverse (1-based) after which
  every per-traverse ``alpha_error``, up to and including the last, is
  <= 5 %; None if the last one is above it.
- **theta_b_rms_error**: RMS of theta_b_hat - theta_b over all gap samples
  of the truth, divided by alpha; the estimate is linearly interpolated to
  the truth instants (gap samples outside the estimate's span are left out).
- **contact_time_error** of a traverse: ``|t_switch - t_contact|`` where
  t_switch is the estimator's first switch from backlash to contact mode
  at or after the true ``t_enter`` and before the next traverse's
  ``t_enter``; no such switch gives None, counted in ``missed``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

__all__ = ['GapEpisode', 'Traverse', 'AlphaErrors', 'ContactTimeErrors', 'gap_episodes',
           'traverses', 'alpha_errors', 'traverses_to_converge', 'theta_b_rms_error',
           'contact_switches', 'contact_time_errors', 'estimation_summary', 'SUMMARY_KEYS']

#: keys of :func:`estimation_summary` (SPEC section 5 names first)
SUMMARY_KEYS = ('alpha_error', 'alpha_error_per_traverse', 'traverses_to_converge',
                'theta_b_rms_error', 'contact_time_error_median', 'contact_time_error_max',
                'contact_time_errors', 'traverses', 'contact_time_missed', 'alpha_eval_times',
                'n_traverses', 'n_gap_episodes')

GAP_TOL = 1e-6  # relative margin of the contact levels, as powertrain_sim.metrics

ArrayLike = Union[np.ndarray, Sequence[float]]


# ----------------------------------------------------------------- episodes and traverses
@dataclasses.dataclass(frozen=True)
class GapEpisode:
    """A maximal stretch of the truth inside the backlash gap.

    Attributes
    ----------
    t_start, t_end : float
        Instants theta_b leaves and reaches contact (s); NaN when the episode
        is cut by the start or end of the data.
    side_from, side_to : int
        Contact side before and after (+1, -1; 0 when cut by the data).
    k_start, k_end : int
        First gap sample and first contact sample after it (``len(t)`` when
        the data ends in the gap).
    """

    t_start: float
    t_end: float
    side_from: int
    side_to: int
    k_start: int
    k_end: int

    @property
    def is_traverse(self) -> bool:
        """Whether the episode goes from one contact side to the other."""
        return self.side_from != 0 and self.side_to != 0 and self.side_from != self.side_to


@dataclasses.dataclass(frozen=True)
class Traverse:
    """A backlash traverse of the truth.

    Attributes
    ----------
    t_enter : float
        Instant the true theta_b leaves the old contact side (s).
    t_contact : float
        Instant it reaches the other side (s).
    side : int
        +1 tip-in (from -alpha to +alpha), -1 tip-out.
    k_enter, k_contact : int
        First gap sample and first contact sample of the truth.
    """

    t_enter: float
    t_contact: float
    side: int
    k_enter: int
    k_contact: int

    @property
    def traverse_time(self) -> float:
        """t_contact - t_enter (s)."""
        return self.t_contact - self.t_enter

    def as_dict(self) -> dict:
        """Plain mapping (JSON-ready)."""
        return {'t_enter': self.t_enter, 't_contact': self.t_contact, 'side': self.side,
                'traverse_time': self.traverse_time}


def _as_truth(truth_t: ArrayLike, theta_b: ArrayLike,
              alpha: Union[float, ArrayLike]) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(truth_t, dtype=float)
    tb = np.asarray(theta_b, dtype=float)
    if t.ndim != 1 or tb.shape != t.shape or len(t) < 2:
        raise ValueError(f'truth_t and theta_b must be 1-D arrays of one length >= 2, got '
                         f'{t.shape} and {tb.shape}')
    if not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError('truth_t must be finite and strictly increasing')
    if not np.all(np.isfinite(tb)):
        raise ValueError('theta_b must be finite')
    a = np.broadcast_to(np.asarray(alpha, dtype=float), t.shape)
    if not (np.all(np.isfinite(a)) and np.all(a > 0)):
        raise ValueError('alpha must be finite and > 0')
    return t, tb, a


def _side(tb: np.ndarray, a: np.ndarray) -> np.ndarray:
    """+1 / -1 in positive / negative contact, 0 in the gap, per sample (int8: a byte a truth row)."""
    if a.ndim == 1 and len(a) and a.strides[0] == 0:      # one alpha broadcast: compare with a scalar
        a = a[0]
    level = a * (1.0 - GAP_TOL)
    side = np.zeros(tb.shape, dtype=np.int8)
    side[tb >= level] = 1
    side[tb <= -level] = -1
    return side


def _crossing(t: np.ndarray, tb: np.ndarray, idx: Sequence[int], level: float, lo: float,
              hi: float, latest: bool) -> Optional[float]:
    """Instant in [lo, hi] where a fit through the gap samples ``idx`` meets ``level``.

    A quadratic through three samples (a departure from contact starts with
    a curvature), a line through two. Of two roots in the interval the one
    nearer the samples is taken (``latest`` when they lie after it). None if
    the fit does not meet the level inside the interval.
    """
    ref = 0.5 * (lo + hi)
    coef = np.polyfit(t[list(idx)] - ref, tb[list(idx)] - level, len(idx) - 1)
    roots = [r.real + ref for r in np.roots(np.trim_zeros(coef, 'f'))
             if abs(r.imag) < 1e-9 * (hi - lo)] if np.any(coef[:-1]) else []
    inside = [r for r in roots if lo - 1e-12 <= r <= hi + 1e-12]
    if not inside:
        return None
    return float(np.clip(max(inside) if latest else min(inside), lo, hi))


def _linear_crossing(t0: float, y0: float, t1: float, y1: float, level: float) -> float:
    """Instant in [t0, t1] where the line through (t0, y0), (t1, y1) meets level."""
    if y1 == y0:
        return float(t1)
    frac = min(max((level - y0) / (y1 - y0), 0.0), 1.0)
    return float(t0 + frac * (t1 - t0))


def _leave_instant(t, tb, a, j: int, end: int, side_from: int) -> float:
    """Sub-sample instant theta_b leaves ``side_from * alpha``; j = first gap sample."""
    level = side_from * a[j]
    for n in (3, 2):
        if j + n <= end:
            hit = _crossing(t, tb, range(j, j + n), level, t[j - 1], t[j], True)
            if hit is not None:
                return hit
    return _linear_crossing(t[j - 1], tb[j - 1], t[j], tb[j], level)


def _reach_instant(t, tb, a, m: int, start: int, side_to: int) -> float:
    """Sub-sample instant theta_b reaches ``side_to * alpha``; m = last gap sample."""
    level = side_to * a[m]
    for n in (3, 2):
        if m - n + 1 >= start:
            hit = _crossing(t, tb, range(m - n + 1, m + 1), level, t[m], t[m + 1], False)
            if hit is not None:
                return hit
    return _linear_crossing(t[m], tb[m], t[m + 1], tb[m + 1], level)


def gap_episodes(truth_t: ArrayLike, theta_b: ArrayLike,
                 alpha: Union[float, ArrayLike]) -> List[GapEpisode]:
    """Gap episodes of the true backlash position.

    Parameters
    ----------
    truth_t : array of float
        Truth instants (s), strictly increasing.
    theta_b : array of float
        True backlash position (rad).
    alpha : float or array of float
        True half gap (rad), scalar or per sample.

    Returns
    -------
    list of GapEpisode
        In time order, traverses and bounces alike.
    """
    t, tb, a = _as_truth(truth_t, theta_b, alpha)
    side = _side(tb, a)
    inside = side == 0
    edges = np.diff(inside.astype(np.int8))
    starts = list(np.flatnonzero(edges == 1) + 1)
    stops = list(np.flatnonzero(edges == -1) + 1)
    if inside[0]:
        starts.insert(0, 0)
    if inside[-1]:
        stops.append(len(t))
    out = []
    for j, e in zip(starts, stops):
        j, e = int(j), int(e)
        s_from = int(side[j - 1]) if j > 0 else 0
        s_to = int(side[e]) if e < len(t) else 0
        t0 = _leave_instant(t, tb, a, j, e, s_from) if s_from else math.nan
        t1 = _reach_instant(t, tb, a, e - 1, j, s_to) if s_to else math.nan
        out.append(GapEpisode(t0, t1, s_from, s_to, j, e))
    return out


def traverses(truth_t: ArrayLike, theta_b: ArrayLike,
              alpha: Union[float, ArrayLike]) -> List[Traverse]:
    """Backlash traverses of the truth (SPEC section 5: t_enter, t_contact).

    Parameters
    ----------
    truth_t : array of float
        Truth instants (s), strictly increasing, >= 1 kHz.
    theta_b : array of float
        True backlash position (rad).
    alpha : float or array of float
        True half gap (rad).

    Returns
    -------
    list of Traverse
        The gap episodes that go from one contact side to the other, in
        time order (see the module notes for the sub-sample instants).
    """
    return [Traverse(ep.t_start, ep.t_end, ep.side_to, ep.k_start, ep.k_end)
            for ep in gap_episodes(truth_t, theta_b, alpha) if ep.is_traverse]


# ----------------------------------------------------------------- alpha
@dataclasses.dataclass(frozen=True)
class AlphaErrors:
    """Relative size errors |alpha_hat - alpha| / alpha.

    Attributes
    ----------
    per_traverse : list of float or None
        Error after each traverse (None: no finite estimate by then).
    instants : list of float
        Evaluation instant of each (s).
    end : float or None
        Error of the last estimate.
    t_end : float
        Instant of the last estimate (s).
    """

    per_traverse: List[Optional[float]]
    instants: List[float]
    end: Optional[float]
    t_end: float


def _held(t: np.ndarray, y: np.ndarray, instant: float, strict: bool) -> Optional[float]:
    """Last sample of y at (or, strict, before) instant; None if none or not finite."""
    k = int(np.searchsorted(t, instant, side='left' if strict else 'right')) - 1
    if k < 0 or not math.isfinite(y[k]):
        return None
    return float(y[k])


def alpha_errors(alpha_t: ArrayLike, alpha_hat: ArrayLike, alpha_true: float,
                 traverse_list: Sequence[Traverse],
                 at: Union[str, float] = 'before_next') -> AlphaErrors:
    """Size-estimate error after each traverse and at the end (SPEC section 5).

    Parameters
    ----------
    alpha_t : array of float
        Instants of the size estimates (s), non-decreasing.
    alpha_hat : array of float
        Estimated half gap (rad); NaN where not yet available.
    alpha_true : float
        True half gap (rad), > 0.
    traverse_list : sequence of Traverse
        From :func:`traverses`.
    at : 'before_next' or float
        Evaluation instant after a traverse: just before the next traverse's
        t_enter (the last traverse: the last estimate), or ``t_contact + at``
        seconds, capped the same way.

    Returns
    -------
    AlphaErrors
        Per-traverse and end errors (-).
    """
    t = np.asarray(alpha_t, dtype=float)
    y = np.asarray(alpha_hat, dtype=float)
    if t.ndim != 1 or y.shape != t.shape or not len(t):
        raise ValueError(f'alpha_t and alpha_hat must be 1-D arrays of one length >= 1, got '
                         f'{t.shape} and {y.shape}')
    if np.any(np.diff(t) < 0) or not np.all(np.isfinite(t)):
        raise ValueError('alpha_t must be finite and non-decreasing')
    if not (math.isfinite(alpha_true) and alpha_true > 0):
        raise ValueError(f'alpha_true must be > 0, got {alpha_true!r}')
    if not (at == 'before_next' or (isinstance(at, (int, float)) and math.isfinite(at)
                                    and at >= 0)):
        raise ValueError(f"at must be 'before_next' or a delay >= 0 (s), got {at!r}")

    def err(v: Optional[float]) -> Optional[float]:
        return None if v is None else abs(v - alpha_true) / alpha_true

    per, instants = [], []
    for j, tr in enumerate(traverse_list):
        nxt = traverse_list[j + 1].t_enter if j + 1 < len(traverse_list) else None
        if at == 'before_next':
            instant, strict = (nxt, True) if nxt is not None else (float(t[-1]), False)
        else:
            instant, strict = tr.t_contact + float(at), False
            if nxt is not None and instant >= nxt:
                instant, strict = nxt, True
        if instant > t[-1]:
            instant, strict = float(t[-1]), False
        instants.append(float(instant))
        per.append(err(_held(t, y, instant, strict)))
    end = err(float(y[-1])) if math.isfinite(y[-1]) else None
    return AlphaErrors(per, instants, end, float(t[-1]))


def traverses_to_converge(errors: Sequence[Optional[float]], tol: float = 0.05) -> Optional[int]:
    """First traverse (1-based) after which every alpha_error stays <= tol.

    Parameters
    ----------
    errors : sequence of float or None
        Per-traverse alpha_error (None counts as not converged).
    tol : float
        Relative error bound (-), 5 % by default.

    Returns
    -------
    int or None
        The 1-based traverse count, None if the last error is above tol (or
        there are no traverses).
    """
    first = None
    for k in range(len(errors), 0, -1):
        e = errors[k - 1]
        if e is None or not e <= tol:
            break
        first = k
    return first


# ----------------------------------------------------------------- theta_b
def theta_b_rms_error(truth_t: ArrayLike, theta_b_true: ArrayLike, est_t: ArrayLike,
                      theta_b_hat: ArrayLike, alpha: Union[float, ArrayLike]) -> Optional[float]:
    """RMS of theta_b_hat - theta_b over the true gap episodes, divided by alpha.

    Parameters
    ----------
    truth_t, theta_b_true : array of float
        Truth instants (s) and backlash position (rad).
    est_t, theta_b_hat : array of float
        Estimate instants (s, increasing) and estimated position (rad);
        linearly interpolated to the truth instants when the bases differ.
    alpha : float or array of float
        True half gap (rad); scalar or per truth sample.

    Returns
    -------
    float or None
        The relative RMS error (-); None when no gap sample of the truth lies
        within the estimate's span.
    """
    t, tb, a = _as_truth(truth_t, theta_b_true, alpha)
    te = np.asarray(est_t, dtype=float)
    ye = np.asarray(theta_b_hat, dtype=float)
    if te.ndim != 1 or ye.shape != te.shape or not len(te):
        raise ValueError(f'est_t and theta_b_hat must be 1-D arrays of one length >= 1, got '
                         f'{te.shape} and {ye.shape}')
    if np.any(np.diff(te) < 0):
        raise ValueError('est_t must be non-decreasing')
    inside = _side(tb, a) == 0
    if te.shape == t.shape and np.array_equal(te, t):
        est = ye
    else:
        inside &= (t >= te[0]) & (t <= te[-1])
        est = np.interp(t, te, ye)
    if not np.any(inside):
        return None
    rel = (est[inside] - tb[inside]) / a[inside]
    if not np.all(np.isfinite(rel)):
        raise ValueError('theta_b_hat is not finite inside a gap episode of the truth')
    return float(np.sqrt(np.mean(rel * rel)))


# ----------------------------------------------------------------- contact instants
@dataclasses.dataclass(frozen=True)
class ContactTimeErrors:
    """Contact-instant errors of the estimator, one per traverse.

    Attributes
    ----------
    errors : list of float or None
        |t_switch - t_contact| (s); None where the estimator did not switch.
    switch_times : list of float or None
        The estimator's switch instants used (s).
    median, max : float or None
        Over the traverses with a switch (s).
    missed : int
        Traverses without a switch.
    """

    errors: List[Optional[float]]
    switch_times: List[Optional[float]]
    median: Optional[float]
    max: Optional[float]
    missed: int


def contact_switches(est_t: ArrayLike, est_mode_is_contact: ArrayLike) -> np.ndarray:
    """Instants the estimator switches from backlash to contact mode (s).

    Parameters
    ----------
    est_t : array of float
        Estimate instants (s), increasing.
    est_mode_is_contact : array of bool
        Mode per estimate: True contact, False backlash.

    Returns
    -------
    ndarray
        ``est_t[k]`` for every k with mode False at k-1 and True at k.
    """
    t = np.asarray(est_t, dtype=float)
    mode = np.asarray(est_mode_is_contact).astype(bool)
    if t.ndim != 1 or mode.shape != t.shape:
        raise ValueError(f'est_t and est_mode_is_contact must be 1-D arrays of one length, got '
                         f'{t.shape} and {mode.shape}')
    return t[1:][mode[1:] & ~mode[:-1]]


def contact_time_errors(traverse_list: Sequence[Traverse], est_t: Optional[ArrayLike] = None,
                        est_mode_is_contact: Optional[ArrayLike] = None,
                        switch_times: Optional[ArrayLike] = None) -> ContactTimeErrors:
    """Error of the estimated contact instant of each traverse (SPEC section 5).

    Parameters
    ----------
    traverse_list : sequence of Traverse
        From :func:`traverses`.
    est_t, est_mode_is_contact : array, optional
        Estimate instants (s) and mode (True contact); the switches are the
        first contact-mode samples after backlash-mode ones.
    switch_times : array of float, optional
        The estimator's own (e.g. interpolated, sub-sample) instants of its
        backlash-to-contact switches (s); used instead of the mode signal.

    Returns
    -------
    ContactTimeErrors
        Per traverse |t_switch - t_contact| (s) for the first switch at or
        after its t_enter and before the next traverse's t_enter.
    """
    if switch_times is not None:
        sw = np.sort(np.asarray(switch_times, dtype=float).ravel())
        if not np.all(np.isfinite(sw)):
            raise ValueError('switch_times must be finite')
    elif est_t is not None and est_mode_is_contact is not None:
        sw = contact_switches(est_t, est_mode_is_contact)
    else:
        raise ValueError('give switch_times, or est_t and est_mode_is_contact')
    errors: List[Optional[float]] = []
    used: List[Optional[float]] = []
    for j, tr in enumerate(traverse_list):
        stop = traverse_list[j + 1].t_enter if j + 1 < len(traverse_list) else math.inf
        k = int(np.searchsorted(sw, tr.t_enter, side='left'))
        if k < len(sw) and sw[k] < stop:
            used.append(float(sw[k]))
            errors.append(abs(float(sw[k]) - tr.t_contact))
        else:
            used.append(None)
            errors.append(None)
    found = [e for e in errors if e is not None]
    return ContactTimeErrors(errors, used, float(np.median(found)) if found else None,
                             float(np.max(found)) if found else None,
                             sum(e is None for e in errors))


# ----------------------------------------------------------------- summary
def estimation_summary(truth_t: ArrayLike, theta_b_true: ArrayLike,
                       alpha_true: Union[float, ArrayLike], *,
                       alpha_t: Optional[ArrayLike] = None, alpha_hat: Optional[ArrayLike] = None,
                       est_t: Optional[ArrayLike] = None, theta_b_hat: Optional[ArrayLike] = None,
                       est_mode_is_contact: Optional[ArrayLike] = None,
                       switch_times: Optional[ArrayLike] = None,
                       at: Union[str, float] = 'before_next', tol: float = 0.05) -> dict:
    """All estimation metrics of SPEC section 5 as a JSON-ready mapping.

    Parameters
    ----------
    truth_t, theta_b_true : array of float
        Truth instants (s, >= 1 kHz) and backlash position (rad).
    alpha_true : float or array of float
        True half gap (rad); an array (the truth ``alpha`` column) must be
        constant.
    alpha_t, alpha_hat : array of float, optional
        Size estimates (s, rad); without them the alpha keys are None.
    est_t, theta_b_hat : array of float, optional
        State estimates (s, rad); without them theta_b_rms_error is None.
    est_mode_is_contact : array of bool, optional
        Estimator mode on ``est_t`` (True contact).
    switch_times : array of float, optional
        Sub-sample switch instants (s), preferred over the mode signal.
    at : 'before_next' or float
        alpha evaluation instant, see :func:`alpha_errors`.
    tol : float
        Convergence bound of traverses_to_converge (-).

    Returns
    -------
    dict
        Keys :data:`SUMMARY_KEYS`: ``alpha_error`` (end, -),
        ``alpha_error_per_traverse`` (list), ``traverses_to_converge``
        (int), ``theta_b_rms_error`` (-), ``contact_time_error_median`` and
        ``_max`` (s), ``contact_time_errors`` (list, s), ``traverses``
        (list of {t_enter, t_contact, side, traverse_time}),
        ``contact_time_missed`` (count), ``alpha_eval_times`` (s),
        ``n_traverses``, ``n_gap_episodes``. Unavailable values are None.
    """
    a = np.asarray(alpha_true, dtype=float)
    if a.ndim and not np.all(a == a.flat[0]):
        raise ValueError('alpha_true varies over the truth; give a constant half gap')
    alpha = float(a.flat[0])
    episodes = gap_episodes(truth_t, theta_b_true, alpha)
    trav = [Traverse(e.t_start, e.t_end, e.side_to, e.k_start, e.k_end)
            for e in episodes if e.is_traverse]
    out: dict = {k: None for k in SUMMARY_KEYS}
    out['traverses'] = [tr.as_dict() for tr in trav]
    out['n_traverses'] = len(trav)
    out['n_gap_episodes'] = len(episodes)
    if alpha_hat is not None:
        if alpha_t is None:
            raise ValueError('alpha_hat needs alpha_t')
        ae = alpha_errors(alpha_t, alpha_hat, alpha, trav, at=at)
        out['alpha_error'] = ae.end
        out['alpha_error_per_traverse'] = ae.per_traverse
        out['alpha_eval_times'] = ae.instants
        out['traverses_to_converge'] = traverses_to_converge(ae.per_traverse, tol)
    if theta_b_hat is not None:
        if est_t is None:
            raise ValueError('theta_b_hat needs est_t')
        out['theta_b_rms_error'] = theta_b_rms_error(truth_t, theta_b_true, est_t, theta_b_hat,
                                                     alpha)
    if switch_times is not None or (est_t is not None and est_mode_is_contact is not None):
        ce = contact_time_errors(trav, est_t, est_mode_is_contact, switch_times)
        out['contact_time_errors'] = ce.errors
        out['contact_time_error_median'] = ce.median
        out['contact_time_error_max'] = ce.max
        out['contact_time_missed'] = ce.missed
    return out
