"""Aligning the ECS log to the pulse time base (thesis Paper VI, section 3.3).

The engine control system (ECS) logs the torque request, its calculated
engine torque and its own engine speed every 10 ms on its own clock, which
may be offset from the pulse timer, with jittering stamps. Paper VI: "the
ECS time values are shifted so that the ECS and oscilloscope speed signals
match". Here:

1. :func:`edge_angle` turns the engine edge stamps into an angle: 2 pi/N
   per tooth pitch, where the number of pitches of each edge interval comes
   from its ratio to the local median interval (1 for a normal tooth,
   ``missing + 1`` across the gap of a 60-2 wheel, 2 after a lost edge);
   spurious edges (an interval split into two non-whole parts) are dropped.
2. :func:`pulse_speed_model` predicts the ECS speed signal from that angle:
   the mean speed over ``speed_window`` seconds ending at the (shifted) ECS
   stamp, or, with ``speed_window = 0``, the instantaneous speed
   (a central difference over ``smoothing`` seconds).
3. :func:`estimate_ecs_offset` finds the shift of the ECS stamps that
   minimises the (trimmed) RMS mismatch: a coarse grid over
   +-``max_offset``, then a bounded Brent (golden-section/parabolic) search
   around the best grid point.

What the ECS speed signal means is not in the data: an instantaneous speed
and a mean over the preceding period W fit equally well, with offsets W/2
apart (on ``external_drive_a`` the residuals differ by 0.3 %). It is a
property of the ECS: this project takes the ECS speed to be the mean over
the last ECS period (what a tooth-period counter delivers; this project's
simulator logs it so, and ``external_drive_a`` fits it with an offset of
~0), which is the default (``speed_window=None``: the median ECS period);
give ``speed_window = 0`` for an ECS that logs an instantaneous speed.

Sign convention: ``ecs_t + offset`` is on the pulse time base. An ECS clock
that runs ``d`` seconds ahead of the pulse timer (``--ecs-clock-offset d``
of ``powertrain_sim.generate``) gives ``offset = -d``;
:attr:`SyncResult.ecs_clock_offset` is ``d``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, Mapping, Optional, Tuple

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.optimize import minimize_scalar

__all__ = ['EdgeAngle', 'SyncResult', 'edge_angle', 'box_smoothed_angle', 'pulse_speed_model',
           'estimate_ecs_offset', 'estimate_dataset_offset', 'apply_offset', 'ecs_period']

TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------- angle from edges
@dataclasses.dataclass(frozen=True)
class EdgeAngle:
    """Angle of a tooth wheel at its (cleaned) edge instants.

    Attributes
    ----------
    t : ndarray
        Edge instants kept (s), strictly increasing.
    theta : ndarray
        Angle at those instants (rad), 0 at the first edge; the missing
        teeth and lost edges are counted in (linear in time across them).
    pitches : ndarray of int
        Tooth pitches spanned by each interval (``len(t) - 1`` values).
    gaps : int
        Intervals of ``missing + 1`` pitches or more (the tooth gap, possibly
        with a lost edge next to it), 0 when ``missing`` is 0.
    lost : int
        Pitches not explained by the tooth gap (lost edges).
    spurious : int
        Edges dropped as spurious.
    """

    t: np.ndarray
    theta: np.ndarray
    pitches: np.ndarray
    gaps: int
    lost: int
    spurious: int


def _rolling_median(p: np.ndarray, window: int) -> np.ndarray:
    """Centred running median of p over ``window`` values (odd), ends reflected."""
    half = window // 2
    if len(p) <= half:
        return np.full(len(p), float(np.median(p)))
    padded = np.concatenate([p[half:0:-1], p, p[-2:-half - 2:-1]])
    return np.median(sliding_window_view(padded, window), axis=1)


def _wholeness(r: float) -> float:
    """Distance of a pitch ratio from the nearest whole number >= 1."""
    return abs(r - max(round(r), 1))


def _spurious_pass(t: np.ndarray, window: int, tol: float) -> np.ndarray:
    """Indices of edges to drop in one pass (at most one per neighbourhood)."""
    p = np.diff(t)
    r = p / _rolling_median(p, window)
    bad = np.flatnonzero((r < 0.6) | (np.abs(r - np.maximum(np.round(r), 1)) > tol))
    drop: list = []
    touched: set = set()
    for k in bad:
        k = int(k)
        if k in touched:
            continue
        left = _wholeness(r[k - 1] + r[k]) if k > 0 else math.inf
        right = _wholeness(r[k] + r[k + 1]) if k + 1 < len(r) else math.inf
        best = min(left, right)
        if best <= tol:
            edge = k if left <= right else k + 1   # merge interval k with its left/right one
        elif r[k] < 0.6 and k in (0, len(r) - 1):
            edge = 0 if k == 0 else k + 1          # a spurious first or last edge
        else:
            continue                               # cannot explain it: keep the edge
        drop.append(edge)
        touched.update((edge - 2, edge - 1, edge, edge + 1))
    return np.array(sorted(set(drop)), dtype=int)


def edge_angle(edge_t: np.ndarray, teeth: int, missing: int = 0, window: int = 9,
               tol: float = 0.25, max_passes: int = 4) -> EdgeAngle:
    """Angle of a tooth wheel from its edge stamps (thesis Paper VI eq. 8).

    Parameters
    ----------
    edge_t : array of float
        Edge stamps (s), strictly increasing.
    teeth : int
        Teeth per revolution including the missing ones (60 on a 60-2 wheel).
    missing : int
        Missing teeth (2 on a 60-2 wheel; 0 on the ABS wheel).
    window : int
        Length of the running median of the edge intervals that serves as
        the local tooth period (odd, >= 3).
    tol : float
        An interval whose ratio to the local period is farther than this
        from a whole number is suspect (a spurious edge splits a period).
    max_passes : int
        Passes of the spurious-edge removal.

    Returns
    -------
    EdgeAngle
        Cleaned instants, angle (rad) and what was found.

    Raises
    ------
    ValueError
        Fewer than 3 edges, times not strictly increasing, bad tooth counts.
    """
    t = np.asarray(edge_t, dtype=float)
    if t.ndim != 1 or len(t) < 3:
        raise ValueError(f'edge_angle: need at least 3 edge stamps, got {t.size}')
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError('edge_angle: edge stamps must be finite and strictly increasing')
    if teeth < 3 or not 0 <= missing < teeth - 2:
        raise ValueError(f'edge_angle: invalid tooth wheel {teeth}-{missing}')
    window = max(3, int(window) | 1)
    dropped = 0
    for _ in range(max_passes):
        drop = _spurious_pass(t, window, tol)
        if not len(drop):
            break
        t = np.delete(t, drop)
        dropped += len(drop)
    p = np.diff(t)
    pitches = np.maximum(np.round(p / _rolling_median(p, window)), 1).astype(np.int64)
    gaps = int(np.count_nonzero(pitches >= missing + 1)) if missing > 0 else 0
    lost = int(np.sum(pitches - 1)) - gaps * missing
    theta = np.concatenate([[0.0], np.cumsum(pitches)]) * (TWO_PI / teeth)
    return EdgeAngle(t=t, theta=theta, pitches=pitches, gaps=gaps, lost=max(lost, 0),
                     spurious=dropped)


# ----------------------------------------------------------------- speed model
class _IntervalIndex:
    """``searchsorted(t, x, side='right') - 1`` for sorted ``t``: the same integers, faster.

    The alignment asks for 120 000 instants per shift tried, in 800 000 edges: a binary search
    each (20 halvings, most of them cache misses) was a third of its time. Here a table of
    uniform time buckets (two per edge) gives each instant the count of the edges in the buckets
    before its own, and vector passes step it over the edges of its bucket that are not after it.
    The bucket of a time is one monotone floating-point expression for edges and instants alike,
    so an edge in an earlier bucket is before the instant and the first guess never overshoots;
    the passes stop when no index moves, i.e. at ``t[j] <= x < t[j + 1]``: the binary search's
    answer for every element. Non-finite instants go to the binary search.
    """

    __slots__ = ('_t', '_next', '_start', '_t0', '_scale', '_last')

    def __init__(self, t: np.ndarray) -> None:
        self._t = t
        self._next = np.concatenate((t, [math.inf]))      # _next[i] = t[i], i = 0..n; inf past the end
        n_buckets = 2 * len(t)
        span = float(t[-1] - t[0])
        self._t0 = float(t[0])
        self._scale = n_buckets / span if span > 0 else 0.0
        self._last = n_buckets - 1
        self._start = np.zeros(n_buckets, dtype=np.intp)  # edges in the buckets before each bucket
        np.cumsum(np.bincount(self._bucket(t), minlength=n_buckets)[:-1], out=self._start[1:])

    def _bucket(self, x: np.ndarray) -> np.ndarray:
        b = ((x - self._t0) * self._scale).astype(np.intp)
        return np.clip(b, 0, self._last, out=b)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        if not np.isfinite(x).all():
            return np.searchsorted(self._t, x, side='right') - 1
        i = self._start[self._bucket(x)]    # edges before x: a count that is never too high
        nxt = self._next
        while True:                          # count the edges at or before x: i = searchsorted
            up = nxt[i] <= x
            if not up.any():
                return i - 1
            i += up


class _BoxSmoothedAngle:
    """The running mean of the angle over ``width`` (see :func:`box_smoothed_angle`)."""

    __slots__ = ('_t', '_theta', '_area', '_slope', '_last', '_index', '_half', '_width')

    def __init__(self, angle: EdgeAngle, width: float) -> None:
        t, theta = angle.t, angle.theta
        dt = np.diff(t)
        self._t, self._theta = t, theta
        self._slope = np.diff(theta) / dt
        self._area = np.concatenate([[0.0], np.cumsum(0.5 * (theta[1:] + theta[:-1]) * dt)])
        self._last = len(dt) - 1
        self._index = _IntervalIndex(t)
        self._half = 0.5 * float(width)
        self._width = width

    def _integral(self, x: np.ndarray) -> np.ndarray:
        """Integral of the (piecewise-linear) angle from the first edge to x (rad s)."""
        t = self._t
        x = np.clip(x, t[0], t[-1])
        j = np.clip(self._index(x), 0, self._last)
        u = x - t[j]
        return self._area[j] + self._theta[j] * u + 0.5 * self._slope[j] * u * u

    def __call__(self, times) -> np.ndarray:
        times = np.asarray(times, dtype=float)
        return (self._integral(times + self._half) - self._integral(times - self._half)) / self._width

    def slope(self, times: np.ndarray, ahead: float, back: float, span: float) -> np.ndarray:
        """``(self(times + ahead) - self(times - back)) / span`` for 1-D ``times``: the same numbers, faster.

        The four integrals go in one call, interleaved per element: the edges around an instant
        and the instant ``span`` before it share cache lines, which separate calls fetch again.
        They go :data:`_CHUNK` instants at a time: the temporaries then stay under glibc's mmap
        threshold (128 KiB) and are reused from the heap; whole-length ones (1 MB at 30 000
        instants) were mapped and faulted in afresh, 1.5 million page faults and 4 s of system
        time in a 600 s replay's alignment.
        """
        half, width = self._half, self._width
        out = np.empty(len(times))
        for a in range(0, len(times), _CHUNK):
            y1 = times[a:a + _CHUNK] + ahead
            y2 = times[a:a + _CHUNK] - back
            x = np.empty((len(y1), 4))
            x[:, 0] = y1 + half
            x[:, 1] = y1 - half
            x[:, 2] = y2 + half
            x[:, 3] = y2 - half
            i = self._integral(x)
            out[a:a + _CHUNK] = ((i[:, 0] - i[:, 1]) / width - (i[:, 2] - i[:, 3]) / width) / span
        return out


#: instants per block of :meth:`_BoxSmoothedAngle.slope`: 4 x 4000 doubles = 125 KiB
_CHUNK = 4000


def box_smoothed_angle(angle: EdgeAngle, width: float) -> Callable[[np.ndarray], np.ndarray]:
    """Angle averaged over a sliding window of ``width`` seconds.

    The angle between edges is linear in time; its running mean over
    ``width`` (exact, from the piecewise-quadratic integral) averages the
    tooth position errors over the teeth passing in ``width`` and makes the
    angle, and a speed taken from it, smooth in time.

    Parameters
    ----------
    angle : EdgeAngle
        Angle at the edge instants.
    width : float
        Averaging window (s); 0 returns the linear interpolant.

    Returns
    -------
    callable
        ``f(times)`` -> mean angle over ``[t - width/2, t + width/2]`` (rad).
        Times are clamped to the edge span.
    """
    t, theta = angle.t, angle.theta
    if width <= 0:
        return lambda times: np.interp(times, t, theta)
    return _BoxSmoothedAngle(angle, width)


def pulse_speed_model(angle: EdgeAngle, speed_window: float = 0.0, smoothing: float = 0.005,
                      angle_smoothing: float = 0.002
                      ) -> Tuple[Callable[[np.ndarray], np.ndarray], float, float]:
    """Model of the ECS speed signal computed from the pulse angle.

    Parameters
    ----------
    angle : EdgeAngle
        Angle from :func:`edge_angle`.
    speed_window : float
        0: the ECS speed is the instantaneous speed at its stamp; > 0: it is
        the mean speed over this many seconds ending at its stamp (s).
    smoothing : float
        Length of the central difference that stands for the instantaneous
        speed (s).
    angle_smoothing : float
        Width of the running mean applied to the angle first (s), see
        :func:`box_smoothed_angle`. Without it the tooth position errors
        make the mismatch rough on the scale of one tooth period and bias
        the fitted shift by a fraction of a millisecond.

    Returns
    -------
    model : callable
        ``model(times)`` -> speed (rad/s) at pulse-time instants.
    before, after : float
        How far before and after an instant the model reads the edges (s).
    """
    if not (math.isfinite(speed_window) and speed_window >= 0):
        raise ValueError(f'speed_window must be a finite number >= 0, got {speed_window!r}')
    if not (math.isfinite(angle_smoothing) and angle_smoothing >= 0):
        raise ValueError(f'angle_smoothing must be a finite number >= 0, got {angle_smoothing!r}')
    if speed_window > 0:
        back, ahead = float(speed_window), 0.0
    else:
        if not (math.isfinite(smoothing) and smoothing > 0):
            raise ValueError(f'smoothing must be > 0, got {smoothing!r}')
        back = ahead = 0.5 * float(smoothing)
    smooth = box_smoothed_angle(angle, angle_smoothing)
    span = back + ahead
    blocked = isinstance(smooth, _BoxSmoothedAngle)     # not with angle_smoothing 0 (np.interp)

    def model(times: np.ndarray) -> np.ndarray:
        times = np.asarray(times, dtype=float)
        if blocked and times.ndim == 1:
            return smooth.slope(times, ahead, back, span)
        return (smooth(times + ahead) - smooth(times - back)) / span

    margin = 0.5 * angle_smoothing
    return model, back + margin, ahead + margin


def ecs_period(ecs_t: np.ndarray) -> float:
    """Median interval of the ECS stamps (s)."""
    d = np.diff(np.asarray(ecs_t, dtype=float))
    if not len(d):
        raise ValueError('ecs_period: need at least 2 ECS stamps')
    return float(np.median(d))


# ----------------------------------------------------------------- the fit
@dataclasses.dataclass(frozen=True)
class SyncResult:
    """Result of :func:`estimate_ecs_offset`.

    Attributes
    ----------
    offset : float
        Shift (s) to add to the ECS stamps to put them on the pulse time base
        (NaN when nothing could be fitted).
    residual_rms : float
        Trimmed RMS of (ECS speed - pulse speed) at the offset (rad/s).
    n_used : int
        ECS samples in the fit.
    ok : bool
        Whether the offset can be trusted.
    reason : str
        Why not, when ``ok`` is False ('' otherwise).
    speed_gain : float
        Least-squares gain ECS speed / pulse speed at the offset (-); far
        from 1 hints at a unit (rpm) or tooth-count mistake.
    contrast : float
        Median of the coarse-grid objective over its minimum (-): how well
        the offset is determined (about 1 for a constant speed).
    speed_window : float
        ECS speed model used (s, 0 instantaneous).
    edges : EdgeAngle or None
        The cleaned engine angle (gap, lost and spurious edge counts).
    """

    offset: float
    residual_rms: float
    n_used: int
    ok: bool
    reason: str = ''
    speed_gain: float = math.nan
    contrast: float = math.nan
    speed_window: float = 0.0
    edges: Optional[EdgeAngle] = dataclasses.field(default=None, repr=False)

    @property
    def ecs_clock_offset(self) -> float:
        """How far the ECS clock runs ahead of the pulse timer (s), ``-offset``."""
        return -self.offset


def _trimmed_rms(res: np.ndarray, trim: float) -> float:
    """Trimmed RMS of the residuals ``res``, which it overwrites (squared and sorted in place: the
    alignment's temporaries are a fault-in each, see :meth:`_BoxSmoothedAngle.slope`)."""
    sq = np.multiply(res, res, out=res)
    sq.sort()
    keep = max(1, int(math.ceil(len(sq) * (1.0 - trim))))
    return float(math.sqrt(np.mean(sq[:keep])))


def _failed(reason: str, n_used: int = 0, speed_window: float = 0.0,
            edges: Optional[EdgeAngle] = None) -> SyncResult:
    return SyncResult(math.nan, math.nan, n_used, False, reason, speed_window=speed_window,
                      edges=edges)


def _usable(ecs_t: np.ndarray, ecs_speed: np.ndarray, edges: EdgeAngle, before: float,
            after: float, max_offset: float) -> np.ndarray:
    """ECS samples whose model window stays within the edges for every offset."""
    lo = edges.t[0] + max_offset + before
    hi = edges.t[-1] - max_offset - after
    return np.isfinite(ecs_speed) & (ecs_t >= lo) & (ecs_t <= hi)


def _check_inputs(engine_edge_t, ecs_t, ecs_speed, max_offset, grid_step) -> Tuple:
    edge_t = np.asarray(engine_edge_t, dtype=float)
    t = np.asarray(ecs_t, dtype=float)
    s = np.asarray(ecs_speed, dtype=float) if ecs_speed is not None else np.full(t.shape, np.nan)
    if t.ndim != 1 or s.shape != t.shape:
        raise ValueError(f'ecs_t and ecs_speed must be 1-D arrays of one length, got {t.shape} '
                         f'and {s.shape}')
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        raise ValueError('ecs_t must be finite and strictly increasing')
    if not (math.isfinite(max_offset) and max_offset > 0):
        raise ValueError(f'max_offset must be > 0, got {max_offset!r}')
    if not (math.isfinite(grid_step) and 0 < grid_step <= max_offset):
        raise ValueError(f'grid_step must be in (0, max_offset], got {grid_step!r}')
    return edge_t, t, s


def _quality(offset: float, best: float, grid: np.ndarray, values: np.ndarray, spread: float,
             gain: float, max_offset: float, grid_step: float, max_rel_residual: float,
             min_contrast: float, max_gain_error: float) -> Tuple[float, str]:
    """Contrast of the minimum and the reason it is not trustworthy ('' if it is)."""
    contrast = float(np.median(values)) / best if best > 0 else math.inf
    if not abs(gain - 1.0) <= max_gain_error:
        return contrast, (f'the ECS speed is {gain:.3f} times the pulse speed: unit (rpm?) or '
                          'tooth count wrong')
    if abs(offset) > max_offset - 0.5 * grid_step:
        return contrast, (f'best offset {offset:+.4f} s is at the edge of the search range '
                          f'+-{max_offset} s: the true offset may lie outside it')
    if contrast < min_contrast:
        return contrast, (f'offset not determined: the mismatch hardly depends on the shift '
                          f'(contrast {contrast:.2f} < {min_contrast}); too little speed '
                          'variation?')
    if best > max_rel_residual * spread:
        return contrast, (f'poor fit: residual {best:.3g} rad/s against a speed spread of '
                          f'{spread:.3g} rad/s')
    far = np.abs(grid - offset) > 10 * grid_step
    is_min = np.r_[False, (values[1:-1] <= values[:-2]) & (values[1:-1] <= values[2:]), False]
    rivals = far & is_min & (values < 1.5 * best)
    if np.any(rivals):
        other = float(grid[rivals][np.argmin(values[rivals])])
        return contrast, (f'ambiguous: another shift ({other:+.4f} s) fits almost as well as '
                          f'{offset:+.4f} s')
    return contrast, ''


def _minimise(objective: Callable[[float], float], max_offset: float,
              grid_step: float) -> Tuple[float, float, np.ndarray, np.ndarray]:
    """Coarse grid over +-max_offset, then a bounded Brent search around its best point.

    Returns the offset (s), the objective there, and the grid with its values.
    """
    grid = np.arange(-max_offset, max_offset + 0.5 * grid_step, grid_step)
    values = np.array([objective(o) for o in grid])
    k = int(np.argmin(values))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    fit = minimize_scalar(objective, bounds=(lo, hi), method='bounded', options={'xatol': 1e-6})
    if fit.fun <= values[k]:
        return float(fit.x), float(fit.fun), grid, values
    return float(grid[k]), float(values[k]), grid, values


def estimate_ecs_offset(engine_edge_t: np.ndarray, teeth: int, missing: int,
                        ecs_t: np.ndarray, ecs_speed: Optional[np.ndarray],
                        max_offset: float = 1.0, speed_window: Optional[float] = None,
                        smoothing: float = 0.005, angle_smoothing: float = 0.002,
                        grid_step: float = 0.005,
                        trim: float = 0.01, min_samples: int = 50,
                        max_rel_residual: float = 0.05, min_contrast: float = 3.0,
                        max_gain_error: float = 0.1) -> SyncResult:
    """Shift of the ECS stamps that makes the ECS and pulse speeds match.

    Parameters
    ----------
    engine_edge_t : array of float
        Engine tooth-edge stamps on the pulse time base (s).
    teeth, missing : int
        Engine tooth wheel: teeth per revolution including the missing ones,
        and the missing ones (60, 2).
    ecs_t : array of float
        ECS stamps on the ECS clock (s), strictly increasing.
    ecs_speed : array of float or None
        ECS engine speed (rad/s); None or all NaN when the log has none.
    max_offset : float
        Search range of the shift, +-max_offset (s).
    speed_window : float or None
        What the ECS speed is: 0 the instantaneous speed at the stamp, > 0
        the mean over this many seconds ending at the stamp (s); None (the
        default) the mean over one ECS period; see the module notes.
    smoothing : float
        Central-difference length standing for the instantaneous speed (s).
    angle_smoothing : float
        Running-mean width applied to the pulse angle (s), see
        :func:`pulse_speed_model`.
    grid_step : float
        Step of the coarse grid (s).
    trim : float
        Fraction of the largest squared residuals left out of the objective
        (robustness to a bad ECS sample or a miscounted tooth) (-).
    min_samples : int
        Fewest usable ECS samples.
    max_rel_residual : float
        ``ok`` needs residual_rms <= max_rel_residual * std(ECS speed).
    min_contrast : float
        ``ok`` needs the median grid objective >= min_contrast * minimum.
    max_gain_error : float
        ``ok`` needs |speed_gain - 1| <= max_gain_error.

    Returns
    -------
    SyncResult
        ``offset`` (s) such that ``ecs_t + offset`` is on the pulse time
        base, the fit's residual (rad/s), the samples used and whether the
        result is trustworthy (with the reason when not).

    Raises
    ------
    ValueError
        Malformed inputs (lengths, times not increasing, bad settings).
    """
    edge_t, t, s = _check_inputs(engine_edge_t, ecs_t, ecs_speed, max_offset, grid_step)
    if speed_window is None:
        speed_window = ecs_period(t) if len(t) > 1 else 0.0
    if not np.any(np.isfinite(s)):
        return _failed('the ECS log has no engine_speed signal', speed_window=speed_window)
    edges = edge_angle(edge_t, teeth, missing)
    model, before, after = pulse_speed_model(edges, speed_window, smoothing, angle_smoothing)
    use = _usable(t, s, edges, before, after, max_offset)
    n = int(np.count_nonzero(use))
    if n < min_samples:
        return _failed(f'only {n} ECS samples overlap the engine edges within +-{max_offset} s '
                       f'(need {min_samples})', n, speed_window, edges)
    tu, su = t[use], s[use]
    spread = float(np.std(su))
    if spread <= 1e-9 * max(1.0, float(np.max(np.abs(su)))):
        return _failed('the ECS engine speed is constant: nothing to match', n, speed_window,
                       edges)

    def objective(offset: float) -> float:
        res = model(tu + offset)
        res -= su
        return _trimmed_rms(res, trim)

    offset, best, grid, values = _minimise(objective, max_offset, grid_step)
    m = model(tu + offset)
    gain = float(np.dot(m, su) / np.dot(m, m)) if np.dot(m, m) > 0 else math.nan
    contrast, reason = _quality(offset, best, grid, values, spread, gain, max_offset, grid_step,
                                max_rel_residual, min_contrast, max_gain_error)
    return SyncResult(offset=offset, residual_rms=best, n_used=n, ok=not reason, reason=reason,
                      speed_gain=gain, contrast=contrast, speed_window=float(speed_window),
                      edges=edges)


def estimate_dataset_offset(dataset, **kwargs) -> SyncResult:
    """:func:`estimate_ecs_offset` on a :class:`backlash_estimator.dataset_io.Dataset`.

    Parameters
    ----------
    dataset : Dataset
        A loaded data set (engine edges, ECS log, vehicle tooth counts).
    **kwargs
        Passed on (``max_offset``, ``speed_window``, ...).

    Returns
    -------
    SyncResult
        Not ``ok`` when the ECS log has no ``engine_speed`` column.
    """
    v = dataset.vehicle
    speed = dataset.ecs['engine_speed'] if dataset.has_engine_speed else None
    return estimate_ecs_offset(dataset.engine_t, v.engine_teeth, v.engine_missing_teeth,
                               dataset.ecs['t'], speed, **kwargs)


def apply_offset(ecs: Mapping[str, np.ndarray], offset: float) -> Dict[str, np.ndarray]:
    """Copy of an ECS log with its stamps moved to the pulse time base.

    Parameters
    ----------
    ecs : mapping of arrays
        ECS log with a ``t`` column (s).
    offset : float
        Shift to add (s), :attr:`SyncResult.offset`.

    Returns
    -------
    dict of ndarray
        The same columns, ``t`` shifted.
    """
    if not math.isfinite(offset):
        raise ValueError(f'apply_offset: offset must be finite, got {offset!r}')
    out = {k: np.array(v, copy=True) for k, v in ecs.items()}
    out['t'] = np.asarray(ecs['t'], dtype=float) + offset
    return out
