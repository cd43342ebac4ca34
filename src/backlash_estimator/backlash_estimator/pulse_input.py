"""The ``pulse_prefilter`` node's message path, without ROS: checks, loss accounting, the channel.

One pulse batch (backlash_msgs/PulseEvents, as plain values) at a time: the tooth geometry must be
the vehicle's, the stamp must pass the :class:`~backlash_common.inputs.StampGate`, ``seq`` gaps are
counted, the cumulative edge count bridges edges lost with a whole message, and the edges go to the
:class:`~backlash_estimator.channel.SensorChannel`. The node (:mod:`.nodes.pulse_prefilter`) and the
offline node-path replay (:mod:`.node_path`) both run it, so a bag replays exactly what the node did.
"""
from __future__ import annotations

from typing import Mapping, Optional, Sequence

from backlash_common.inputs import SeqCounter, StampGate
from backlash_common.vehicle import Vehicle

from .channel import AngleSamples, SensorChannel
from .prefilter import DEFAULTS
from .pulses import count_delta

__all__ = ['PulseInput', 'make_channel']


def make_channel(vehicle: Vehicle, sensor: str, prefilter: Optional[Mapping] = None, output_period: float = 0.001,
                 min_edges: int = 5, max_lost: int = 3) -> SensorChannel:
    """The node's :class:`SensorChannel` of ``sensor`` ('engine' | 'wheel') from its tuning.

    Parameters
    ----------
    vehicle : Vehicle
        Tooth counts and the pulse timer's resolution (s).
    prefilter : mapping, optional
        The sensor's ``prefilter.<sensor>`` section (``tooth_error_std`` rad, ``q_jerk`` rad^2/s^5,
        ``learn_pattern``, ``pattern_memory`` revolutions); missing keys take the node's defaults.
    output_period : float
        Output grid spacing (s). ``min_edges``, ``max_lost``: as the node's parameters.
    """
    p = dict(prefilter or {})
    teeth = vehicle.engine_teeth if sensor == 'engine' else vehicle.wheel_teeth
    missing = vehicle.engine_missing_teeth if sensor == 'engine' else 0
    return SensorChannel(teeth, missing, vehicle.pulse_timer_resolution, sensor,
                         {'tooth_error_std': float(p.get('tooth_error_std', 0.0)),
                          'q_jerk': float(p.get('q_jerk', DEFAULTS[sensor]['q_jerk']))},
                         {'learn_pattern': bool(p.get('learn_pattern', False)),
                          'pattern_memory': int(p.get('pattern_memory', 30))},
                         output_period=output_period, min_edges=min_edges, max_lost=max_lost)


class PulseInput:
    """Checks and feeds pulse batches into a :class:`SensorChannel`.

    Parameters
    ----------
    channel : SensorChannel
        The sensor's decoder and prefilter.
    stamp_tolerance : float
        How far (s) a batch stamp may lie ahead of the reference clock.

    Attributes
    ----------
    counters : dict
        ``batches``, ``edges``, ``count_jumps``, ``edges_lost_in_transport``, ``bad_geometry``.
    gate, seq : StampGate, SeqCounter
        The stamp check and the message-loss count.
    """

    def __init__(self, channel: SensorChannel, stamp_tolerance: float = 0.5):
        self.channel = channel
        self.gate = StampGate('batch', stamp_tolerance)
        self.seq = SeqCounter('batches')
        self.count: Optional[int] = None
        self.counted = False
        self.counters = {'batches': 0, 'edges': 0, 'count_jumps': 0, 'edges_lost_in_transport': 0,
                         'bad_geometry': 0}

    def push(self, teeth: int, missing: int, stamp_ns: int, seq: int, edge_count: int, edges: Sequence[int],
             edge_teeth: Optional[Sequence[int]], reference_ns: Optional[int]) -> tuple[bool, Optional[AngleSamples]]:
        """One batch: (accepted, the samples it completes or None).

        ``edges``: edge stamps (ns); ``edge_teeth``: the sender's tooth index per edge or None;
        ``reference_ns``: the clock the stamp is checked against (None: order only, simulated time).
        """
        c = self.counters
        ch = self.channel
        if (teeth, missing) != (ch.n_teeth, ch.missing):
            c['bad_geometry'] += 1
            return False, None
        if not self.gate.accept(stamp_ns, reference_ns):
            return False, None
        c['batches'] += 1
        self.seq.push(seq)
        # a sender that gives tooth indexes stamps only some of its edges (the CAN bridge: the latest
        # of each frame): its count is not a loss check. A batch without edges is not checked and
        # leaves the count (the bridge's batches carry none while its 60-2 decoder synchronises; after
        # a lost message the next batch with edges still shows the loss)
        self.counted = self.counted or edge_teeth is not None
        lost = 0
        if not self.counted and len(edges):
            if self.count is not None:
                delta = count_delta(self.count, edge_count)
                if delta != len(edges):
                    c['count_jumps'] += 1
                    if len(edges) < delta < len(edges) + 10_000:   # more is not a loss: a restarted sender
                        lost = delta - len(edges)
                        c['edges_lost_in_transport'] += lost
            self.count = edge_count
        pf = ch.pf
        used = pf.counters['edges']
        out = ch.push(edges, stamp_ns, lost, edge_teeth)
        c['edges'] += pf.counters['edges'] - used
        return True, out
