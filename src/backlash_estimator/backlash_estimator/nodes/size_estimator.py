"""``size_estimator`` node: backlash size from the two angle estimates (Paper V).

Subscribes ``estimation/engine/angle`` and ``estimation/wheel/angle``
(backlash_msgs/AngleEstimate, paired by stamp) and
``powertrain/torque_request`` (the control signal u, delayed by L_e inside
the filter); runs :class:`~backlash_estimator.size_estimator.SizeEstimator`
on the stamps that fall on its rate grid and publishes
``estimation/backlash/size`` (backlash_msgs/BacklashSize) and
``/diagnostics`` (update rate, innovation RMS, rejected inputs, stale
inputs). Non-finite angles or requests and stamps going backwards are
dropped and counted; angle estimates flagged ``stale`` (the prefilter saw
no edge for too long) are not used: the filter holds its estimate and the
status reports the stale input.
"""
from __future__ import annotations

import math
import time

from powertrain_sim.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import AngleEstimate, BacklashSize, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from powertrain_sim.nodes.common import (COMMAND_QOS, DIAG_QOS, SENSOR_QOS, declare,  # noqa: E402
                                         diag_array, diag_status, ns_to_time, run_node, time_to_ns)
from powertrain_sim.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..size_estimator import SizeEstimator, SizeParams  # noqa: E402
from .common import AnglePairs, declare_dataclass  # noqa: E402


class SizeEstimatorNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('size_estimator')
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; its alpha "
                               'is the initial guess; empty: reference car')
        initial_alpha = declare(self, 'initial_alpha', -1.0, 'initial guess of alpha (rad); < 0: the '
                                "vehicle file's")
        self.stale_after = declare(self, 'stale_after', 0.5, 'input age (wall s) reported as stale',
                                   lambda v: v > 0, 'must be > 0')
        params = declare_dataclass(self, SizeParams, 'size')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        if initial_alpha >= 0:
            vehicle = vehicle.replace(alpha=initial_alpha)
        self.est = SizeEstimator(vehicle, params)
        self.period_ns = int(round(1e9 / params.rate))
        self.pairs = AnglePairs()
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
        self.pub = self.create_publisher(BacklashSize, 'estimation/backlash/size', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.wall0 = time.monotonic()
        self.create_timer(1.0, self._diag, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'size estimator at {params.rate} Hz, initial alpha {vehicle.alpha} rad')

    def _on_request(self, msg: TorqueRequest) -> None:
        t = time_to_ns(msg.header.stamp) * 1e-9
        if not math.isfinite(msg.torque) or not self.est.delay.push(t, msg.torque):
            self.rejected += 1

    def _on_angle(self, which: str, msg: AngleEstimate) -> None:
        if not (math.isfinite(msg.theta) and math.isfinite(msg.omega)):
            self.rejected += 1
            return
        if msg.stale:  # a prediction without edges: hold (predict only), report
            self.stale_inputs += 1
            return
        self.last_input = time.monotonic()
        for t_ns, em, wm in self.pairs.add(which, msg):
            if t_ns % self.period_ns:
                continue
            self.est.step(t_ns * 1e-9, em.theta, wm.theta, em.omega, wm.omega)
            if self.est.x is None:
                continue  # waiting for the first torque request
            self.steps += 1
            out = BacklashSize(alpha_hat=self.est.alpha_hat, alpha_hat_filtered=self.est.alpha_filtered,
                               theta_o_pos=self.est.theta_o_pos, theta_o_neg=self.est.theta_o_neg,
                               mode=self.est.mode_index, traverses=self.est.traverses)
            out.header.stamp = ns_to_time(t_ns)
            out.header.frame_id = 'wheel'
            self.pub.publish(out)

    def _diag(self) -> None:
        age = time.monotonic() - self.last_input
        stale = age > self.stale_after or self.stale_inputs > self._stale_seen
        self._stale_seen = self.stale_inputs
        innov = [math.sqrt(v) for v in self.est.innovation_sq]
        values = {'steps': self.steps, 'update_rate_hz': self.steps / max(time.monotonic() - self.wall0, 1e-9),
                  'alpha_hat': self.est.alpha_hat, 'alpha_hat_filtered': self.est.alpha_filtered,
                  'mode': self.est.mode, 'traverses': self.est.traverses,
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
    """Console script ``size_estimator``."""
    raise SystemExit(run_node(SizeEstimatorNode, args))


if __name__ == '__main__':
    main()
