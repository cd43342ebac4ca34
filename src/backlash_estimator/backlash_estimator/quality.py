"""Quality verdict on a replayed drive: can the estimate be trusted?

A data set can parse cleanly and still be wrong: spurious edges, a wrong
tooth count in the vehicle file, time stamps in milliseconds, an ECS log on
another clock or in other units. Each of these leaves a trace the replay can
see. :func:`assess` turns the traces into **gates**, each ``ok``,
``degraded`` or ``invalid`` with its reason in words, and the verdict is the
worst gate:

==================  ===========================================================
gate                what is compared (thresholds: :class:`QualityThresholds`)
==================  ===========================================================
``overlap``         time spans of engine edges, wheel edges and ECS log (after
                    the clock alignment): their common window against the
                    longest span; no common window at all is bad input
                    (:class:`~.dataset_io.DatasetError`, exit 2)
``edges_engine``,   share of edges the decoder rejected (spurious, duplicate,
``edges_wheel``     backwards, invalid) or re-inserted (lost) per sensor
``gap_pattern``     engine: re-synchronisations per detected gap (the gap of
                    the 60-2 wheel must come every revolution where the
                    vehicle file says)
``gear_ratio``      median pulse-derived omega_m / omega_l while driving
                    against the vehicle's ``i``: a wrong tooth count of either
                    wheel (or a wrong ``i``) scales it
``ecs_speed``       ECS ``engine_speed`` against the pulse-derived speed
                    (gain: units, scale) and the ECS clock offset found
                    (:mod:`.ecs_sync`): degraded when the clock cannot be
                    checked (no column, speed in rpm, too little speed
                    variation), invalid when the speeds disagree at every
                    shift or the best shift lies at the search range's edge
``traverses``       traverses the size estimate rests on (0: no estimate at
                    all, the value is the initial guess)
``innovations``     normalised innovation squared of both filters against the
                    value their model expects (1); the data do not fit the
                    model when it is far larger
``alpha_range``     alpha_hat at its lower clamp (the offsets crossed)
``alpha_spread``    spread of the per-traverse estimates relative to alpha
==================  ===========================================================

The thresholds are in ``config/quality.yaml`` (``replay --quality FILE``);
README's "When the estimate is not valid" explains what to do about each.

:func:`alpha_uncertainty` gives alpha_hat's uncertainty: the filter's
sigma, the spread of the per-traverse estimates, the traverses it rests on
and the shift a +-10 % error of the shaft stiffness ``k`` would cause
(two size estimators with the model changed, run beside the chain's on its
inputs: :func:`stiffness_shadows`).
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import List, Optional

import numpy as np

from backlash_common.vehicle import Vehicle, config_dir

from .params import ParamSpec, ValidatedParams
from .size_estimator import SizeEstimator, SizeParams

__all__ = ['QualityThresholds', 'Check', 'Verdict', 'assess', 'alpha_uncertainty',
           'per_traverse_estimates', 'load_thresholds', 'default_thresholds_path', 'LEVELS',
           'OK', 'DEGRADED', 'INVALID']

OK, DEGRADED, INVALID = 'ok', 'degraded', 'invalid'
LEVELS = (OK, DEGRADED, INVALID)


def _pos(v: float) -> bool:
    return v > 0


def _share(v: float) -> bool:
    return 0 <= v <= 1


@dataclasses.dataclass(frozen=True)
class QualityThresholds(ValidatedParams):
    """Thresholds of the quality gates (``config/quality.yaml``, section ``quality``).

    Each ``*_degraded`` / ``*_invalid`` pair: beyond the first the verdict is
    at least ``degraded``, beyond the second ``invalid``.
    """

    edge_share_degraded: float = 0.01   #: rejected + re-inserted edges / edges (-)
    edge_share_invalid: float = 0.05    #: (-)
    gap_resync_invalid: float = 0.02    #: engine re-synchronisations per gap (-)
    ratio_error_invalid: float = 0.03   #: |omega_m/omega_l / i - 1| while driving (-)
    ratio_min_speed: float = 1.0        #: wheel speed above which the ratio is taken (rad/s)
    speed_gain_degraded: float = 0.05   #: |ECS speed / pulse speed - 1| (-)
    min_traverses: int = 3              #: fewer traverses: degraded (0: invalid)
    nis_degraded: float = 3.0           #: innovation ratio (1 = as the model expects)
    nis_invalid: float = 30.0           #: (-)
    overlap_degraded: float = 0.9       #: common window / longest span (-)
    overlap_invalid: float = 0.1        #: (-)
    min_common_s: float = 10.0          #: shorter common window: degraded (s)
    spread_degraded: float = 0.15       #: std of per-traverse estimates / alpha (-)
    spread_invalid: float = 0.5         #: (-)

    SOURCE = 'quality'
    SPEC = {
        'edge_share_degraded': ParamSpec('edge share for degraded (-)', _share, 'within [0, 1]'),
        'edge_share_invalid': ParamSpec('edge share for invalid (-)', _share, 'within [0, 1]'),
        'gap_resync_invalid': ParamSpec('resyncs per gap for invalid (-)', _share, 'within [0, 1]'),
        'ratio_error_invalid': ParamSpec('gear ratio error for invalid (-)', _share, 'within [0, 1]'),
        'ratio_min_speed': ParamSpec('wheel speed for the ratio (rad/s)', lambda v: 0 <= v <= 100,
                                     'within [0, 100] rad/s'),
        'speed_gain_degraded': ParamSpec('ECS speed gain error for degraded (-)', _share,
                                         'within [0, 1]'),
        'min_traverses': ParamSpec('traverses below which degraded', lambda v: 1 <= v <= 1000,
                                   'within [1, 1000]'),
        'nis_degraded': ParamSpec('innovation ratio for degraded (-)', _pos, '> 0'),
        'nis_invalid': ParamSpec('innovation ratio for invalid (-)', _pos, '> 0'),
        'overlap_degraded': ParamSpec('overlap share for degraded (-)', _share, 'within [0, 1]'),
        'overlap_invalid': ParamSpec('overlap share for invalid (-)', _share, 'within [0, 1]'),
        'min_common_s': ParamSpec('shortest common window (s)', lambda v: 0 <= v <= 1e5,
                                  'within [0, 1e5] s'),
        'spread_degraded': ParamSpec('relative spread for degraded (-)', _pos, '> 0'),
        'spread_invalid': ParamSpec('relative spread for invalid (-)', _pos, '> 0'),
    }


def default_thresholds_path() -> Path:
    """config/quality.yaml."""
    return config_dir() / 'quality.yaml'


def load_thresholds(path: Optional[Path] = None) -> QualityThresholds:
    """Thresholds from a YAML file (section ``quality``); errors name the file and key."""
    from backlash_common.yamlio import load_yaml_file
    path = Path(path) if path is not None else default_thresholds_path()
    data = load_yaml_file(path)  # errors name the file, line and column
    if not isinstance(data, dict) or set(data) != {'quality'} or not isinstance(data['quality'], dict):
        raise ValueError(f'{path}: expected one section "quality:" with the thresholds')
    try:
        th = QualityThresholds.from_mapping(data['quality'])
    except ValueError as exc:
        raise ValueError(f'{path}: {exc}') from exc
    for hi, lo in (('overlap_degraded', 'overlap_invalid'),):
        if getattr(th, lo) > getattr(th, hi):
            raise ValueError(f'{path}: quality.{lo} ({getattr(th, lo)}) must not exceed '
                             f'quality.{hi} ({getattr(th, hi)})')
    for lo, hi in (('edge_share_degraded', 'edge_share_invalid'), ('nis_degraded', 'nis_invalid'),
                   ('spread_degraded', 'spread_invalid')):
        if getattr(th, lo) > getattr(th, hi):
            raise ValueError(f'{path}: quality.{lo} ({getattr(th, lo)}) must not exceed '
                             f'quality.{hi} ({getattr(th, hi)})')
    return th


@dataclasses.dataclass(frozen=True)
class Check:
    """One gate: its level, the reason in words and the figure behind it."""

    gate: str
    level: str
    text: str
    value: Optional[float] = None

    def as_dict(self) -> dict:
        """JSON form."""
        return {'gate': self.gate, 'level': self.level, 'text': self.text, 'value': self.value}


@dataclasses.dataclass(frozen=True)
class Verdict:
    """Result of :func:`assess`: the worst level and every check."""

    level: str
    checks: List[Check]

    @property
    def reasons(self) -> List[str]:
        """Texts of the checks that are not ``ok``, worst first."""
        bad = [c for c in self.checks if c.level != OK]
        bad.sort(key=lambda c: -LEVELS.index(c.level))
        return [f'{c.gate}: {c.text}' for c in bad]


def _worst(levels) -> str:
    return max(levels, key=LEVELS.index, default=OK)


def _level(value: float, degraded: Optional[float], invalid: Optional[float]) -> str:
    if invalid is not None and value > invalid:
        return INVALID
    if degraded is not None and value > degraded:
        return DEGRADED
    return OK


# ------------------------------------------------------------------ the gates
def check_overlap(spans: dict, th: QualityThresholds) -> Check:
    """Common window of the streams' time spans (s) against the longest span.

    ``spans`` maps a stream name to (first, last) stamp (s), on one time base.
    """
    lo = max(s[0] for s in spans.values())
    hi = min(s[1] for s in spans.values())
    longest = max(s[1] - s[0] for s in spans.values())
    common = max(hi - lo, 0.0)
    share = common / longest if longest > 0 else 0.0
    text = (f'the streams share {common:.1f} s, {100 * share:.0f} % of the longest span ('
            + ', '.join(f'{k} {a:.3f}..{b:.3f} s' for k, (a, b) in spans.items()) + ')')
    lengths = {k: b - a for k, (a, b) in spans.items()}
    shortest = min(lengths.values())
    if shortest > 0 and longest > 100 * shortest:
        name = max(lengths, key=lengths.get)
        text += (f'; {name} spans {longest / shortest:.0f} x the shortest: its stamps are not in '
                 'seconds (milliseconds?)')
        return Check('overlap', INVALID, text, share)
    if share < th.overlap_invalid:
        return Check('overlap', INVALID, text + '; the logs hardly overlap: from different drives '
                     'or clocks?', share)
    if common < th.min_common_s:
        return Check('overlap', DEGRADED, text + f'; a short drive (under {th.min_common_s:g} s)',
                     share)
    if share < th.overlap_degraded:
        return Check('overlap', DEGRADED, text, share)
    return Check('overlap', OK, text, share)


def edge_shares(counters: dict, sensor: str) -> tuple:
    """(rejected, re-inserted, share) of a sensor's edges from the decoder counters."""
    c = {k[len(sensor) + 1:]: v for k, v in counters.items() if k.startswith(sensor + '_')}
    rejected = sum(int(c.get(k, 0)) for k in ('spurious', 'duplicates', 'backwards', 'invalid'))
    inserted = int(c.get('lost', 0))
    total = int(c.get('accepted', 0)) + rejected
    return rejected, inserted, (rejected + inserted) / total if total else 1.0


