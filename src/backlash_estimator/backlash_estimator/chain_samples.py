"""The first half of the estimation loop: tooth edges in, the prefilters read at the instants out.

At every state-estimator instant ``t = k dt`` the chain reads both
prefilters after the tooth edges stamped up to ``t`` (thesis Fig. 4.1, the
left half). Nothing downstream feeds back into the decoders, the tooth-pattern
learners or the prefilters, so :class:`SampleStage` runs that half on its
own: :meth:`SampleStage.take` appends ``theta_m, omega_m, theta_l, omega_l``
per instant, and :class:`~.chain_loop.ChainLoop` steps the size and state
estimators on them, in this process or with the stage in another one
(:mod:`.chain_worker`): the same numbers either way.
"""
from __future__ import annotations

import math
from array import array
from typing import Callable, Optional

import numpy as np

__all__ = ['SampleStage', 'SAMPLE_WIDTH', 'doubles', 'interleave']

#: values per instant of :meth:`SampleStage.take`: theta_m, omega_m, theta_l, omega_l
SAMPLE_WIDTH = 4
#: edge stamps decoded per decoder call (bounds the decoder's output list)
_DECODE_CHUNK = 65536
#: edges per call of the tooth-pattern learner (the learner carries its window between calls)
_LEARN_CHUNK = 4096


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
        t = doubles(t)
        if not len(t):
            return
        a = doubles(angle)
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


