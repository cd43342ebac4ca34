"""The estimator interconnection of thesis Fig. 4.1 / Paper VI Fig. 5.

    engine edges -> decoder -> prefilter --theta_m--+--> size estimator --alpha_hat--> 1/(Ts+1)
    wheel edges  -> decoder -> prefilter --theta_l--+                                     |
    ECS torque request u --------------------------+--> state estimator <--alpha_f, theta_o
                                                           -> theta_b, theta_d, mode

The same classes run in the nodes (one process each); this module chains
them in one process for offline replay, the benchmarks and the tests.
Without the prefilters (``use_prefilter=False``) the estimators see the
count-based angle 2 pi count(t) / N sampled at their rate, the "standard"
fixed-rate measurement the thesis compares against.
"""
from __future__ import annotations

import dataclasses
import math
from array import array
from typing import Callable, Optional, Sequence

import numpy as np

from backlash_common.vehicle import Vehicle

from .prefilter import make_prefilter
from .pulses import PulseDecoder
from .size_estimator import SizeEstimator, SizeParams
from .state_estimator import CONTACT, StateEstimator, StateParams
from .tooth_pattern import PATTERN_KEYS, make_pattern_learner, split_pattern_params

__all__ = ['EstimatorChain', 'ChainResult', 'OUTPUT_COLUMNS', 'PREFILTER_KEYS']

#: Keys of a sensor's prefilter section (besides the tooth-pattern keys):
#: :func:`~.prefilter.make_prefilter`'s tuning arguments.
PREFILTER_KEYS = frozenset({'tooth_error_std', 'q_jerk', 'q_omega', 'jitter_std', 'stale_time',
                            'reinit_time', 'omega0', 'omega_std0', 'accel_std0'})

OUTPUT_COLUMNS = ('t', 'alpha_hat', 'alpha_hat_filtered', 'theta_o_pos', 'theta_o_neg', 'size_mode',
                  'theta_b_hat', 'theta_d_hat', 'omega_m_hat', 'omega_l_hat', 'state_mode')


@dataclasses.dataclass
class ChainResult:
    """Output of an offline run.

    Attributes
    ----------
    columns : dict of ndarray
        :data:`OUTPUT_COLUMNS` at the state estimator's rate; ``size_mode``
        holds mode indices (0 wait+, 1 wait-, 2 est+, 3 est-), ``state_mode``
        1 for contact and 0 for backlash.
    contacts : list of (float, int)
        Contact instants of the state estimator (s, interpolated) and side.
    traverses : int
        Traverses counted by the size estimator.
    counters : dict
        Decoder and prefilter counters.
    size_inputs : ndarray, shape (n, 5)
        What the size estimator was given at its rate: ``t`` (s),
        ``theta_m``, ``theta_l`` (rad), ``omega_m``, ``omega_l`` (rad/s); the
        quality checks re-run the size estimator on it with a perturbed model.
    innovations : dict
        :meth:`SizeEstimator.innovation_consistency` under ``size`` and
        :meth:`StateEstimator.innovation_consistency` under ``state``.
    """

    columns: dict
    contacts: list
    traverses: int
    counters: dict
    size_inputs: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 5)))
    innovations: dict = dataclasses.field(default_factory=dict)


