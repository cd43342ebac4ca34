"""``state_estimator`` node: powertrain state and position in the gap (Paper IV).

Subscribes ``estimation/engine/angle`` and ``estimation/wheel/angle``
(paired by stamp), ``powertrain/torque_request`` (u) and
``estimation/backlash/size`` (the filtered alpha and the wheel-sensor
centre offset); runs :class:`~backlash_estimator.state_estimator.StateEstimator`
at every paired stamp and publishes ``estimation/powertrain/state``
(backlash_msgs/PowertrainState) and ``/diagnostics``.

For reproducible lockstep runs a pair at time t waits until a size
estimate with stamp >= t - 1/size_rate has arrived (``wait_for_size``),
unless no size estimator publishes (then the vehicle file's alpha and a
zero offset are used). Non-finite inputs and stamps going backwards are
dropped and counted; stale inputs are reported and the estimate holds.
"""
from __future__ import annotations

import collections
import math
import time

from powertrain_sim.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import AngleEstimate, BacklashSize, PowertrainState, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from powertrain_sim.nodes.common import (COMMAND_QOS, DIAG_QOS, SENSOR_QOS, declare,  # noqa: E402
                                         diag_array, diag_status, ns_to_time, run_node, time_to_ns)
from powertrain_sim.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..state_estimator import CONTACT, StateEstimator, StateParams  # noqa: E402
from .common import AnglePairs, declare_dataclass  # noqa: E402


class StateEstimatorNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('state_estimator')
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; empty: reference car")
        self.wait_for_size = declare(self, 'wait_for_size', True,
                                     'wait for the size estimate of each instant (reproducible runs)')
        self.size_period = declare(self, 'size_period', 0.01, 'period of the size estimates (s)',
                                   lambda v: v > 0, 'must be > 0')
        self.stale_after = declare(self, 'stale_after', 0.5, 'input age (wall s) reported as stale',
                                   lambda v: v > 0, 'must be > 0')
        params = declare_dataclass(self, StateParams, 'state')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        self.vehicle = vehicle
        self.est = StateEstimator(vehicle, params)
        self.pairs = AnglePairs()
        self.queue: collections.deque = collections.deque()
        self.size_ns = -1
        self.rejected = 0
        self.stale_inputs = 0
        self._stale_seen = 0
        self.steps = 0
        self.last_input = time.monotonic()
        self.create_subscription(AngleEstimate, 'estimation/engine/angle',
                                 lambda m: self._on_angle('engine', m), SENSOR_QOS)
        self.create_subscription(AngleEstimate, 'estimation/wheel/angle',
                                 lambda m: self._on_angle('wheel', m), SENSOR_QOS)
        self.create_subscription(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.create_subscription(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
        self.pub = self.create_publisher(PowertrainState, 'estimation/powertrain/state', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.wall0 = time.monotonic()
        self.create_timer(1.0, self._diag, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'state estimator at {params.rate} Hz')

    def _on_request(self, msg: TorqueRequest) -> None:
        t = time_to_ns(msg.header.stamp) * 1e-9
        if not math.isfinite(msg.torque) or not self.est.delay.push(t, msg.torque):
            self.rejected += 1

    def _on_size(self, msg: BacklashSize) -> None:
        if not (math.isfinite(msg.alpha_hat_filtered) and math.isfinite(msg.theta_o_pos)
                and math.isfinite(msg.theta_o_neg)):
            self.rejected += 1
            return
        self.size_ns = max(self.size_ns, time_to_ns(msg.header.stamp))
        self.est.set_alpha(msg.alpha_hat_filtered)
        self.est.set_offset(0.5 * (msg.theta_o_pos + msg.theta_o_neg))
        self._drain()

    def _on_angle(self, which: str, msg: AngleEstimate) -> None:
        if not (math.isfinite(msg.theta) and math.isfinite(msg.omega)):
            self.rejected += 1
            return
        if msg.stale:  # a prediction without edges: hold (predict only), report
            self.stale_inputs += 1
            return
        self.last_input = time.monotonic()
        self.queue.extend(self.pairs.add(which, msg))
        self._drain()

    def _drain(self) -> None:
        waiting = self.wait_for_size and self.count_publishers('estimation/backlash/size') > 0
        while self.queue:
            t_ns, em, wm = self.queue[0]
            if waiting and self.size_ns < t_ns - int(self.size_period * 1e9) + 1:
                return
            self.queue.popleft()
            self._step(t_ns, em, wm)

    def _step(self, t_ns: int, em, wm) -> None:
        est = self.est
        est.step(t_ns * 1e-9, em.theta, wm.theta + est.theta_o, em.omega, wm.omega)
        if est.x is None:
            return  # waiting for the first torque request
        self.steps += 1
        out = PowertrainState(x=[float(v) for v in est.x], theta_d=est.theta_d, alpha=est.alpha,
                              mode=(PowertrainState.MODE_CONTACT if est.mode_at_t == CONTACT
                                    else PowertrainState.MODE_BACKLASH))
        out.covariance = [float(v) for v in est.P.reshape(-1)]
        out.header.stamp = ns_to_time(t_ns)
        out.header.frame_id = 'powertrain'
        self.pub.publish(out)

    def _diag(self) -> None:
        age = time.monotonic() - self.last_input
        stale = age > self.stale_after or self.stale_inputs > self._stale_seen
        self._stale_seen = self.stale_inputs
        innov = [math.sqrt(v) for v in self.est.innovation_sq]
        values = {'steps': self.steps, 'update_rate_hz': self.steps / max(time.monotonic() - self.wall0, 1e-9),
                  'mode': self.est.mode_at_t, 'alpha': self.est.alpha, 'theta_o': self.est.theta_o,
                  'contacts': len(self.est.contacts), 'queued': len(self.queue),
                  'innovation_rms_theta_m': innov[0], 'innovation_rms_theta_l': innov[1],
                  'rejected_inputs': self.rejected, 'unpaired_angles': self.pairs.unpaired,
                  'stale_angle_inputs': self.stale_inputs,
                  'input_age_s': age, 'stale': stale}
        level = 1 if stale or self.rejected else 0
        msg = 'inputs stale: holding the estimate' if stale else ('ok' if not self.rejected else
                                                                  'inputs rejected (see values)')
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))


def main(args=None):
    """Console script ``state_estimator``."""
    raise SystemExit(run_node(StateEstimatorNode, args))


if __name__ == '__main__':
    main()