def check_edges(counters: dict, sensor: str, th: QualityThresholds) -> Check:
    """Share of the sensor's edges rejected or re-inserted by the decoder."""
    rejected, inserted, share = edge_shares(counters, sensor)
    text = (f'{rejected} edges rejected and {inserted} re-inserted, {100 * share:.2f} % of the '
            f'{sensor} edges (limits {100 * th.edge_share_degraded:g} / '
            f'{100 * th.edge_share_invalid:g} %)')
    return Check(f'edges_{sensor}', _level(share, th.edge_share_degraded, th.edge_share_invalid),
                 text, share)


def check_gap_pattern(counters: dict, vehicle: Vehicle, th: QualityThresholds) -> Check:
    """Engine re-synchronisations per detected gap of the tooth wheel."""
    wheel = f'{vehicle.engine_teeth}-{vehicle.engine_missing_teeth}'
    if vehicle.engine_missing_teeth == 0:
        return Check('gap_pattern', OK, f'engine wheel {wheel} has no gap to check')
    if counters.get('engine_counted'):
        return Check('gap_pattern', OK, f'tooth indexes of the {wheel} wheel from the sender\'s decoder '
                     '(a CAN bridge: it synchronised on the gap); not checked again')
    gaps = int(counters.get('engine_gaps', 0))
    resyncs = int(counters.get('engine_resyncs', 0))
    if gaps == 0:
        return Check('gap_pattern', INVALID, f'no gap of the {wheel} engine wheel found: tooth count '
                     'or missing teeth of vehicle.yaml wrong?', None)
    share = resyncs / gaps
    text = (f'{resyncs} re-synchronisations in {gaps} gaps of the {wheel} wheel')
    if share > th.gap_resync_invalid:
        return Check('gap_pattern', INVALID, text + ': the gap is not where the vehicle file puts '
                     'it (engine_teeth / engine_missing_teeth wrong?)', share)
    return Check('gap_pattern', OK, text, share)