class EstimatorChain:
    """Prefilters, size and state estimators, connected as in Fig. 4.1.

    Parameters
    ----------
    vehicle : Vehicle
        The estimators' model; its alpha is the initial guess.
    size_params, state_params : SizeParams, StateParams
        Tuning.
    prefilter_params : dict, optional
        ``{'engine': {...}, 'wheel': {...}}``: keyword arguments of
        :func:`~.prefilter.make_prefilter` per sensor (``tooth_error_std``,
        ``q_jerk``, ...).
    use_prefilter : bool
        Feed prefilter estimates (True) or the raw count-based angles; then
        the estimators' measurement variances are set to the quantisation
        variance pitch^2/12.
    """

    def __init__(self, vehicle: Vehicle, size_params: SizeParams = SizeParams(),
                 state_params: StateParams = StateParams(), prefilter_params: Optional[dict] = None,
                 use_prefilter: bool = True):
        self.vehicle = vehicle
        if not use_prefilter:
            # the count-based angle is off by up to one pitch: its variance is
            # pitch^2/12, not the prefilter's (the "standard" measurement)
            r_m = (2 * math.pi / vehicle.engine_teeth) ** 2 / 12
            r_l = (2 * math.pi / vehicle.wheel_teeth) ** 2 / 12
            size_params = dataclasses.replace(size_params, r_theta_m=r_m, r_theta_l=r_l)
            state_params = dataclasses.replace(state_params, r_theta_m=r_m, r_theta_l=r_l)
        self.size = SizeEstimator(vehicle, size_params)
        self.state = StateEstimator(vehicle, state_params)
        ratio = state_params.rate / size_params.rate
        if abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError(f'state rate {state_params.rate} Hz must be a whole multiple of the size '
                             f'rate {size_params.rate} Hz')
        self.size_every = int(round(ratio))
        pp = dict(prefilter_params or {})
        unknown = set(pp) - {'engine', 'wheel'}
        if unknown:
            raise ValueError(f'prefilter: unknown parameter {sorted(unknown)[0]!r} '
                             '(expected the sections engine, wheel)')
        eng_kw, eng_pat = split_pattern_params(pp.get('engine'))
        whl_kw, whl_pat = split_pattern_params(pp.get('wheel'))
        for sensor, kw in (('engine', eng_kw), ('wheel', whl_kw)):
            bad = set(kw) - PREFILTER_KEYS
            if bad:
                raise ValueError(f'prefilter.{sensor}: unknown parameter {sorted(bad)[0]!r} (expected '
                                 f'{", ".join(sorted(PREFILTER_KEYS | set(PATTERN_KEYS)))})')
            for key, val in kw.items():
                if isinstance(val, bool) or not isinstance(val, (int, float)):
                    raise ValueError(f'prefilter.{sensor}: parameter {key!r} must be a number, '
                                     f'got {val!r}')
        v = vehicle
        self.dec_m = PulseDecoder(v.engine_teeth, v.engine_missing_teeth, 'engine', v.pulse_timer_resolution)
        self.dec_l = PulseDecoder(v.wheel_teeth, 0, 'wheel', v.pulse_timer_resolution)
        self.pf_m = make_prefilter(v.engine_teeth, v.engine_missing_teeth, v.pulse_timer_resolution,
                                   sensor='engine', **eng_kw)
        self.pf_l = make_prefilter(v.wheel_teeth, 0, v.pulse_timer_resolution, sensor='wheel', **whl_kw)
        # per-tooth flank errors, learnt online (None: not learnt)
        self.pat_m = make_pattern_learner(v.engine_teeth, v.engine_missing_teeth, eng_pat)
        self.pat_l = make_pattern_learner(v.wheel_teeth, 0, whl_pat)
        self.use_prefilter = use_prefilter

    def run(self, engine_t: np.ndarray, wheel_t: np.ndarray, ecs_t: np.ndarray, ecs_u: np.ndarray,
            t_end: Optional[float] = None,
            progress: Optional[Callable[[float], None]] = None) -> ChainResult:
        """Run over a recorded drive: decode the edge times, then :meth:`run_angles`.

        Parameters
        ----------
        engine_t, wheel_t : array of float
            Edge times (s), increasing, on one time base.
        ecs_t, ecs_u : array of float
            ECS sample times (s, already on the pulse time base) and torque
            requests (Nm).
        t_end : float, optional
            Last output instant (s); default the last edge.
        progress : callable, optional
            Called with the time reached, about once per simulated second.
        """
        e_ns = np.round(np.asarray(engine_t, dtype=float) * 1e9).astype(np.int64)
        w_ns = np.round(np.asarray(wheel_t, dtype=float) * 1e9).astype(np.int64)
        em_t, em_a = _decode(self.dec_m, e_ns)
        wl_t, wl_a = _decode(self.dec_l, w_ns)
        counters = {'engine_' + k: v_ for k, v_ in getattr(self.dec_m, 'counters', {}).items()}
        counters.update({'wheel_' + k: v_ for k, v_ in getattr(self.dec_l, 'counters', {}).items()})
        return self.run_angles(em_t, em_a, wl_t, wl_a, ecs_t, ecs_u,
                               t_end=t_end, progress=progress, counters=counters)

    def run_angles(self, engine_t: Sequence[float], engine_angle: Sequence[float], wheel_t: Sequence[float],
                   wheel_angle: Sequence[float], ecs_t: np.ndarray, ecs_u: np.ndarray, *,
                   engine_next: Optional[Sequence[float]] = None, wheel_next: Optional[Sequence[float]] = None,
                   t_end: Optional[float] = None, progress: Optional[Callable[[float], None]] = None,
                   counters: Optional[dict] = None) -> ChainResult:
        """Run over already decoded edges: (time, tooth angle) per sensor (the estimation loop).

        :meth:`run` calls it after decoding edge times; the CAN-log replay
        (:mod:`.can_replay`) after decoding the frames' edge counts.

        Parameters
        ----------
        engine_t, wheel_t : sequence of float
            Stamps of the decoded edges (s), increasing, on one time base.
        engine_angle, wheel_angle : sequence of float
            Their tooth angles (rad, cumulative, increasing; eq. 8).
        ecs_t, ecs_u : array of float
            ECS sample times (s, on the pulse time base) and torque requests (Nm).
        engine_next, wheel_next : sequence of float, optional
            Per edge, the angle of the next real tooth (rad): the bound of the prefilter's
            prediction between edges (``EventPrefilter.edge``'s ``next_angle``). Default: the
            next decoded edge's angle (every edge decoded, as :meth:`run` gives them), none for
            the last. A counted decoder stamps only some edges: give its ``Edge.next_angle``.
        t_end : float, optional
            Last output instant (s); default the last edge.
        progress : callable, optional
            Called with the time reached, about once per simulated second.
        counters : dict, optional
            Decoder counters to return in :attr:`ChainResult.counters` (``engine_*``, ``wheel_*``,
            the keys the quality gates read).

        Raises
        ------
        ValueError
            Fewer than 3 edges of a sensor, or a ``*_next`` of another length than its edges.
        """
        v = self.vehicle
        dt = self.state.dt
        # float64 arrays (8 bytes an edge, not a float object and a list slot: a 300 s drive's
        # 900 000 engine edges took 230 MB as lists and tuples)
        em_t, em_a = _doubles(engine_t), _doubles(engine_angle)
        wl_t, wl_a = _doubles(wheel_t), _doubles(wheel_angle)
        if len(em_t) < 3 or len(wl_t) < 3:
            raise ValueError('too few edges to estimate (need at least 3 per sensor)')
        for name, times, angles, nxt in (('engine', em_t, em_a, engine_next), ('wheel', wl_t, wl_a, wheel_next)):
            if len(angles) != len(times) or (nxt is not None and len(nxt) != len(times)):
                raise ValueError(f'{name}: {len(times)} edge times, {len(angles)} angles'
                                 + ('' if nxt is None else f', {len(nxt)} next angles'))
        # the learners see each edge once, in time order, as in the node
        if self.pat_m is not None:
            em_a = _doubles(self.pat_m.correct_batch(em_t, em_a))
        if self.pat_l is not None:
            wl_a = _doubles(self.pat_l.correct_batch(wl_t, wl_a))
        em_n = _next_angles(em_a, engine_next)
        wl_n = _next_angles(wl_a, wheel_next)
        t_start = max(em_t[2], wl_t[2], float(ecs_t[0]) if len(ecs_t) else 0.0)
        t_stop = float(t_end) if t_end is not None else min(em_t[-1], wl_t[-1])
        k0 = int(math.ceil(t_start / dt))
        k1 = int(math.floor(t_stop / dt + 1e-9))
        n = max(k1 - k0 + 1, 0)
        rows = array('d')       # 14 values a sample, flat (a tuple of floats each took ~500 bytes)
        size_in = []
        size_row = None
        ie = iw = iu = 0
        ne, nw, nu = len(em_t), len(wl_t), len(ecs_t)
        ecs_t = np.asarray(ecs_t, dtype=float)
        ecs_u = np.asarray(ecs_u, dtype=float)
        size, state, pf_m, pf_l = self.size, self.state, self.pf_m, self.pf_l
        next_report = math.floor(k0 * dt) + 1.0
        for j in range(n):
            t = (k0 + j) * dt
            while iu < nu and ecs_t[iu] <= t + 1e-12:
                size.push_request(float(ecs_t[iu]), float(ecs_u[iu]))
                state.push_request(float(ecs_t[iu]), float(ecs_u[iu]))
                iu += 1
            # the decoder knows the angle of the next tooth (the 60-2 gap):
            # it bounds the prefilter's prediction between edges
            while ie < ne and em_t[ie] <= t:
                nx = em_n[ie]
                pf_m.edge(em_t[ie], em_a[ie], None if nx != nx else nx)     # NaN: no bound known
                ie += 1
            while iw < nw and wl_t[iw] <= t:
                nx = wl_n[iw]
                pf_l.edge(wl_t[iw], wl_a[iw], None if nx != nx else nx)
                iw += 1
            if self.use_prefilter:
                th_m, om_m = pf_m.theta_omega_at(t)
                th_l, om_l = pf_l.theta_omega_at(t)
            else:  # count-based angle at the sample instant (last edge's angle)
                th_m = em_a[ie - 1] if ie else 0.0
                th_l = wl_a[iw - 1] if iw else 0.0
                om_m = pf_m.x[1]
                om_l = pf_l.x[1]
            if j % self.size_every == 0:
                size_in.append((t, th_m, th_l, om_m, om_l))
                size.step(t, th_m, th_l, om_m, om_l)
                state.set_alpha(size.alpha_filtered)
                state.set_offset(size.theta_o_centre)
            state.step(t, th_m, th_l + state.theta_o, om_m, om_l)
            if j % self.size_every == 0:
                size_row = (size.alpha_hat, size.alpha_filtered, size.theta_o_pos,
                            size.theta_o_neg, size.mode_index)
            rows.append(t)
            rows.extend(size_row)
            rows.extend(state.x.tolist())
            rows.append(1.0 if state.mode_at_t == CONTACT else 0.0)
            if progress is not None and t >= next_report:
                progress(t)
                next_report += 1.0
        arr = np.frombuffer(rows, dtype=float).reshape(-1, 14) if len(rows) else np.zeros((0, 14))
        cols = {'t': arr[:, 0], 'alpha_hat': arr[:, 1], 'alpha_hat_filtered': arr[:, 2],
                'theta_o_pos': arr[:, 3], 'theta_o_neg': arr[:, 4], 'size_mode': arr[:, 5],
                'theta_b_hat': arr[:, 12], 'theta_d_hat': arr[:, 6] / v.i - arr[:, 8],
                'omega_m_hat': arr[:, 7], 'omega_l_hat': arr[:, 9], 'state_mode': arr[:, 13]}
        return ChainResult(cols, list(state.contacts), size.traverses, dict(counters or {}),
                           np.array(size_in, dtype=float).reshape(-1, 5),
                           {'size': size.innovation_consistency(),
                            'state': state.innovation_consistency()})


