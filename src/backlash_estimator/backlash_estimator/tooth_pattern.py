"""Online learning of a tooth wheel's flank-position pattern ("segment adaptation").

A real tooth wheel's flanks are not exactly 2 pi / N apart: machining and
mounting leave each tooth k a fixed angle error e_k (ABS wheels: about
1 mrad). The edge of tooth k comes when the shaft is at
``theta_k + e_k``, not at the nominal ``theta_k = 2 pi count / N`` of eq. 8
(Paper VI). In the backlash gap the wheel side moves only ~2 alpha, a few
teeth, so a 1.5 mrad flank error is 1-3 ms of contact-time error. The
pattern is fixed in angle while the powertrain's motion is smooth in time,
so it can be learnt from the edges themselves, as engine controllers do for
misfire detection:

- keep the last ``window`` edges (default one revolution, so the window
  holds every tooth once and the pattern's mean, which is not observable,
  drops out);
- fit a polynomial of degree ``degree`` in time to their nominal angles
  (least squares): the smooth motion;
- the residual of the window's centre edge, ``r = theta_k - fit(t_k)``, is
  ``-e_k`` plus the fit's error; average it per tooth over the last
  ``memory`` revolutions (a running mean, then exponential forgetting with
  weight 1 / memory);
- correct each new edge to ``theta_k + e_hat_k`` once tooth k has at least
  ``min_samples`` residuals. The pattern is kept zero-mean.

This is open loop: the learner sees only nominal angles, never its own
corrections, so it cannot drift. (Fitting the motion to the corrected
angles instead, to stop the polynomial absorbing part of the pattern's
slow harmonics, was tried: end to end it was worse. So was weighting
each residual by the inverse of its window's fit error.)

The fits depend on the nominal angles only, so :meth:`correct_batch`
computes them for a whole recording at once (numpy) and gives the same
result as :meth:`correct` edge by edge: offline replay and the node agree. Windows that do not describe a smooth
motion are not used: edges further apart than ``max_window_time`` (slow
wheel), a time gap (standstill, lost pulses: the window restarts), or a fit
whose residual RMS exceeds ``max_residual`` (a transient the polynomial does
not follow). The tooth index is the decoder's count modulo N: an edge the
decoder miscounts (a lost edge it did not detect) shifts the pattern; the
forgetting relearns it within ``memory`` revolutions.

Limitation: a polynomial over one revolution also fits most of the
pattern's first harmonic (one period per revolution, e.g. an eccentric
wheel), which therefore stays mostly unlearnt. Measured on the reference
estimation drive (ABS wheel, 1.5 mrad flank errors): 15 % of the first
harmonic learnt, the rest of the pattern to 4-5 % of its size within 4 s;
all harmonics together 19-22 % error, against 100 % without learning.

Only the wheel sensor needs it on the reference car: the engine's flank
errors are divided by the gear ratio i in theta_m / i - theta_l.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Optional

import numpy as np

__all__ = ['ToothPatternLearner', 'make_pattern_learner', 'split_pattern_params']

TWO_PI = 2.0 * math.pi


class ToothPatternLearner:
    """Learn and remove the per-tooth flank errors of one tooth wheel.

    Parameters
    ----------
    teeth : int
        Teeth per revolution including missing ones (-); the tooth index is
        ``round(angle / (2 pi / teeth)) mod teeth``.
    window : int
        Edges per fit (-); 0 means one revolution of real teeth.
    degree : int
        Degree of the polynomial in time (-), 1..5.
    memory : int
        Revolutions the per-tooth mean remembers (-).
    min_samples : int
        Residuals per tooth before its correction is applied (-).
    max_window_time : float
        Longest window (s) used for learning; slower motion is not smooth
        enough over a revolution. Edges more than a quarter of it apart
        restart the window (a standstill or lost pulses).
    max_residual : float
        Largest residual RMS (rad) of a fit that is used.
    missing : int
        Missing teeth (-): the window of one revolution holds teeth - missing edges.

    Attributes
    ----------
    counters : dict
        ``fits`` used, ``rejected_time`` (window too long, or restarted
        after a gap or a time stamp not after the last), ``rejected_residual``.
    """

    def __init__(self, teeth: int, window: int = 0, degree: int = 3, memory: int = 30,
                 min_samples: int = 3, max_window_time: float = 1.0, max_residual: float = 0.01,
                 missing: int = 0):
        teeth, missing = int(teeth), int(missing)
        if teeth < 3 or not 0 <= missing < teeth - 2:
            raise ValueError(f'tooth pattern: invalid tooth count {teeth}-{missing}')
        window = int(window) or teeth - missing
        checks = (('window', window, window >= int(degree) + 3, f'>= degree + 3 = {int(degree) + 3}'),
                  ('degree', degree, 1 <= int(degree) <= 5, 'within [1, 5]'),
                  ('memory', memory, int(memory) >= 1, '>= 1'),
                  ('min_samples', min_samples, int(min_samples) >= 1, '>= 1'),
                  ('max_window_time', max_window_time,
                   math.isfinite(max_window_time) and max_window_time > 0, '> 0 s'),
                  ('max_residual', max_residual, math.isfinite(max_residual) and max_residual > 0,
                   '> 0 rad'))
        for key, val, ok, what in checks:
            if not ok:
                raise ValueError(f'tooth pattern: {key} must be {what}, got {val!r}')
        self.teeth = teeth
        self.pitch = TWO_PI / teeth
        self.window = window
        self.degree = int(degree)
        self.memory = int(memory)
        self.min_samples = int(min_samples)
        self.max_window_time = float(max_window_time)
        self.max_gap = self.max_window_time / 4
        self.max_residual = float(max_residual)
        self._buf: deque = deque(maxlen=window)
        self._n = [0] * teeth        # residuals per tooth (-), capped at memory
        self._m = [0.0] * teeth      # mean residual per tooth (rad): -e_k + const
        self._sum_learnt = 0.0       # sum of _m over the learnt teeth (rad)
        self._learnt = 0             # learnt teeth (-)
        self.counters = {'fits': 0, 'rejected_time': 0, 'rejected_residual': 0}
        self._fit_ms = 0.0
        self._centre = window // 2

    # ---------------------------------------------------------------- results
    @property
    def learnt_teeth(self) -> int:
        """Teeth whose correction is applied (-)."""
        return self._learnt

    @property
    def correction(self) -> np.ndarray:
        """Learnt flank error e_hat per tooth (rad), zero-mean over the learnt
        teeth; 0 for teeth not learnt yet."""
        off = self._sum_learnt / self._learnt if self._learnt else 0.0
        return np.array([off - m if n >= self.min_samples else 0.0 for n, m in zip(self._n, self._m)])

    @property
    def pattern_rms(self) -> float:
        """RMS of the learnt pattern (rad)."""
        c = self.correction
        return float(np.sqrt(np.mean(c * c)))

    @property
    def fit_rms(self) -> float:
        """Running RMS of the fits' residuals, pattern included (rad)."""
        return math.sqrt(self._fit_ms)

    def tooth(self, angle: float) -> int:
        """Tooth index of an edge angle (-)."""
        return int(round(angle / self.pitch)) % self.teeth

    def reset(self) -> None:
        """Forget the window (not the pattern)."""
        self._buf.clear()

    def forget(self) -> None:
        """Forget the pattern and the window: the tooth index is no longer known
        (the decoder restarted; edges lost on the way it re-inserts, keeping the count). Learnt again
        within ``min_samples`` revolutions; no correction until then."""
        self._buf.clear()
        self._n = [0] * self.teeth
        self._m = [0.0] * self.teeth
        self._sum_learnt = 0.0
        self._learnt = 0
        self.counters['forgotten'] = self.counters.get('forgotten', 0) + 1

    # ---------------------------------------------------------------- learning
    def _fits(self, tw: np.ndarray, aw: np.ndarray) -> np.ndarray:
        """Residuals (rad) of the polynomial fits of windows (rows of tw, aw)."""
        c = self._centre
        tt = tw - tw[:, c:c + 1]
        aa = aw - aw[:, c:c + 1]
        scale = np.maximum(np.maximum(-tt[:, :1], tt[:, -1:]), 1e-9)
        x = tt / scale
        d = self.degree
        v = np.empty(x.shape + (d + 1,))                        # Vandermonde (n, W, d+1)
        v[..., 0] = 1.0
        for i in range(1, d + 1):
            v[..., i] = v[..., i - 1] * x
        vt = v.transpose(0, 2, 1)
        coef = np.linalg.solve(vt @ v, vt @ aa[..., None])       # least squares, normal equations
        return aa - (v @ coef)[..., 0]                          # nominal - smooth: -e_k

    def _learn(self, k: int, r: float, ms: float) -> None:
        """Add residual r (rad) of tooth k; ms the fit's mean square (rad^2)."""
        self.counters['fits'] += 1
        self._fit_ms += (ms - self._fit_ms) / min(self.counters['fits'], 10 * self.window)
        n = self._n[k]
        was = n >= self.min_samples
        if was:
            self._sum_learnt -= self._m[k]
        n = min(n + 1, self.memory)
        self._n[k] = n
        self._m[k] += (r - self._m[k]) / n   # running mean, then forgetting with weight 1/memory
        if n >= self.min_samples:
            self._sum_learnt += self._m[k]
            if not was:
                self._learnt += 1

    def _corrected(self, k: int, angle: float) -> float:
        if self._n[k] < self.min_samples:
            return angle
        return angle + self._sum_learnt / self._learnt - self._m[k]

    def correct(self, t: float, angle: float) -> float:
        """Learn from one edge and return its corrected angle (rad).

        Parameters
        ----------
        t : float
            Edge instant (s).
        angle : float
            Nominal tooth angle of the edge from the decoder (rad).
        """
        buf = self._buf
        if buf and not 0.0 < t - buf[-1][0] <= self.max_gap:
            buf.clear()
            self.counters['rejected_time'] += 1
        buf.append((t, angle))
        if len(buf) == self.window:
            if buf[-1][0] - buf[0][0] > self.max_window_time:
                self.counters['rejected_time'] += 1
            else:
                arr = np.asarray(buf)
                res = self._fits(arr[None, :, 0], arr[None, :, 1])[0]
                ms = float(np.mean(res * res))
                if ms > self.max_residual ** 2:
                    self.counters['rejected_residual'] += 1
                else:
                    self._learn(self.tooth(float(arr[self._centre, 1])), float(res[self._centre]), ms)
        return self._corrected(self.tooth(angle), angle)

    def correct_batch(self, t, angle) -> np.ndarray:
        """:meth:`correct` over many edges in time order, the fits vectorised.

        Parameters
        ----------
        t, angle : array of float
            Edge instants (s) and nominal tooth angles (rad).

        Returns
        -------
        ndarray
            Corrected angles (rad), as :meth:`correct` would return them.
        """
        t = np.asarray(t, dtype=float)
        a = np.asarray(angle, dtype=float)
        n_e = len(t)
        out = a.copy()
        if n_e == 0:
            return out
        w = self.window
        # edges in the buffer (from a previous call) come first
        prev = np.asarray(self._buf, dtype=float).reshape(-1, 2)
        tt = np.concatenate([prev[:, 0], t])
        aa = np.concatenate([prev[:, 1], a])
        p = len(prev)
        d = np.diff(tt)
        bad = ~((d > 0.0) & (d <= self.max_gap))          # restarts before edge j + 1
        start = np.zeros(len(tt), dtype=np.int64)         # first edge of each edge's window run
        if len(tt) > 1:
            idx = np.where(bad, np.arange(1, len(tt)), 0)
            start[1:] = np.maximum.accumulate(idx)
        ends = np.arange(p, len(tt))
        full = ends - start[p:] + 1 >= w
        ends = ends[full]
        fitted = np.zeros(len(tt), dtype=bool)
        res_c = np.zeros(len(tt))
        ms_all = np.zeros(len(tt))
        long_ = np.zeros(len(tt), dtype=bool)
        if len(ends):
            dur = tt[ends] - tt[ends - w + 1]
            long_[ends[dur > self.max_window_time]] = True
            ok = ends[dur <= self.max_window_time]
            if len(ok):
                rows = ok[:, None] - w + 1 + np.arange(w)
                res = self._fits(tt[rows], aa[rows])
                ms = np.mean(res * res, axis=1)
                fitted[ok] = True
                res_c[ok] = res[:, self._centre]
                ms_all[ok] = ms
        bad_before = np.concatenate([[False], bad])
        max_ms = self.max_residual ** 2
        pitch, teeth, c = self.pitch, self.teeth, self._centre
        for j in range(p, len(tt)):
            if bad_before[j]:
                self.counters['rejected_time'] += 1
            if long_[j]:
                self.counters['rejected_time'] += 1
            elif fitted[j]:
                if ms_all[j] > max_ms:
                    self.counters['rejected_residual'] += 1
                else:
                    self._learn(int(round(aa[j - w + 1 + c] / pitch)) % teeth, float(res_c[j]),
                                float(ms_all[j]))
            k = int(round(aa[j] / pitch)) % teeth
            out[j - p] = self._corrected(k, float(aa[j]))
        keep = max(int(start[-1]), len(tt) - w)   # the buffer as correct() would leave it
        self._buf.clear()
        self._buf.extend(zip(tt[keep:].tolist(), aa[keep:].tolist()))
        return out