def check_gear_ratio(cols: dict, vehicle: Vehicle, th: QualityThresholds) -> Check:
    """Median pulse-derived omega_m / omega_l while driving against ``i``."""
    from .column_store import MemoryColumns
    if not hasattr(cols, 'chunks'):
        cols = MemoryColumns({k: cols[k] for k in ('omega_m_hat', 'omega_l_hat')})
    ratios = []             # over the columns a piece at a time: only the moving samples' ratios are held
    for c in cols.chunks(rows=65536):
        om_m = np.asarray(c['omega_m_hat'], float)
        om_l = np.asarray(c['omega_l_hat'], float)
        sel = np.abs(om_l) > th.ratio_min_speed
        ratios.append(om_m[sel] / om_l[sel])
    ratios = np.concatenate(ratios) if ratios else np.zeros(0)
    if len(ratios) < 100:
        return Check('gear_ratio', DEGRADED, f'the wheels turned faster than {th.ratio_min_speed:g} '
                     'rad/s for fewer than 100 samples: tooth counts not checked', None)
    ratio = float(np.median(ratios))
    err = ratio / vehicle.i - 1.0
    text = (f'pulse speeds give omega_m / omega_l = {ratio:.3f}, the vehicle file i = '
            f'{vehicle.i:g} ({100 * err:+.1f} %)')
    if abs(err) > th.ratio_error_invalid:
        hint = ('; engine_teeth, wheel_teeth or i of vehicle.yaml wrong, or the edge stamps of '
                'one sensor not in seconds?')
        return Check('gear_ratio', INVALID, text + hint, err)
    return Check('gear_ratio', OK, text, err)


