"""The estimation loop of :class:`~.chain.EstimatorChain`, fed in time-ordered pieces.

At every state-estimator instant ``t = k dt`` the loop pushes the ECS
requests and the tooth edges stamped up to ``t`` into the estimators, reads
both prefilters at ``t``, steps the size estimator at its rate and the
state estimator at every instant, and emits one output row (thesis Fig. 4.1).
The edges-to-prefilter half is a :class:`~.chain_samples.SampleStage`; the loop
runs the two halves over passes of :data:`_SAMPLE_CHUNK` instants.

:class:`ChainLoop` takes the edges and requests in pieces of any length
(:meth:`~ChainLoop.push_edges`, :meth:`~ChainLoop.push_ecs`) and runs
every instant whose inputs are complete (an input stamped after it, or the
stream ended): the same rows whatever the pieces, as the nodes compute the
same estimates whatever their batches. The rows leave through ``sink`` a
chunk at a time, so a drive of any length is estimated in bounded memory;
the size estimator's rate is small and kept whole. ``shadows`` (size
estimators with another model: the quality's stiffness shift) get the size
estimator's inputs and requests as it does, in the same order.
"""
from __future__ import annotations

import math
from array import array
from typing import Callable, Optional

import numpy as np

from .chain_samples import SampleStage, doubles
from .state_estimator import CONTACT

__all__ = ['ChainLoop', 'ROW_WIDTH', 'SIZE_ROW_WIDTH', 'rows_to_columns']

#: values of a raw row: t, the size estimator's 5 (alpha_hat, alpha_filtered, theta_o_pos,
#: theta_o_neg, mode index), the state estimator's x (6), the contact flag
ROW_WIDTH = 13 + 1
#: instants per pass of the two halves (the samples between them: 256 KiB)
_SAMPLE_CHUNK = 8192
#: values of a size-rate row: t, alpha_hat, alpha_filtered, theta_o_pos, theta_o_neg, mode index
SIZE_ROW_WIDTH = 6


def rows_to_columns(arr: np.ndarray, i_gear: float) -> dict:
    """Raw rows (n, :data:`ROW_WIDTH`) -> the :data:`~.chain.OUTPUT_COLUMNS` arrays."""
    return {'t': arr[:, 0], 'alpha_hat': arr[:, 1], 'alpha_hat_filtered': arr[:, 2],
            'theta_o_pos': arr[:, 3], 'theta_o_neg': arr[:, 4], 'size_mode': arr[:, 5],
            'theta_b_hat': arr[:, 12], 'theta_d_hat': arr[:, 6] / i_gear - arr[:, 8],
            'omega_m_hat': arr[:, 7], 'omega_l_hat': arr[:, 9], 'state_mode': arr[:, 13]}


