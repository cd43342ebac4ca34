"""The estimation loop of :class:`~.chain.EstimatorChain`, fed in time-ordered pieces.

At every state-estimator instant ``t = k dt`` the loop pushes the ECS
requests and the tooth edges stamped up to ``t`` into the estimators, reads
both prefilters at ``t``, steps the size estimator at its rate and the
state estimator at every instant, and emits one output row (thesis Fig. 4.1).

:class:`ChainLoop` takes the edges and requests in pieces of any length
(:meth:`~ChainLoop.push_edges`, :meth:`~ChainLoop.push_ecs`) and runs
every instant whose inputs are complete (an input stamped after it, or the
stream ended): the same rows whatever the pieces, as the nodes compute the
same estimates whatever their batches. The rows leave through ``sink`` a
chunk at a time, so a drive of any length is estimated in bounded memory;
the size estimator's rate is small and kept whole (the quality checks
re-run the size estimator on its inputs).
"""
from __future__ import annotations

import math
from array import array
from typing import Callable, Optional

import numpy as np

from .state_estimator import CONTACT

__all__ = ['ChainLoop', 'ROW_WIDTH', 'SIZE_ROW_WIDTH', 'rows_to_columns']

#: values of a raw row: t, the size estimator's 5 (alpha_hat, alpha_filtered, theta_o_pos,
#: theta_o_neg, mode index), the state estimator's x (6), the contact flag
ROW_WIDTH = 13 + 1
#: edge stamps decoded per decoder call (bounds the decoder's output list)
_DECODE_CHUNK = 65536
#: edges per call of the tooth-pattern learner (the learner carries its window between calls)
_LEARN_CHUNK = 4096
#: values of a size-rate row: t, alpha_hat, alpha_filtered, theta_o_pos, theta_o_neg, mode index
SIZE_ROW_WIDTH = 6


def rows_to_columns(arr: np.ndarray, i_gear: float) -> dict:
    """Raw rows (n, :data:`ROW_WIDTH`) -> the :data:`~.chain.OUTPUT_COLUMNS` arrays."""
    return {'t': arr[:, 0], 'alpha_hat': arr[:, 1], 'alpha_hat_filtered': arr[:, 2],
            'theta_o_pos': arr[:, 3], 'theta_o_neg': arr[:, 4], 'size_mode': arr[:, 5],
            'theta_b_hat': arr[:, 12], 'theta_d_hat': arr[:, 6] / i_gear - arr[:, 8],
            'omega_m_hat': arr[:, 7], 'omega_l_hat': arr[:, 9], 'state_mode': arr[:, 13]}


