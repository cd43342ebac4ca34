"""The size and state estimator nodes' input path, without ROS: checks, pairing, request horizon.

Angle batches (backlash_msgs/AngleEstimates as plain values) pass a stamp check (not backwards, at
most ``stamp_tolerance`` ahead of the reference clock), a message-loss count (``seq``) and a value
check; samples flagged stale are left out (a prediction without edges is not a measurement); the rest
is paired by time on the estimator's grid (:class:`~.align.StreamAligner`). Torque requests are checked
the same way and against the vehicle's range (:func:`backlash_common.inputs.check_torque`): non-finite
or further than ``request_margin`` outside [u_min, T_m_max] is rejected and counted, slightly outside
is clamped (the engine would saturate it). Pairs wait for the request they depend on
(:class:`~.align.RequestHorizon`).

The nodes (:mod:`.nodes.common`) and the offline node-path replay (:mod:`.node_path`) run this one
class, so a bag replays what the node did.
"""
from __future__ import annotations

import math
from typing import Iterator, Optional, Sequence

from backlash_common.inputs import SeqCounter, StampGate, check_torque
from backlash_common.vehicle import Vehicle

from .align import RequestHorizon, StreamAligner

__all__ = ['EstimatorInput', 'size_steps']


class EstimatorInput:
    """Input checks and pairing of one estimator (``est`` has a ``delay`` buffer of the requests).

    Parameters
    ----------
    est : SizeEstimator or StateEstimator
        The estimator; requests go into ``est.delay``.
    vehicle : Vehicle
        Torque range (u_min, T_m_max, Nm) and the delay L_e (s).
    period : float
        The estimator's step (s).
    phased : bool
        The grid goes through the first torque request's stamp (the ECS instants), not through 0.
    max_gap, max_skew : float
        Longest gap bridged by interpolation (s); how far one stream may run ahead (s).
    stamp_tolerance : float
        How far (s) a stamp may lie ahead of the reference clock.
    request_margin : float
        Requests up to this far outside [u_min, T_m_max] (Nm) are clamped, further ones rejected.
    request_timeout : float
        Longest wall time (s) a pair waits for its request; ``math.inf`` in lockstep (simulated time).
    """

    def __init__(self, est, vehicle: Vehicle, period: float, phased: bool = False, max_gap: float = 0.05,
                 max_skew: float = 60.0, stamp_tolerance: float = 0.5, request_margin: float = 50.0,
                 request_timeout: float = math.inf):
        self.est = est
        self.vehicle = vehicle
        self.request_margin = request_margin
        # the prefilters sample at 1 kHz: max_skew seconds of samples per stream
        self.aligner = StreamAligner(period, max_gap, phased=phased, max_buffer=int(max_skew * 1000) + 100)
        self.horizon = RequestHorizon(vehicle.L_e, request_timeout, max_held=int(max_skew * 1000) + 100)
        tol = stamp_tolerance
        self.gates = {'engine': StampGate('engine_angle', tol), 'wheel': StampGate('wheel_angle', tol),
                      'request': StampGate('request', tol, allow_equal=True)}
        self.seqs = {'engine': SeqCounter('engine_angle_msgs'), 'wheel': SeqCounter('wheel_angle_msgs')}
        self.counters = {'requests_rejected_nonfinite': 0, 'requests_rejected_out_of_range': 0,
                         'requests_clamped': 0, 'requests_out_of_order': 0,
                         'angles_rejected_nonfinite': 0, 'stale_angle_samples': 0}
        self.origin_ns: Optional[int] = None

    def seconds(self, t_ns: int) -> float:
        """A stamp (ns) as the cores' time (s from the local origin: the first stamp, to the second).

        Stamps on the system clock (1.7e9 s) would leave a float64 only 0.2 us of resolution.
        """
        if self.origin_ns is None:
            self.origin_ns = t_ns // 1_000_000_000 * 1_000_000_000
        return (t_ns - self.origin_ns) * 1e-9

    def request(self, stamp_ns: int, torque: float, reference_ns: Optional[int], now: float) -> list:
        """A torque request (Nm) stamped ``stamp_ns``; the pairs it releases (``now``: wall s)."""
        c = self.counters
        if not self.gates['request'].accept(stamp_ns, reference_ns):
            return []
        v = self.vehicle
        chk = check_torque(torque, v.u_min, v.T_m_max, self.request_margin)
        if chk.value is None:
            c['requests_rejected_' + chk.reason] += 1
            return []
        if chk.reason:
            c['requests_clamped'] += 1
        self.aligner.set_phase(stamp_ns)
        if not self.est.delay.push(self.seconds(stamp_ns), chk.value):
            c['requests_out_of_order'] += 1
            return []
        self.horizon.request(stamp_ns)
        return self.horizon.release(now)

    def angles(self, which: str, stamp_ns: int, seq: int, stamps: Sequence[int], theta: Sequence[float],
               omega: Sequence[float], stale: Sequence[bool], reference_ns: Optional[int],
               now: float) -> Optional[list]:
        """An angle batch of ``which`` ('engine' | 'wheel'); the pairs it releases, None if nothing was used."""
        if not self.gates[which].accept(stamp_ns, reference_ns):
            return None
        self.seqs[which].push(seq)
        n = len(stamps)
        if not (len(theta) == n and len(omega) == n and len(stale) == n):
            self.counters['angles_rejected_nonfinite'] += 1
            return None
        if any(stale) or not all(math.isfinite(a) and math.isfinite(w) for a, w in zip(theta, omega)):
            keep = [j for j in range(n) if not stale[j] and math.isfinite(theta[j]) and math.isfinite(omega[j])]
            n_stale = sum(1 for s in stale if s)
            self.counters['stale_angle_samples'] += n_stale
            self.counters['angles_rejected_nonfinite'] += n - len(keep) - n_stale
            if not keep:
                return None
            stamps = [stamps[j] for j in keep]
            theta = [theta[j] for j in keep]
            omega = [omega[j] for j in keep]
        self.aligner.add(0 if which == 'engine' else 1, stamps, theta, omega)
        return self.horizon.offer(self.aligner.pairs(), now)

    def release(self, now: float) -> list:
        """Pairs whose wait for a request is over (requests stopped; ``now``: wall s)."""
        return self.horizon.release(now)

    def health(self) -> tuple[dict, list]:
        """Input counters for /diagnostics and the names of the problems seen."""
        values = dict(self.counters)
        for g in self.gates.values():
            values.update(g.counters)
        for s in self.seqs.values():
            values.update(s.counters)
        values.update({f'pairs_{k}': v for k, v in self.aligner.counters.items()})
        values.update({f'pairs_{k}_for_request': v for k, v in self.horizon.counters.items()})
        problems = [k for k, v in values.items() if v and (
            k.startswith('requests_rejected') or k.endswith(('_future', '_backwards', '_lost'))
            or k == 'angles_rejected_nonfinite')]
        return values, problems


def size_steps(est, seconds, pairs) -> Iterator[int]:
    """Step the size estimator on each pair (t_ns, theta_m, omega_m, theta_l, omega_l); yield the stamp (ns)
    of every step that gave an estimate (none before the first torque request)."""
    for t_ns, th_m, om_m, th_l, om_l in pairs:
        est.step(seconds(t_ns), th_m, th_l, om_m, om_l)
        if est.x is not None:
            yield t_ns
