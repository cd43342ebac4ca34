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

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import BacklashSize, PowertrainState  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.ros import SENSOR_QOS, declare, ns_to_time, run_node, time_to_ns  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..state_estimator import CONTACT, StateEstimator, StateParams  # noqa: E402
from .common import EstimatorInputs, declare_dataclass  # noqa: E402


class StateEstimatorNode(EstimatorInputs, Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('state_estimator')
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; empty: reference car")
        self.wait_for_size = declare(self, 'wait_for_size', True,
                                     'wait for the size estimate of each instant (reproducible runs)')
        self.size_period = declare(self, 'size_period', 0.01, 'period of the size estimates (s)',
                                   lambda v: v > 0, 'must be > 0')
        stale_after = declare(self, 'stale_after', 0.5, 'input age (wall s) reported as stale',
                              lambda v: v > 0, 'must be > 0')
        params = declare_dataclass(self, StateParams, 'state')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        self.queue: collections.deque = collections.deque()
        self.size_ns = -1
        self.create_subscription(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
        self.pub = self.create_publisher(PowertrainState, 'estimation/powertrain/state', SENSOR_QOS)
        self.setup_inputs(StateEstimator(vehicle, params), stale_after)
        self._size_published = False
        self.create_timer(0.01, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'state estimator at {params.rate} Hz')

    def _on_size(self, msg: BacklashSize) -> None:
        if not (math.isfinite(msg.alpha_hat_filtered) and math.isfinite(msg.theta_o_pos)
                and math.isfinite(msg.theta_o_neg)):
            self.rejected += 1
            return
        self._size_published = True
        self.size_ns = max(self.size_ns, time_to_ns(msg.header.stamp))
        self.est.set_alpha(msg.alpha_hat_filtered)
        self.est.set_offset(0.5 * (msg.theta_o_pos + msg.theta_o_neg))
        self._drain()

    def _on_pairs(self, pairs) -> None:
        self.queue.extend(pairs)
        self._drain()

    def _tick(self) -> None:
        # the graph query stays off the per-message path: refreshed every 10 ms
        self._size_published = self.count_publishers('estimation/backlash/size') > 0
        self._drain()

    def _drain(self) -> None:
        # bounded work per callback: a long backlog is worked off over several
        # callbacks (the 10 ms timer), so Ctrl-C / SIGINT is served promptly
        waiting = self.wait_for_size and self._size_published
        budget = 500
        while self.queue and budget > 0:
            budget -= 1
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

    def _diag_values(self) -> dict:
        return {'mode': self.est.mode_at_t, 'alpha': self.est.alpha, 'theta_o': self.est.theta_o,
                'contacts': len(self.est.contacts), 'queued': len(self.queue)}


def main(args=None):
    """Console script ``state_estimator``."""
    raise SystemExit(run_node(StateEstimatorNode, args))


if __name__ == '__main__':
    main()