class _EdgeStream:
    """One sensor's edges not yet given to its prefilter: time, (corrected) angle, next-angle bound.

    Without given bounds, an edge's bound is the next edge's angle: the last edge pushed waits for its
    successor (or the end of the stream, then NaN: no bound).
    """

    def __init__(self, learner):
        self.learner = learner
        self.t, self.a, self.n = array('d'), array('d'), array('d')
        self.i = 0                      # next edge to give to the prefilter
        self.pending = None             # (t, angle) of the last edge, its bound unknown yet
        self.first = array('d')         # the first three edge times (the loop starts after the third)
        self.ended = False
        self.last_t = -math.inf         # latest edge time pushed
        self.prev_a = 0.0               # angle of the last edge dropped by compact() (the count-based angle)

    def push(self, t, angle, next_angle) -> None:
        t = _doubles(t)
        if not len(t):
            return
        a = _doubles(angle)
        if self.learner is not None:    # each edge once, in time order, as in the node
            # in pieces: its vectorised fits take (edges x window) matrices (a 262 144-edge block: 200 MB)
            out = array('d')
            for i in range(0, len(t), _LEARN_CHUNK):
                part = self.learner.correct_batch(t[i:i + _LEARN_CHUNK], a[i:i + _LEARN_CHUNK])
                out.frombytes(np.ascontiguousarray(part, dtype=float).tobytes())
            a = out
        if len(self.first) < 3:
            self.first.extend(t[:3 - len(self.first)])
        self.last_t = t[-1]
        if next_angle is not None:
            self.t.extend(t)
            self.a.extend(a)
            self.n.extend(math.nan if x is None else float(x) for x in next_angle)
            return
        if self.pending is not None:
            pt, pa = self.pending
            self.t.append(pt)
            self.a.append(pa)
            self.n.append(a[0])
        self.t.extend(t[:-1])
        self.a.extend(a[:-1])
        self.n.extend(a[1:])
        self.pending = (t[-1], a[-1])

    def end(self) -> None:
        if self.pending is not None:
            self.t.append(self.pending[0])
            self.a.append(self.pending[1])
            self.n.append(math.nan)
            self.pending = None
        self.ended = True

    def compact(self) -> None:
        """Drop the edges already given to the prefilter."""
        if self.i > 65536:
            self.prev_a = self.a[self.i - 1]
            del self.t[:self.i], self.a[:self.i], self.n[:self.i]
            self.i = 0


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
    """

    def __init__(self, chain, t_end: Optional[float] = None, sink: Optional[Callable[[np.ndarray], None]] = None,
                 chunk_rows: int = 10_000, progress: Optional[Callable[[float], None]] = None):
        self.chain = chain
        self.t_end = t_end
        self.sink = sink
        self.chunk_rows = chunk_rows
        self.progress = progress
        self.engine = _EdgeStream(chain.pat_m)
        self.wheel = _EdgeStream(chain.pat_l)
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
        self._decoded = set()           # sensors given raw edge stamps (their decoders to flush at the end)

    # ------------------------------------------------------------------ input
    def push_edges(self, sensor: str, t, angle, next_angle=None) -> None:
        """Decoded edges of ``sensor`` ('engine' or 'wheel'): stamps (s), tooth angles (rad), and
        optionally each edge's bound (the next real tooth's angle, rad; None/NaN: none)."""
        (self.engine if sensor == 'engine' else self.wheel).push(t, angle, next_angle)

    def push_edge_times(self, sensor: str, t) -> None:
        """Raw edge stamps of ``sensor`` (s, increasing): decoded by the chain's decoder (which keeps its
        state between pieces, as in the node), then :meth:`push_edges`."""
        dec = self.chain.dec_m if sensor == 'engine' else self.chain.dec_l
        self._decoded.add(sensor)
        ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
        for i in range(0, len(ns), _DECODE_CHUNK):
            self._push_decoded(sensor, dec.push(ns[i:i + _DECODE_CHUNK].tolist()))

    def _push_decoded(self, sensor: str, out: list) -> None:
        if out:
            self.push_edges(sensor, array('d', (s[0] * 1e-9 for s in out)), array('d', (s[1] for s in out)))

    def decoder_counters(self) -> dict:
        """The decoders' counters (``engine_*``, ``wheel_*``) after raw edge stamps were pushed."""
        ch = self.chain
        out = {'engine_' + k: v for k, v in getattr(ch.dec_m, 'counters', {}).items()}
        out.update({'wheel_' + k: v for k, v in getattr(ch.dec_l, 'counters', {}).items()})
        return out

    def push_ecs(self, t, u) -> None:
        """ECS samples: stamps (s, on the pulse time base) and torque requests (Nm)."""
        t = _doubles(t)
        if len(t) and self.ecs_first is None:
            self.ecs_first = t[0]
        if len(t):
            self.ecs_last = t[-1]
        self.ecs_t.extend(t)
        self.ecs_u.extend(_doubles(u))

    def end(self) -> None:
        """Every stream has ended: run the remaining instants (up to ``t_end``)."""
        for sensor in sorted(self._decoded):     # the edges the decoders still hold
            self._push_decoded(sensor, (self.chain.dec_m if sensor == 'engine' else self.chain.dec_l).flush())
        self.engine.end()
        self.wheel.end()
        self.ecs_ended = True
        if len(self.engine.first) < 3 or len(self.wheel.first) < 3:
            raise ValueError('too few edges to estimate (need at least 3 per sensor)')
        self.run()

    # ------------------------------------------------------------------ the loop
    def _start(self) -> bool:
        e, w = self.engine, self.wheel
        if len(e.first) < 3 or len(w.first) < 3 or (self.ecs_first is None and not self.ecs_ended):
            return False
        dt = self.chain.state.dt
        t_start = max(e.first[2], w.first[2], float(self.ecs_first) if self.ecs_first is not None else 0.0)
        self.k = int(math.ceil(t_start / dt))
        self.next_report = math.floor(self.k * dt) + 1.0
        return True

    def _last_instant(self) -> Optional[int]:
        """Index of the last instant whose inputs are complete now (None: none yet)."""
        dt = self.chain.state.dt
        e, w = self.engine, self.wheel
        ended = e.ended and w.ended and self.ecs_ended
        if ended:
            t_stop = float(self.t_end) if self.t_end is not None else min(e.last_t, w.last_t)
            return int(math.floor(t_stop / dt + 1e-9))
        # an instant t needs every edge stamped <= t (an edge after t is known) and every request
        # stamped <= t + 1e-12 (one after it is known, or the ECS ended)
        limit = min(e.last_t, w.last_t)
        k = int(math.ceil(limit / dt)) - 1      # the last k with k dt < limit
        if not self.ecs_ended:
            k = min(k, int(math.ceil((self.ecs_last - 1e-12) / dt)) - 1)
        if self.t_end is not None:
            k = min(k, int(math.floor(float(self.t_end) / dt + 1e-9)))
        return k

    def run(self) -> None:
        """Run every instant whose inputs are complete."""
        if self.k is None and not self._start():
            return
        k1 = self._last_instant()
        if k1 is None or k1 < self.k:
            self._flush(final=self.engine.ended and self.wheel.ended and self.ecs_ended)
            return
        ch = self.chain
        dt = ch.state.dt
        size, state, pf_m, pf_l = ch.size, ch.state, ch.pf_m, ch.pf_l
        size_every, use_prefilter = ch.size_every, ch.use_prefilter
        e, w = self.engine, self.wheel
        em_t, em_a, em_n = e.t, e.a, e.n
        wl_t, wl_a, wl_n = w.t, w.a, w.n
        ie, iw, iu = e.i, w.i, self.iu
        ne, nw, nu = len(em_t), len(wl_t), len(self.ecs_t)
        ecs_t, ecs_u = self.ecs_t, self.ecs_u
        rows, size_rows, size_in = self.out, self.size_rows, self.size_in
        size_row = self.size_row
        j = self.j
        progress, next_report = self.progress, self.next_report
        flush_at = self.chunk_rows * ROW_WIDTH if self.sink is not None else math.inf
        for k in range(self.k, k1 + 1):
            t = k * dt
            while iu < nu and ecs_t[iu] <= t + 1e-12:
                size.push_request(ecs_t[iu], ecs_u[iu])
                state.push_request(ecs_t[iu], ecs_u[iu])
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
            if use_prefilter:
                th_m, om_m = pf_m.theta_omega_at(t)
                th_l, om_l = pf_l.theta_omega_at(t)
            else:  # count-based angle at the sample instant (last edge's angle)
                th_m = em_a[ie - 1] if ie else e.prev_a
                th_l = wl_a[iw - 1] if iw else w.prev_a
                om_m = pf_m.x[1]
                om_l = pf_l.x[1]
            if j % size_every == 0:
                size_in.extend((t, th_m, th_l, om_m, om_l))
                size.step(t, th_m, th_l, om_m, om_l)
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
        e.i, w.i, self.iu = ie, iw, iu
        self.k, self.j, self.size_row, self.next_report = k1 + 1, j, size_row, next_report
        e.compact()
        w.compact()
        if iu > 65536:
            del self.ecs_t[:iu], self.ecs_u[:iu]
            self.iu = 0
        self._flush(final=e.ended and w.ended and self.ecs_ended)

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


def _doubles(values) -> array:
    """``values`` as an array('d') (float64, 8 bytes each; indexing gives Python floats, as a list)."""
    if isinstance(values, array) and values.typecode == 'd':
        return values
    if isinstance(values, np.ndarray):
        out = array('d')
        out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
        return out
    return array('d', (float(x) for x in values))
