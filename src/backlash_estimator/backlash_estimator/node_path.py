"""The live graph's estimator path, offline: a bag's messages through the nodes' own cores.

``replay BAG`` runs the offline chain (:class:`~.chain.EstimatorChain`: the whole recording at once,
the prefilters knowing the next edge). The graph's nodes work message by message: the
``pulse_prefilter`` node (:class:`~.pulse_input.PulseInput` + :class:`~.channel.SensorChannel`)
turns each pulse batch into an angle batch, the ``size_estimator`` node
(:class:`~.estimator_input.EstimatorInput` + :class:`~.size_estimator.SizeEstimator`) pairs the angle
batches on its grid and steps when the torque request each pair depends on is known. This module
feeds a bag's ``powertrain/*/pulses`` and ``powertrain/torque_request`` messages, in the order they
were recorded, through those very classes, and compares the result with what the live graph
recorded: the prefilters' ``estimation/*/angle`` samples (by stamp) and the size estimator's
``estimation/backlash/size`` (by stamp). Of a lockstep run (simulated time: every pair waits for its
request, nothing depends on the wall clock) the replay is the live run, to rounding.

The node parameters are the ones the graphs give them: the estimator file's ``prefilter.*`` and
``size.*`` sections, the size estimator's ``initial_alpha``; the node defaults for the rest
(``output_period`` 1 ms, ``min_edges`` 5, ``max_lost_edges`` 3, the input tolerances).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Dict, Mapping, Optional

import numpy as np

from backlash_common.vehicle import Vehicle

from .estimator_input import EstimatorInput, size_steps
from .pulse_input import PulseInput, make_channel
from .size_estimator import SizeEstimator, SizeParams

__all__ = ['NodePathResult', 'replay_node_path', 'TOPICS']

#: what the node path reads from a bag
TOPICS = ('powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/torque_request',
          'estimation/engine/angle', 'estimation/wheel/angle', 'estimation/backlash/size')
_SENSORS = ('engine', 'wheel')


@dataclasses.dataclass
class NodePathResult:
    """The node path's estimates and their comparison with the live ones.

    Attributes
    ----------
    alpha_hat : dict of ndarray
        ``t_ns`` (ns) and ``alpha_hat`` (rad) of every size estimate of the replay.
    summary : dict
        ``size``: ``compared`` (live estimates with a replayed one at the same stamp), ``live``,
        ``replayed``, ``alpha_hat_max_abs_diff_rad``; ``angles``: per sensor ``compared`` samples,
        ``live`` ones (in real time more: the stale predictions the node publishes from its wall-clock
        timer when no pulses come, which a replay has no cause to make; none in lockstep),
        ``theta_max_abs_diff_rad``,
        ``omega_max_abs_diff_rad_s``; ``input_counters`` of the replayed
        nodes (rejected and lost inputs: a bag that lost messages shows them here).
    """

    alpha_hat: Dict[str, np.ndarray]
    summary: dict


def _diff(live_t, live_v, rep: Dict[int, float]) -> tuple:
    d = [abs(v - rep[t]) for t, v in zip(live_t, live_v) if t in rep]
    return len(d), (max(d) if d else None)


def replay_node_path(reader, vehicle: Vehicle, sections: Mapping, initial_alpha: Optional[float] = None,
                     progress=None) -> NodePathResult:
    """Run the bag's inputs through the nodes' cores; compare with the recorded outputs.

    Parameters
    ----------
    reader : backlash_common.bag.BagReader
        The open bag.
    vehicle : Vehicle
        The nodes' vehicle model (tooth counts, L_e, torque range); its alpha is the size estimator's
        initial guess unless ``initial_alpha`` (rad) is given.
    sections : mapping
        The estimator file's sections (``prefilter``, ``size``), as the nodes get them.
    progress : callable, optional
        Called with the fraction of messages done (0..1).
    """
    if initial_alpha is not None:
        vehicle = vehicle.replace(alpha=initial_alpha)
    pf_sections = sections.get('prefilter') or {}
    inputs = {s: PulseInput(make_channel(vehicle, s, pf_sections.get(s))) for s in _SENSORS}
    size = SizeEstimator(vehicle, SizeParams.from_mapping(sections.get('size'), 'size'))
    size_in = EstimatorInput(size, vehicle, 1.0 / size.params.rate, phased=True)
    rep_t, rep_a = [], []
    rep_angles = {s: ({}, {}) for s in _SENSORS}
    live_angles = {s: ([], [], []) for s in _SENSORS}
    live_size = ([], [])
    out_seq = {s: 0 for s in _SENSORS}
    total = sum(reader.topics.get(t, ('', 0))[1] for t in TOPICS)

    def step(pairs) -> None:
        for t_ns in size_steps(size, size_in.seconds, pairs):
            rep_t.append(t_ns)
            rep_a.append(size.alpha_hat)

    for k, m in enumerate(reader.messages([t for t in TOPICS if t in reader.topics])):
        msg, topic = m.msg, m.topic
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
        if topic.endswith('/pulses'):
            s = topic.split('/')[1]
            teeth = [int(x) for x in msg.edge_teeth] if len(msg.edge_teeth) else None
            ok, out = inputs[s].push(int(msg.teeth), int(msg.missing_teeth), stamp, int(msg.seq),
                                     int(msg.edge_count), [int(x) for x in msg.edge_stamps_ns], teeth, None)
            if out is None:
                continue
            th, om = rep_angles[s]
            for t, a, w in zip(out.stamps_ns, out.theta, out.omega):
                th[int(t)], om[int(t)] = float(a), float(w)
            out_seq[s] += 1
            ready = size_in.angles(s, int(out.stamps_ns[-1]), out_seq[s], [int(x) for x in out.stamps_ns],
                                   list(map(float, out.theta)), list(map(float, out.omega)),
                                   [bool(x) for x in out.stale], None, 0.0)
            if ready:
                step(ready)
        elif topic == 'powertrain/torque_request':
            ready = size_in.request(stamp, float(msg.torque), None, 0.0)
            if ready:
                step(ready)
        elif topic == 'estimation/backlash/size':
            live_size[0].append(stamp)
            live_size[1].append(float(msg.alpha_hat))
        else:
            lt, la, lw = live_angles[topic.split('/')[1]]
            lt.extend(int(x) for x in msg.stamps_ns)
            la.extend(float(x) for x in msg.theta)
            lw.extend(float(x) for x in msg.omega)
        if progress is not None and k % 2000 == 0 and total:
            progress(k / total)
    step(size_in.release(math.inf))
    n, dmax = _diff(live_size[0], live_size[1], dict(zip(rep_t, rep_a)))
    summary = {'size': {'compared': n, 'live': len(live_size[0]), 'replayed': len(rep_t),
                        'alpha_hat_max_abs_diff_rad': dmax,
                        'alpha_hat_final': rep_a[-1] if rep_a else None},
               'angles': {}, 'input_counters': {}}
    for s in _SENSORS:
        lt, la, lw = live_angles[s]
        th, om = rep_angles[s]
        n_th, d_th = _diff(lt, la, th)
        _, d_om = _diff(lt, lw, om)
        summary['angles'][s] = {'compared': n_th, 'live': len(lt), 'replayed': len(th),
                                'theta_max_abs_diff_rad': d_th, 'omega_max_abs_diff_rad_s': d_om}
        c = dict(inputs[s].counters)
        c.update(inputs[s].gate.counters)
        c.update(inputs[s].seq.counters)
        summary['input_counters'][f'{s}_prefilter'] = c
    summary['input_counters']['size_estimator'] = size_in.health()[0]
    return NodePathResult({'t_ns': np.asarray(rep_t, dtype=np.int64), 'alpha_hat': np.asarray(rep_a)}, summary)