class ChainLoop:
    """One run of the estimation loop over a drive given in time-ordered pieces.

    Parameters
    ----------
    chain : EstimatorChain
        Its prefilters, pattern learners and estimators (their state is the loop's).
    t_end : float, optional
        Last output instant (s); default the earlier of the two sensors' last edges.
    sink : callable, optional
        Called with each chunk of raw rows (ndarray, shape (n, :data:`ROW_WIDTH`)); without it the
        rows are kept and :meth:`rows` returns them all.
    chunk_rows : int
        Rows per sink call (the last chunk may be shorter).
    progress : callable, optional
        Called with the time reached (s), about once per simulated second.
    stage : optional
        Where the prefilter readings come from: default a :class:`~.chain_samples.SampleStage` of
        ``chain`` fed by :meth:`push_edges` / :meth:`push_edge_times`; or one in another process
        (:class:`~.chain_worker.RemoteStage`, fed there), with the same ``first_times``,
        ``last_ready``, ``ended``, ``take``, ``end`` and ``decoder_counters``.
    shadows : dict, optional
        Size estimators ({name: SizeEstimator}) stepped beside the chain's with the same inputs and
        requests (:func:`~.quality.stiffness_shadows`).
    """

    def __init__(self, chain, t_end: Optional[float] = None, sink: Optional[Callable[[np.ndarray], None]] = None,
                 chunk_rows: int = 10_000, progress: Optional[Callable[[float], None]] = None,
                 stage=None, shadows: Optional[dict] = None):
        self.chain = chain
        self.t_end = t_end
        self.sink = sink
        self.chunk_rows = chunk_rows
        self.progress = progress
        self.shadows = dict(shadows or {})
        self.stage = SampleStage(chain, chain.state.dt, chain.use_prefilter, t_end) if stage is None else stage
        self.ecs_t, self.ecs_u = array('d'), array('d')
        self.iu = 0
        self.ecs_first = None
        self.ecs_last = None            # latest request stamp pushed (s)
        self.ecs_ended = False
        self.k = None                   # next instant's index (None: not started)
        self.j = 0                      # instants run so far
        self.out = array('d')           # raw rows not yet given to the sink (flat)
        self.size_rows = array('d')     # size-rate rows (flat, SIZE_ROW_WIDTH a row)
        self.size_in = array('d')       # the size estimator's inputs (flat, 5 a row)
        self.size_row = None
        self.next_report = None
        self._buf = array('d')          # the samples of one pass

    # ------------------------------------------------------------------ input
    def push_edges(self, sensor: str, t, angle, next_angle=None) -> None:
        """Decoded edges of ``sensor`` ('engine' or 'wheel'): stamps (s), tooth angles (rad), and
        optionally each edge's bound (the next real tooth's angle, rad; None/NaN: none)."""
        self.stage.push_edges(sensor, t, angle, next_angle)

    def push_edge_times(self, sensor: str, t) -> None:
        """Raw edge stamps of ``sensor`` (s, increasing): decoded by the chain's decoder (which keeps its
        state between pieces, as in the node), then :meth:`push_edges`."""
        self.stage.push_edge_times(sensor, t)

    def decoder_counters(self) -> dict:
        """The decoders' counters (``engine_*``, ``wheel_*``) after raw edge stamps were pushed."""
        return self.stage.decoder_counters()

    def push_ecs(self, t, u) -> None:
        """ECS samples: stamps (s, on the pulse time base) and torque requests (Nm)."""
        t = doubles(t)
        if len(t) and self.ecs_first is None:
            self.ecs_first = t[0]
        if len(t):
            self.ecs_last = t[-1]
        self.ecs_t.extend(t)
        self.ecs_u.extend(doubles(u))

    def end(self) -> None:
        """Every stream has ended: run the remaining instants (up to ``t_end``)."""
        self.stage.end()
        self.ecs_ended = True
        e_first, w_first = self.stage.first_times()
        if len(e_first) < 3 or len(w_first) < 3:
            raise ValueError('too few edges to estimate (need at least 3 per sensor)')
        self.run()

    # ------------------------------------------------------------------ the loop
    def _start(self) -> bool:
        e_first, w_first = self.stage.first_times()
        if len(e_first) < 3 or len(w_first) < 3 or (self.ecs_first is None and not self.ecs_ended):
            return False
        dt = self.chain.state.dt
        t_start = max(e_first[2], w_first[2], float(self.ecs_first) if self.ecs_first is not None else 0.0)
        self.k = int(math.ceil(t_start / dt))
        self.next_report = math.floor(self.k * dt) + 1.0
        return True

    def _last_instant(self) -> int:
        """Index of the last instant whose inputs are complete now: its edges (:meth:`SampleStage.last_ready`)
        and every request stamped <= t + 1e-12 (one after it is known, or the ECS ended)."""
        dt = self.chain.state.dt
        k = self.stage.last_ready()
        if not self.ecs_ended:
            k = min(k, int(math.ceil((self.ecs_last - 1e-12) / dt)) - 1)
        return k

    def run(self) -> None:
        """Run every instant whose inputs are complete."""
        if self.k is None and not self._start():
            return
        k1 = self._last_instant()
        for k0 in range(self.k, k1 + 1, _SAMPLE_CHUNK):
            self._pass(k0, min(k0 + _SAMPLE_CHUNK - 1, k1))
        ended = self.stage.ended and self.ecs_ended
        if self.iu > 65536:
            del self.ecs_t[:self.iu], self.ecs_u[:self.iu]
            self.iu = 0
        self._flush(final=ended)

    def _pass(self, k0: int, k1: int) -> None:
        """Instants k0..k1: the prefilters read there (:meth:`SampleStage.take`), then the estimators."""
        buf = self._buf
        del buf[:]
        self.stage.take(k0, k1, buf)
        ch = self.chain
        dt = ch.state.dt
        size, state = ch.size, ch.state
        size_every = ch.size_every
        shadows = tuple(self.shadows.values())
        iu = self.iu
        nu = len(self.ecs_t)
        ecs_t, ecs_u = self.ecs_t, self.ecs_u
        rows, size_rows, size_in = self.out, self.size_rows, self.size_in
        size_row = self.size_row
        j = self.j
        progress, next_report = self.progress, self.next_report
        flush_at = self.chunk_rows * ROW_WIDTH if self.sink is not None else math.inf
        it = iter(buf)
        for k, th_m, om_m, th_l, om_l in zip(range(k0, k1 + 1), it, it, it, it):
            t = k * dt
            while iu < nu and ecs_t[iu] <= t + 1e-12:
                size.push_request(ecs_t[iu], ecs_u[iu])
                state.push_request(ecs_t[iu], ecs_u[iu])
                for s in shadows:
                    s.push_request(ecs_t[iu], ecs_u[iu])
                iu += 1
            if j % size_every == 0:
                size_in.extend((t, th_m, th_l, om_m, om_l))
                size.step(t, th_m, th_l, om_m, om_l)
                for s in shadows:
                    s.step(t, th_m, th_l, om_m, om_l)
                state.set_alpha(size.alpha_filtered)
                state.set_offset(size.theta_o_centre)
            state.step(t, th_m, th_l + state.theta_o, om_m, om_l)
            if j % size_every == 0:
                size_row = (size.alpha_hat, size.alpha_filtered, size.theta_o_pos,
                            size.theta_o_neg, size.mode_index)
                size_rows.append(t)
                size_rows.extend(size_row)
            rows.append(t)
            rows.extend(size_row)
            rows.extend(state.x.tolist())
            rows.append(1.0 if state.mode_at_t == CONTACT else 0.0)
            j += 1
            if progress is not None and t >= next_report:
                progress(t)
                next_report += 1.0
            if len(rows) >= flush_at:
                self._flush()
        self.iu = iu
        self.k, self.j, self.size_row, self.next_report = k1 + 1, j, size_row, next_report

    def _flush(self, final: bool = False) -> None:
        if self.sink is None or not len(self.out):
            return
        if final or len(self.out) >= self.chunk_rows * ROW_WIDTH:
            self.sink(np.frombuffer(self.out, dtype=float).reshape(-1, ROW_WIDTH).copy())
            del self.out[:]

    # ------------------------------------------------------------------ results
    @property
    def samples(self) -> int:
        """Instants run so far."""
        return self.j

    def rows(self) -> np.ndarray:
        """The rows kept (without a sink: all of them), shape (n, :data:`ROW_WIDTH`)."""
        return np.frombuffer(self.out, dtype=float).reshape(-1, ROW_WIDTH) if len(self.out) \
            else np.zeros((0, ROW_WIDTH))

    def size_table(self) -> np.ndarray:
        """The size-rate rows, shape (n, :data:`SIZE_ROW_WIDTH`)."""
        return np.frombuffer(self.size_rows, dtype=float).reshape(-1, SIZE_ROW_WIDTH).copy() \
            if len(self.size_rows) else np.zeros((0, SIZE_ROW_WIDTH))

    def size_inputs(self) -> np.ndarray:
        """The size estimator's inputs, shape (n, 5): t, theta_m, theta_l, omega_m, omega_l."""
        return np.frombuffer(self.size_in, dtype=float).reshape(-1, 5).copy() if len(self.size_in) \
            else np.zeros((0, 5))
