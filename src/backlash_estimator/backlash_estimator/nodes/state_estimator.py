"""``state_estimator`` node: powertrain state and position in the gap (Paper IV).

Subscribes ``estimation/engine/angle`` and ``estimation/wheel/angle``
(backlash_msgs/AngleEstimates, paired by time on the 1 kHz grid),
``powertrain/torque_request`` (u) and ``estimation/backlash/size`` (the
filtered alpha and the wheel-sensor centre offset); runs
:class:`~backlash_estimator.state_estimator.StateEstimator` at every grid
instant both angle streams cover and publishes the new estimates as one
``estimation/powertrain/state`` message (backlash_msgs/PowertrainStates)
per input batch, and ``/diagnostics``.

``wait_for_size`` (lockstep runs, reproducible): a pair at time t waits
until a size estimate with stamp >= t - ``size_period`` has arrived, unless
no size estimator publishes (then the vehicle file's alpha and a zero
offset are used). In real time it is off: the newest size estimate is used,
nothing waits. Bad input (see :mod:`.common`) is dropped and counted; stale
inputs are reported and the estimate holds. The pairs waiting for a size
estimate are bounded (``max_queue``; the oldest are dropped and counted).

Restarts: the node persists nothing. Its filter state (angles, speeds,
torques, the position in the gap) is re-initialised from the next angle
pair and torque request, as at a first start, and alpha and the sensor
centre offset come with the next size estimate (the size estimator is the
one that persists what was learnt, :mod:`.size_estimator`).
"""
from __future__ import annotations

import collections
import math
import time

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import BacklashSize, PowertrainStates  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.inputs import SeqCounter, StampGate  # noqa: E402
from backlash_common.ros import POSITIVE, SENSOR_QOS, declare, run_node, stamp_reference_ns, time_to_ns  # noqa: E402
from backlash_common.wire import set_header  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..state_estimator import CONTACT, StateEstimator, StateParams  # noqa: E402
from .common import EstimatorInputs, declare_dataclass  # noqa: E402


class StateEstimatorNode(EstimatorInputs, Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__('state_estimator', **node_kwargs)
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; empty: reference car",
                               read_only=True)
        self.wait_for_size = declare(self, 'wait_for_size', True,
                                     'wait for the size estimate of each instant (reproducible lockstep '
                                     'runs; off in real time)', read_only=True)
        self.size_period = declare(self, 'size_period', 0.01, 'period of the size estimates (s)',
                                   *POSITIVE, lo=0.0, hi=1.0, read_only=True)
        self.max_queue = declare(self, 'max_queue', 20000, 'pairs kept while waiting for size estimates (-)',
                                 lambda v: v >= 1, 'must be >= 1', lo=1, hi=10_000_000, read_only=True)
        self.declare_inputs()
        params = declare_dataclass(self, StateParams, 'state')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        self.queue: collections.deque = collections.deque()
        self.size_ns = -1
        self.size_gate = StampGate('size', self.stamp_tolerance)
        self.size_seq = SeqCounter('size_msgs')
        self.size_rejected = 0
        self.queue_dropped = 0
        self.seq = 0
        self.wire.subscribe(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
        self.pub = self.wire.publisher(PowertrainStates, 'estimation/powertrain/state', SENSOR_QOS)
        self.setup_inputs(StateEstimator(vehicle, params), vehicle, 1.0 / params.rate)
        self._size_published = False
        # the graph query stays off the per-message path
        self.create_timer(0.5, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'state estimator at {params.rate} Hz, '
                               f'{"waiting for" if self.wait_for_size else "not waiting for"} size estimates')

    def _on_size(self, msg: BacklashSize) -> None:
        if not self.size_gate.accept(time_to_ns(msg.header.stamp), stamp_reference_ns(self)):
            return
        self.size_seq.push(msg.seq)
        a = msg.alpha_hat_filtered
        if not (math.isfinite(a) and 0 < a < 0.5 and math.isfinite(msg.theta_o_pos)
                and math.isfinite(msg.theta_o_neg)):
            self.size_rejected += 1
            return
        self._size_published = True
        self.size_ns = max(self.size_ns, time_to_ns(msg.header.stamp))
        self.est.set_alpha(a)
        self.est.set_offset(0.5 * (msg.theta_o_pos + msg.theta_o_neg))
        if self.queue:
            self._drain()

    def _on_pairs(self, pairs) -> None:
        self.queue.extend(pairs)
        over = len(self.queue) - self.max_queue
        if over > 0:
            self.queue_dropped += over
            for _ in range(over):
                self.queue.popleft()
        self._drain()

    def _tick(self) -> None:
        self._size_published = self.count_publishers('estimation/backlash/size') > 0
        self._drain()

    def _drain(self) -> None:
        # bounded work per callback: a long backlog is worked off over several
        # callbacks, so Ctrl-C / SIGINT is served promptly
        waiting = self.wait_for_size and self._size_published
        need = int(self.size_period * 1e9) - 1
        est = self.est
        stamps, xs, tds, alphas, modes = [], [], [], [], []
        budget = 2000
        q = self.queue
        while q and budget > 0:
            budget -= 1
            t_ns, th_m, om_m, th_l, om_l = q[0]
            if waiting and self.size_ns < t_ns - need:
                break
            q.popleft()
            theta_o = est.theta_o
            est.step(self.seconds(t_ns), th_m, th_l + theta_o, om_m, om_l)
            if est.x is None:
                continue  # waiting for the first torque request
            self.steps += 1
            stamps.append(t_ns)
            xs.extend(est.x.tolist())
            tds.append(est.theta_d)
            alphas.append(est.alpha)
            modes.append(PowertrainStates.MODE_CONTACT if est.mode_at_t == CONTACT
                         else PowertrainStates.MODE_BACKLASH)
        if stamps:
            out = self.pub.new()
            out.seq, out.stamps_ns, out.x, out.theta_d, out.alpha, out.mode = self.seq, stamps, xs, tds, alphas, modes
            out.covariance = est.P.reshape(-1)
            set_header(out, stamps[-1], 'powertrain')
            self.pub.publish(out)
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            self.timing.record('state', stamps[0], stamps[-1], time.time_ns())

    def _diag_values(self) -> dict:
        values = {'mode': self.est.mode_at_t, 'alpha': self.est.alpha, 'theta_o': self.est.theta_o,
                  'contacts': len(self.est.contacts), 'queued': len(self.queue),
                  'queue_dropped': self.queue_dropped, 'size_rejected': self.size_rejected}
        values.update(self.size_gate.counters)
        values.update(self.size_seq.counters)
        return values


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = StateEstimatorNode


def main(args=None):
    """Console script ``state_estimator``."""
    raise SystemExit(run_node(StateEstimatorNode, args))


if __name__ == '__main__':
    main()