def check_ecs_speed(sync, has_speed: bool, th: QualityThresholds) -> Check:
    """ECS speed against the pulse speed: gain (units) and clock alignment."""
    if not has_speed or sync is None:
        return Check('ecs_speed', DEGRADED, 'ecs.csv has no engine_speed column (or the alignment '
                     'was switched off): the ECS clock and units are not checked')
    gain = sync.speed_gain
    if sync.ok:
        text = (f'ECS clock aligned by {sync.offset:+.4f} s, ECS speed {gain:.3f} x the pulse '
                'speed')
        lvl = OK if abs(gain - 1) <= th.speed_gain_degraded else DEGRADED
        return Check('ecs_speed', lvl, text, gain)
    text = f'ECS clock not aligned: {sync.reason}'
    level = DEGRADED
    if math.isfinite(gain) and abs(gain - 1) > 0.1:
        rpm = abs(gain - 60 / (2 * math.pi)) < 0.05 * 60 / (2 * math.pi)
        if rpm:
            text += '; engine_speed in rpm instead of rad/s? (the clock is then not checked)'
        else:
            # the speeds disagree at every shift within the search range: the
            # ECS log is not on this drive's time base, or a tooth count is wrong
            level = INVALID
    elif sync.reason.startswith(('best offset', 'poor fit')):
        level = INVALID  # the ECS clock is off by more than the search range, or the data disagree
    return Check('ecs_speed', level, text, gain if math.isfinite(gain) else None)


def check_traverses(traverses: int, th: QualityThresholds) -> Check:
    """Traverses the size estimate rests on."""
    if traverses == 0:
        return Check('traverses', INVALID, 'no traverse estimated from both contact sides: there is '
                     'no estimate, only the initial guess', 0)
    text = f'the estimate rests on {traverses} traverses'
    if traverses < th.min_traverses:
        return Check('traverses', DEGRADED, text + f' (fewer than {th.min_traverses})', traverses)
    return Check('traverses', OK, text, traverses)


