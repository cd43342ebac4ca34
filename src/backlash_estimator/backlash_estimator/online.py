"""The estimator chain of Fig. 4.1, fed as the data arrive (closed-loop use).

:class:`~.chain.EstimatorChain` replays a whole recording; a controller in
the loop needs the estimate *now*, from the edges seen so far. This class
holds the same parts (decoders, tooth-pattern learners, prefilters, size
and state estimators) and is fed in time order, as the nodes are:

    est.push_edges(engine_stamps_ns, wheel_stamps_ns)   # edges up to t
    est.push_request(t_k, u_k)                          # each control period
    est.step(t)                                         # at the state rate (1 kHz)

The decoder's knowledge of the next tooth bounds the prefilters'
predictions exactly as in the ``pulse_prefilter`` node (the offline chain
knows the next edge already, so the two agree closely but not to the bit).
"""
from __future__ import annotations

import math
from typing import Iterable, Optional

from backlash_common.vehicle import Vehicle

from .chain import EstimatorChain
from .size_estimator import SizeParams
from .state_estimator import CONTACT, StateParams

__all__ = ['OnlineEstimator']


class OnlineEstimator:
    """Incremental prefilters + size + state estimators (thesis Fig. 4.1).

    Parameters
    ----------
    vehicle : Vehicle
        The estimators' model; its alpha is the initial guess.
    size_params, state_params : SizeParams, StateParams
        Tuning.
    prefilter_params : dict, optional
        As :class:`~.chain.EstimatorChain`.
    """

    def __init__(self, vehicle: Vehicle, size_params: SizeParams = SizeParams(),
                 state_params: StateParams = StateParams(), prefilter_params: Optional[dict] = None):
        parts = EstimatorChain(vehicle, size_params, state_params, prefilter_params)
        self.vehicle = vehicle
        self.dec_m, self.dec_l = parts.dec_m, parts.dec_l
        self.pat_m, self.pat_l = parts.pat_m, parts.pat_l
        self.pf_m, self.pf_l = parts.pf_m, parts.pf_l
        self.size, self.state = parts.size, parts.state
        self.size_every = parts.size_every
        self.dt = self.state.dt
        self._k = 0
        self._requests = 0
        self.t = None

    def _feed(self, dec, pat, pf, stamps_ns: Iterable[int]) -> None:
        restarts = dec.counters.get('restarts', 0)
        out = dec.push(list(stamps_ns))
        if pat is not None and dec.counters.get('restarts', 0) != restarts:
            pat.forget()    # the decoder lost the tooth count: the pattern's index with it
        for j, (s, a) in enumerate(out):
            nxt = out[j + 1][1] if j + 1 < len(out) else dec.next_angle
            t = s * 1e-9
            if pat is not None:
                a = pat.correct(t, a)
            pf.edge(t, a, nxt)
        if not out and dec.next_angle is not None:
            pf.set_next_angle(dec.next_angle)

    def push_edges(self, engine_ns: Iterable[int], wheel_ns: Iterable[int]) -> None:
        """Edge stamps (ns) of both sensors that came since the last call."""
        self._feed(self.dec_m, self.pat_m, self.pf_m, engine_ns)
        self._feed(self.dec_l, self.pat_l, self.pf_l, wheel_ns)

    def push_request(self, t: float, u: float) -> None:
        """The torque request u (Nm) in force from t (s)."""
        self.size.push_request(t, u)
        self.state.push_request(t, u)
        self._requests += 1

    @property
    def ready(self) -> bool:
        """Both prefilters have 3 edges and a request is known (the chain can start)."""
        return (self.pf_m.counters['edges'] >= 3 and self.pf_l.counters['edges'] >= 3
                and self._requests > 0)

    def step(self, t: float) -> bool:
        """One state-estimator step at t (s); False while not :attr:`ready`."""
        if not self.ready:
            return False
        th_m, om_m = self.pf_m.theta_omega_at(t)
        th_l, om_l = self.pf_l.theta_omega_at(t)
        size, state = self.size, self.state
        if self._k % self.size_every == 0:
            size.step(t, th_m, th_l, om_m, om_l)
            state.set_alpha(size.alpha_filtered)
            state.set_offset(size.theta_o_centre)
        state.step(t, th_m, th_l + state.theta_o, om_m, om_l)
        self._k += 1
        self.t = t
        return state.x is not None

    # ---------------------------------------------------------------- outputs
    @property
    def x(self):
        """State estimate [theta_m omega_m theta_l omega_l T_l T_m theta_b] (None before the first step)."""
        return self.state.x

    @property
    def in_contact(self) -> bool:
        """The state estimator's mode at the last step."""
        return self.state.mode_at_t == CONTACT

    @property
    def alpha(self) -> float:
        """Low-passed alpha_hat the state estimator uses (rad)."""
        a = self.size.alpha_filtered
        return a if math.isfinite(a) else self.vehicle.alpha