#: Prefilter-section keys that configure the learner, and the learner's argument each sets.
PATTERN_KEYS = {'learn_pattern': None, 'pattern_memory': 'memory'}


def split_pattern_params(section: Optional[dict]) -> tuple[dict, dict]:
    """Split a sensor's prefilter section into prefilter and learner keys.

    ``learn_pattern`` (bool) switches the learner on, ``pattern_memory``
    (revolutions) sets its memory; all other keys belong to the prefilter.
    """
    pf = dict(section or {})
    pat = {k: pf.pop(k) for k in list(pf) if k in PATTERN_KEYS}
    if 'learn_pattern' in pat and not isinstance(pat['learn_pattern'], bool):
        raise ValueError(f"prefilter: learn_pattern must be true or false, got {pat['learn_pattern']!r}")
    m = pat.get('pattern_memory', 1)
    if isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise ValueError(f'prefilter: pattern_memory must be a whole number >= 1, got {m!r}')
    return pf, pat


def make_pattern_learner(teeth: int, missing: int, params: dict) -> Optional['ToothPatternLearner']:
    """The learner configured by :func:`split_pattern_params`'s second part, or None if off."""
    if not params.get('learn_pattern', False):
        return None
    kw = {PATTERN_KEYS[k]: v for k, v in params.items() if PATTERN_KEYS[k]}
    return ToothPatternLearner(teeth, missing=missing, **kw)