def check_innovations(innovations: dict, th: QualityThresholds) -> Check:
    """Innovation ratio (mean NIS / its expectation) of both filters."""
    figures = {'size estimator': innovations.get('size', {}).get('nis_ratio')}
    for mode, d in innovations.get('state', {}).items():
        figures[f'state estimator in {mode}'] = d.get('nis_ratio')
    figures = {k: v for k, v in figures.items() if v is not None}
    if not figures:
        return Check('innovations', INVALID, 'no filter update to check', None)
    worst_name, worst = max(figures.items(), key=lambda kv: kv[1])
    text = ('innovations / expected: ' + ', '.join(f'{k} {v:.2f}' for k, v in figures.items())
            + f' (limits {th.nis_degraded:g} / {th.nis_invalid:g})')
    lvl = _level(worst, th.nis_degraded, th.nis_invalid)
    if lvl != OK:
        text += f'; the {worst_name} sees data its model does not explain'
    return Check('innovations', lvl, text, worst)


def check_alpha_range(alpha: float, traverses: int, params: SizeParams, vehicle: Vehicle) -> Check:
    """alpha_hat at its lower clamp is no size of a gap."""
    if traverses > 0 and alpha <= params.alpha_min + 1e-9:
        return Check('alpha_range', INVALID, f'alpha_hat = {alpha:g} rad sits at its lower clamp '
                     '(size.alpha_min): the offsets crossed, the model does not fit the data', alpha)
    return Check('alpha_range', OK, f'alpha_hat = {alpha:.5f} rad', alpha)


def check_spread(unc: dict, th: QualityThresholds) -> Check:
    """Spread of the per-traverse estimates relative to alpha_hat."""
    spread = unc.get('alpha_spread_rad')
    alpha = unc.get('alpha_hat_rad')
    if spread is None or not alpha:
        return Check('alpha_spread', OK, 'too few traverses for a spread', None)
    rel = spread / alpha
    text = (f'per-traverse estimates spread {spread:.5f} rad, {100 * rel:.1f} % of alpha_hat '
            f'(limits {100 * th.spread_degraded:g} / {100 * th.spread_invalid:g} %)')
    return Check('alpha_spread', _level(rel, th.spread_degraded, th.spread_invalid), text, rel)


# ------------------------------------------------------------------ uncertainty
def per_traverse_estimates(t: np.ndarray, alpha: np.ndarray, size_mode: np.ndarray) -> list:
    """alpha_hat after each traverse, once both contact sides were estimated.

    An estimation phase (``est+``/``est-``) may pause and resume on the same
    side; the estimate of a traverse is alpha_hat at the end of the last
    phase before the estimated side changes (and at the end of the drive).

    Parameters
    ----------
    t, alpha, size_mode : array
        Size-estimator outputs at its rate: time (s), alpha_hat (rad) and
        mode index (0 wait+, 1 wait-, 2 est+, 3 est-).

    Returns
    -------
    list of (float, float)
        (time s, alpha_hat rad), one per traverse.
    """
    mode = np.asarray(size_mode, dtype=int)
    est = mode >= 2
    ends = [k for k in range(len(est)) if est[k] and (k + 1 == len(est) or not est[k + 1])]
    out = []
    sides = set()
    for j, k in enumerate(ends):
        sides.add(int(mode[k]))
        last_of_side = j + 1 == len(ends) or int(mode[ends[j + 1]]) != int(mode[k])
        if last_of_side and len(sides) == 2:
            out.append((float(t[k]), float(alpha[k])))
    return out


def filter_sigma(size_mode: np.ndarray, size_est: SizeEstimator, alpha0: float) -> float:
    """Standard deviation of alpha_hat from the filter's own covariance (rad).

    Each offset theta_o+/- is a random walk (eqs. 22-23, intensity
    ``q_theta_o``); while its side is estimated the stationary filter holds
    its variance at the DARE value p_oo, otherwise it grows by q dt a step.
    Tracked as a scalar filter per offset whose measurement variance
    r = p_oo (p_oo + q dt) / (q dt) makes p_oo its fixed point, starting
    from a prior sigma of the initial guess alpha0 on alpha; then
    sigma_alpha = sqrt(var+ + var-) / 2 (eq. 21, offsets independent).
    """
    p = size_est.params
    qdt = p.q_theta_o * size_est.dt
    p_oo = float(size_est.P[6, 6])
    r = p_oo * (p_oo + qdt) / qdt
    var = [2.0 * alpha0 ** 2 + p_oo] * 2
    for m in np.asarray(size_mode, dtype=int):
        var[0] += qdt
        var[1] += qdt
        if m >= 2:
            s = m - 2  # 0: est+ (theta_o+), 1: est- (theta_o-)
            var[s] = 1.0 / (1.0 / var[s] + 1.0 / r)
    return 0.5 * math.sqrt(var[0] + var[1])