class SampleStage:
    """Decoders, tooth-pattern learners and prefilters (an :class:`~.chain.EstimatorChain`'s), fed edges
    in time-ordered pieces and read at the state estimator's instants.

    Parameters
    ----------
    sensors : EstimatorChain or Sensors
        Its ``dec_m``, ``dec_l``, ``pat_m``, ``pat_l``, ``pf_m``, ``pf_l`` (their state is the stage's;
        :func:`~.chain.make_sensors`).
    dt : float
        The state estimator's period (s): the instants are ``k dt``.
    use_prefilter : bool
        Read the prefilters (True) or give the count-based angle (the last edge's) and the
        prefilters' omega.
    t_end : float, optional
        Last instant (s); default the earlier of the two sensors' last edges.
    """

    def __init__(self, sensors, dt: float, use_prefilter: bool = True, t_end: Optional[float] = None):
        self.sensors = sensors
        self.dt = dt
        self.use_prefilter = use_prefilter
        self.t_end = t_end
        self.engine = _EdgeStream(sensors.pat_m)
        self.wheel = _EdgeStream(sensors.pat_l)
        self._decoded = set()           # sensors given raw edge stamps (their decoders to flush at the end)

    # ------------------------------------------------------------------ input
    def push_edges(self, sensor: str, t, angle, next_angle=None) -> None:
        """Decoded edges of ``sensor`` ('engine' or 'wheel'): stamps (s), tooth angles (rad), and
        optionally each edge's bound (the next real tooth's angle, rad; None/NaN: none)."""
        (self.engine if sensor == 'engine' else self.wheel).push(t, angle, next_angle)

    def push_edge_times(self, sensor: str, t) -> None:
        """Raw edge stamps of ``sensor`` (s, increasing): decoded by the chain's decoder (which keeps its
        state between pieces, as in the node), then :meth:`push_edges`."""
        dec = self.sensors.dec_m if sensor == 'engine' else self.sensors.dec_l
        self._decoded.add(sensor)
        ns = np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
        for i in range(0, len(ns), _DECODE_CHUNK):
            self._push_decoded(sensor, dec.push(ns[i:i + _DECODE_CHUNK].tolist()))

    def _push_decoded(self, sensor: str, out: list) -> None:
        if out:
            self.push_edges(sensor, array('d', (s[0] * 1e-9 for s in out)), array('d', (s[1] for s in out)))

    def end(self) -> None:
        """Both streams have ended (the edges the decoders still hold are pushed)."""
        for sensor in sorted(self._decoded):
            self._push_decoded(sensor, (self.sensors.dec_m if sensor == 'engine' else self.sensors.dec_l).flush())
        self.engine.end()
        self.wheel.end()

    def decoder_counters(self) -> dict:
        """The decoders' counters (``engine_*``, ``wheel_*``) after raw edge stamps were pushed."""
        ch = self.sensors
        out = {'engine_' + k: v for k, v in getattr(ch.dec_m, 'counters', {}).items()}
        out.update({'wheel_' + k: v for k, v in getattr(ch.dec_l, 'counters', {}).items()})
        return out

    # ------------------------------------------------------------------ what is ready
    @property
    def ended(self) -> bool:
        """Both streams have ended."""
        return self.engine.ended and self.wheel.ended

    def first_times(self) -> tuple:
        """The first (up to) three edge times of the engine and of the wheel (s)."""
        return tuple(self.engine.first), tuple(self.wheel.first)

    def last_ready(self) -> int:
        """Index of the last instant ``k dt`` whose edges are all known now: every edge stamped <= it
        (an edge after it has come, or the streams ended; then at most ``t_end``)."""
        dt = self.dt
        e, w = self.engine, self.wheel
        if self.ended:
            t_stop = float(self.t_end) if self.t_end is not None else min(e.last_t, w.last_t)
            return int(math.floor(t_stop / dt + 1e-9))
        k = int(math.ceil(min(e.last_t, w.last_t) / dt)) - 1   # the last k with k dt < the latest edge
        if self.t_end is not None:
            k = min(k, int(math.floor(float(self.t_end) / dt + 1e-9)))
        return k

    # ------------------------------------------------------------------ the stage
    def take(self, k0: int, k1: int, out: array) -> None:
        """Give the prefilters the edges up to each instant ``k dt``, ``k = k0..k1`` (each at most
        :meth:`last_ready`, increasing across calls), and append their readings there to ``out``:
        :data:`SAMPLE_WIDTH` values an instant."""
        ch = self.sensors
        dt = self.dt
        pf_m, pf_l, use_prefilter = ch.pf_m, ch.pf_l, self.use_prefilter
        e, w = self.engine, self.wheel
        em_t, em_a, em_n = e.t, e.a, e.n
        wl_t, wl_a, wl_n = w.t, w.a, w.n
        ie, iw = e.i, w.i
        ne, nw = len(em_t), len(wl_t)
        put = out.extend
        for k in range(k0, k1 + 1):
            t = k * dt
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
                put(pf_m.theta_omega_at(t) + pf_l.theta_omega_at(t))
            else:  # count-based angle at the sample instant (last edge's angle)
                put((em_a[ie - 1] if ie else e.prev_a, pf_m.x[1], wl_a[iw - 1] if iw else w.prev_a, pf_l.x[1]))
        e.i, w.i = ie, iw
        e.compact()
        w.compact()


def interleave(blocks: dict, push: Callable[[str, tuple], None], step: Callable[[], None]) -> None:
    """Push both sensors' blocks, the sensor that reaches less far first (what is held between the
    pieces stays bounded), calling ``step()`` after each. ``blocks``: {sensor: iterator of tuples
    whose first item is the block's stamps}; ``push(sensor, block)``."""
    reached = {name: -math.inf for name in blocks}
    while blocks:
        sensor = min(blocks, key=reached.get)
        block = next(blocks[sensor], None)
        if block is None:
            del blocks[sensor]
            continue
        push(sensor, block)
        reached[sensor] = float(block[0][-1])
        step()


def doubles(values) -> array:
    """``values`` as an array('d') (float64, 8 bytes each; indexing gives Python floats, as a list)."""
    if isinstance(values, array) and values.typecode == 'd':
        return values
    if isinstance(values, np.ndarray):
        out = array('d')
        out.frombytes(np.ascontiguousarray(values, dtype=float).tobytes())
        return out
    return array('d', (float(x) for x in values))