def _next_angles(angles: array, given: Optional[Sequence[float]]) -> array:
    """Per edge, the prefilter's ``next_angle`` bound (rad): as given, else the next edge's (corrected) angle.

    NaN (no bound: the prefilter then assumes one pitch) for a None given, and for the last edge
    without ``given``.
    """
    if given is not None:
        return array('d', (math.nan if x is None else float(x) for x in given))
    out = array('d', angles[1:])
    out.append(math.nan)
    return out


def _doubles(values) -> array:
    """``values`` as an array('d') (float64, 8 bytes each; indexing gives Python floats, as a list)."""
    if isinstance(values, array) and values.typecode == 'd':
        return values
    if isinstance(values, np.ndarray):
        out = array('d')
        out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
        return out
    return array('d', (float(x) for x in values))


#: edges decoded per call in :func:`_decode` (bounds the decoder's output list)
_DECODE_CHUNK = 65536


def _decode(dec: PulseDecoder, stamps_ns: np.ndarray) -> tuple:
    """Decode edge stamps (ns) in chunks: (times s, angles rad) as array('d').

    The decoder keeps its state between calls (it decodes a node's batches the same way), so the
    chunks give what one call gives; only the chunk's output list is alive at a time.
    """
    ts, angles = array('d'), array('d')
    for i in range(0, len(stamps_ns), _DECODE_CHUNK):
        out = dec.push(stamps_ns[i:i + _DECODE_CHUNK].tolist())
        ts.extend(s[0] * 1e-9 for s in out)
        angles.extend(s[1] for s in out)
    out = dec.flush()
    ts.extend(s[0] * 1e-9 for s in out)
    angles.extend(s[1] for s in out)
    return ts, angles
