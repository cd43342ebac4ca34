"""Messages and records of the ``plant`` node: pulse batches, truth, request latency.

Kept apart from the node's control flow (:mod:`.plant`): building a message
from the simulator's output, and the bookkeeping of when each ECS sample
went out and when its reply came in.
"""
from __future__ import annotations

import time
from array import array
from collections import OrderedDict
from typing import Optional

from backlash_msgs.msg import PlantTruth, PulseEvents

from backlash_common.wire import set_header
from backlash_common.timing import Stats, TimingLog

from ..streams import Batch

__all__ = ['pulse_message', 'truth_message', 'ReplyTimes']

_TRUTH = ('t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 't_m', 't_l', 't_s', 'theta_b', 'theta_d',
          'accel', 'u_delayed')


def pulse_message(batch: Batch, sensor, name: str, epoch_ns: int, msg=None):
    """The PulseEvents message of one batch (stamps shifted by the stamping epoch): ``msg`` filled (a light
    message of :mod:`backlash_common.wire`), or a new rclpy message."""
    msg = PulseEvents() if msg is None else msg
    msg.edge_count, msg.seq, msg.teeth, msg.missing_teeth = batch.edge_count, batch.seq, sensor.teeth, sensor.missing
    msg.timer_resolution = sensor.timer_resolution
    set_header(msg, epoch_ns + batch.stamp_ns, name)
    msg.edge_stamps_ns = array('q', [epoch_ns + s for s in batch.edges] if epoch_ns else batch.edges)
    return msg


def truth_message(steps: list, alpha: float, seq: int, epoch_ns: int, end_ns: int, msg=None):
    """The PlantTruth message of one control period's steps (truth, engine, wheel): ``msg`` filled (a light
    message), or a new rclpy message."""
    msg = PlantTruth() if msg is None else msg
    msg.alpha, msg.seq, msg.epoch_ns = float(alpha), seq, int(epoch_ns)
    set_header(msg, epoch_ns + end_ns, '')
    cols = list(zip(*[s[0] for s in steps]))
    for key, col in zip(_TRUTH, cols):
        setattr(msg, key, array('d', col))
    return msg


class ReplyTimes:
    """When each ECS sample was published and when the request answering it came (wall ns).

    The request latency (sample k published -> request k received by the
    plant, the receiving end of the bus) goes into :attr:`latency` (s) and,
    with a timing log, into its ``ecs`` and ``request`` streams.
    """

    def __init__(self, log: TimingLog, keep: int = 1000):
        self.log = log
        self.keep = keep
        self.published: OrderedDict = OrderedDict()   # counter -> wall ns
        self.answered: set = set()
        self.latency = Stats()

    def on_publish(self, counter: int, stamp_ns: int) -> None:
        """ECS sample ``counter`` (stamped ``stamp_ns``) goes out now."""
        now = time.time_ns()
        self.published[counter] = now
        while len(self.published) > self.keep:
            old, _ = self.published.popitem(last=False)
            self.answered.discard(old)
        self.log.record('ecs', counter, stamp_ns, now)

    def on_reply(self, counter: int) -> Optional[float]:
        """A valid request answering ``counter`` arrived now; its latency (s), None if not the first."""
        now = time.time_ns()
        sent = self.published.get(counter)
        if sent is None or counter in self.answered:
            return None
        self.answered.add(counter)
        lat = (now - sent) * 1e-9
        self.latency.add(lat)
        self.log.record('request', counter, now)
        return lat
