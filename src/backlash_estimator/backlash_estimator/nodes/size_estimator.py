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

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import BacklashSize  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.ros import SENSOR_QOS, declare, ns_to_time, run_node  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..size_estimator import SizeEstimator, SizeParams  # noqa: E402
from .common import EstimatorInputs, declare_dataclass  # noqa: E402


class SizeEstimatorNode(EstimatorInputs, Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('size_estimator')
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; its alpha "
                               'is the initial guess; empty: reference car')
        initial_alpha = declare(self, 'initial_alpha', -1.0, 'initial guess of alpha (rad); < 0: the '
                                "vehicle file's")
        stale_after = declare(self, 'stale_after', 0.5, 'input age (wall s) reported as stale',
                              lambda v: v > 0, 'must be > 0')
        params = declare_dataclass(self, SizeParams, 'size')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        if initial_alpha >= 0:
            vehicle = vehicle.replace(alpha=initial_alpha)
        self.period_ns = int(round(1e9 / params.rate))
        self.pub = self.create_publisher(BacklashSize, 'estimation/backlash/size', SENSOR_QOS)
        self.setup_inputs(SizeEstimator(vehicle, params), stale_after)
        self.get_logger().info(f'size estimator at {params.rate} Hz, initial alpha {vehicle.alpha} rad')

    def _on_pairs(self, pairs) -> None:
        for t_ns, em, wm in pairs:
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

    def _diag_values(self) -> dict:
        return {'alpha_hat': self.est.alpha_hat, 'alpha_hat_filtered': self.est.alpha_filtered,
                'mode': self.est.mode, 'traverses': self.est.traverses}


def main(args=None):
    """Console script ``size_estimator``."""
    raise SystemExit(run_node(SizeEstimatorNode, args))


if __name__ == '__main__':
    main()
