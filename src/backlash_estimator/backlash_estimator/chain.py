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
from typing import Callable, Optional, Sequence

import numpy as np

from backlash_common.vehicle import Vehicle

from .chain_loop import ChainLoop, rows_to_columns
from .prefilter import make_prefilter
from .pulses import PulseDecoder
from .size_estimator import SizeEstimator, SizeParams
from .state_estimator import StateEstimator, StateParams
from .tooth_pattern import PATTERN_KEYS, make_pattern_learner, split_pattern_params

__all__ = ['EstimatorChain', 'ChainResult', 'OUTPUT_COLUMNS', 'PREFILTER_KEYS', 'Sensors', 'check_edges',
           'make_sensors']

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
        ``theta_m``, ``theta_l`` (rad), ``omega_m``, ``omega_l`` (rad/s).
    innovations : dict
        :meth:`SizeEstimator.innovation_consistency` under ``size`` and
        :meth:`StateEstimator.innovation_consistency` under ``state``.
    size_table : ndarray, shape (n, 6)
        The size estimator's outputs at its rate (the rows of ``columns`` where it stepped): ``t``,
        ``alpha_hat``, ``alpha_hat_filtered``, ``theta_o_pos``, ``theta_o_neg``, ``size_mode``.
    shadow_alphas : dict
        The final alpha_hat (rad) of each of the loop's ``shadows`` (size estimators with another
        model run on the same inputs, e.g. :func:`~.quality.stiffness_shadows`), by name.
    """

    columns: dict
    contacts: list
    traverses: int
    counters: dict
    size_inputs: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 5)))
    innovations: dict = dataclasses.field(default_factory=dict)
    size_table: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 6)))
    shadow_alphas: dict = dataclasses.field(default_factory=dict)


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
        sensors = make_sensors(vehicle, prefilter_params)
        self.dec_m, self.dec_l = sensors.dec_m, sensors.dec_l
        self.pf_m, self.pf_l = sensors.pf_m, sensors.pf_l
        # per-tooth flank errors, learnt online (None: not learnt)
        self.pat_m, self.pat_l = sensors.pat_m, sensors.pat_l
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
        loop = self.loop(t_end=t_end, progress=progress)
        loop.push_edge_times('engine', engine_t)
        loop.push_edge_times('wheel', wheel_t)
        loop.push_ecs(ecs_t, ecs_u)
        loop.end()
        return self.result(loop, loop.decoder_counters())

    def run_angles(self, engine_t: Sequence[float], engine_angle: Sequence[float], wheel_t: Sequence[float],
                   wheel_angle: Sequence[float], ecs_t: np.ndarray, ecs_u: np.ndarray, *,
                   engine_next: Optional[Sequence[float]] = None, wheel_next: Optional[Sequence[float]] = None,
                   t_end: Optional[float] = None, progress: Optional[Callable[[float], None]] = None,
                   counters: Optional[dict] = None) -> ChainResult:
        """Run over already decoded edges: (time, tooth angle) per sensor (the estimation loop).

        :meth:`run` does the same with edge times, decoding them; the replay feeds a
        :meth:`loop` the same way, in pieces (:mod:`.replay`).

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
        if len(engine_t) < 3 or len(wheel_t) < 3:
            raise ValueError('too few edges to estimate (need at least 3 per sensor)')
        check_edges('engine', engine_t, engine_angle, engine_next)
        check_edges('wheel', wheel_t, wheel_angle, wheel_next)
        loop = self.loop(t_end=t_end, progress=progress)
        loop.push_edges('engine', engine_t, engine_angle, engine_next)
        loop.push_edges('wheel', wheel_t, wheel_angle, wheel_next)
        loop.push_ecs(ecs_t, ecs_u)
        loop.end()
        return self.result(loop, counters)

    def loop(self, t_end: Optional[float] = None, sink: Optional[Callable[[np.ndarray], None]] = None,
             progress: Optional[Callable[[float], None]] = None, chunk_rows: int = 10_000,
             stage=None, shadows: Optional[dict] = None) -> ChainLoop:
        """A run of this chain fed in pieces (:class:`~.chain_loop.ChainLoop`): raw rows to ``sink``
        (kept in the loop without one); ``stage``: its prefilter half when that runs elsewhere;
        ``shadows``: size estimators run beside the chain's on its inputs."""
        return ChainLoop(self, t_end=t_end, sink=sink, chunk_rows=chunk_rows, progress=progress, stage=stage,
                         shadows=shadows)

    def result(self, loop: ChainLoop, counters: Optional[dict] = None, columns=None) -> ChainResult:
        """The :class:`ChainResult` of a finished ``loop``: its kept rows as the columns, or ``columns``
        (a :class:`~.column_store.ColumnStore` the loop's sink filled)."""
        if columns is None:
            columns = rows_to_columns(loop.rows(), self.vehicle.i)
        size, state = self.size, self.state
        return ChainResult(columns, list(state.contacts), size.traverses, dict(counters or {}),
                           loop.size_inputs(),
                           {'size': size.innovation_consistency(),
                            'state': state.innovation_consistency()},
                           loop.size_table(), {name: float(s.alpha_hat) for name, s in loop.shadows.items()})


@dataclasses.dataclass
class Sensors:
    """The chain's two sensor paths: decoders, prefilters, tooth-pattern learners (None: not learnt)."""

    dec_m: PulseDecoder
    dec_l: PulseDecoder
    pf_m: object
    pf_l: object
    pat_m: object
    pat_l: object


def make_sensors(vehicle: Vehicle, prefilter_params: Optional[dict] = None) -> Sensors:
    """The decoders, prefilters and learners of both sensors (the chain's first half) with the
    ``prefilter`` sections (``{'engine': {...}, 'wheel': {...}}``), checked.

    Raises
    ------
    ValueError
        An unknown section or key, a value that is not a number.
    """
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
    return Sensors(
        dec_m=PulseDecoder(v.engine_teeth, v.engine_missing_teeth, 'engine', v.pulse_timer_resolution),
        dec_l=PulseDecoder(v.wheel_teeth, 0, 'wheel', v.pulse_timer_resolution),
        pf_m=make_prefilter(v.engine_teeth, v.engine_missing_teeth, v.pulse_timer_resolution, sensor='engine',
                            **eng_kw),
        pf_l=make_prefilter(v.wheel_teeth, 0, v.pulse_timer_resolution, sensor='wheel', **whl_kw),
        pat_m=make_pattern_learner(v.engine_teeth, v.engine_missing_teeth, eng_pat),
        pat_l=make_pattern_learner(v.wheel_teeth, 0, whl_pat))


def check_edges(name: str, times: Sequence[float], angles: Sequence[float],
                next_angles: Optional[Sequence[float]] = None) -> None:
    """Refuse decoded edges whose angle (or next-angle) sequence is not as long as their stamps."""
    if len(angles) != len(times) or (next_angles is not None and len(next_angles) != len(times)):
        raise ValueError(f'{name}: {len(times)} edge times, {len(angles)} angles'
                         + ('' if next_angles is None else f', {len(next_angles)} next angles'))