#: the stiffness error whose shift of alpha_hat the uncertainty reports (-)
STIFFNESS_ERROR = 0.10


def stiffness_shadows(size_est: SizeEstimator, stiffness_error: float = STIFFNESS_ERROR) -> dict:
    """Size estimators with the shaft stiffness off by -/+``stiffness_error`` (otherwise ``size_est``'s
    model and tuning), to run beside it on the same inputs (the estimation loop's ``shadows``): their
    final alpha_hat gives :func:`alpha_uncertainty`'s ``alpha_stiffness_shift_rad``."""
    v = size_est.vehicle
    return {f'{name}_{round(100 * stiffness_error)}pct': SizeEstimator(v.replace(k=v.k * f), size_est.params)
            for name, f in (('k_minus', 1 - stiffness_error), ('k_plus', 1 + stiffness_error))}


def alpha_uncertainty(cols: dict, size_every: int, size_est: SizeEstimator, traverses: int,
                      stiffness_alphas: Optional[dict] = None) -> dict:
    """Uncertainty of the final alpha_hat (rad; keys carry the unit).

    Parameters
    ----------
    cols : dict
        The replay's output columns (state-estimator rate).
    size_every : int
        State steps per size step.
    size_est : SizeEstimator
        The estimator that ran (its model, tuning and covariance).
    traverses : int
        Traverses it counted.
    stiffness_alphas : dict, optional
        The final alpha_hat (rad) of each of :func:`stiffness_shadows` run beside it on its inputs:
        with it (and a traverse) the shift for a stiffness error is reported.
    """
    t = np.asarray(cols['t'])[::size_every]
    a = np.asarray(cols['alpha_hat'])[::size_every]
    mode = np.asarray(cols['size_mode'], dtype=int)[::size_every]
    alpha = float(np.asarray(cols['alpha_hat'])[-1])
    per = per_traverse_estimates(t, a, mode)
    values = [v for _, v in per]
    # the first estimates still carry the initial guess: the spread is
    # taken over the later half (at least 3 values)
    tail = values[len(values) // 2:] if len(values) >= 6 else values
    out = {
        'alpha_hat_rad': alpha, 'alpha_hat_deg': math.degrees(alpha),
        'alpha_sigma_filter_rad': filter_sigma(mode, size_est, size_est.vehicle.alpha),
        'alpha_spread_rad': float(np.std(tail, ddof=1)) if len(tail) >= 3 else None,
        'alpha_traverses': int(traverses),
        'alpha_per_traverse': [{'t_s': tt, 'alpha_rad': v} for tt, v in per],
        'alpha_stiffness_shift_rad': None,
    }
    if traverses > 0 and stiffness_alphas:
        out['alpha_stiffness_shift_rad'] = {name: a - alpha for name, a in stiffness_alphas.items()}
    return out


def assess(*, spans: dict, counters: dict, vehicle: Vehicle, cols: dict, sync, has_speed: bool,
           traverses: int, innovations: dict, uncertainty: dict, size_params: SizeParams,
           thresholds: QualityThresholds) -> Verdict:
    """Run every gate and return the verdict (the worst level) with all checks."""
    th = thresholds
    checks = [check_overlap(spans, th), check_edges(counters, 'engine', th),
              check_edges(counters, 'wheel', th), check_gap_pattern(counters, vehicle, th),
              check_gear_ratio(cols, vehicle, th), check_ecs_speed(sync, has_speed, th),
              check_traverses(traverses, th), check_innovations(innovations, th),
              check_alpha_range(uncertainty['alpha_hat_rad'], traverses, size_params, vehicle),
              check_spread(uncertainty, th)]
    return Verdict(_worst(c.level for c in checks), checks)
