"""``size_estimator`` node: backlash size from the two angle estimates (Paper V).

Subscribes ``estimation/engine/angle`` and ``estimation/wheel/angle``
(backlash_msgs/AngleEstimates, paired by time on the estimator's grid: one
step every 1/``size.rate`` s of elapsed time, at the instants of the ECS
samples -- the grid goes through the first torque request's stamp --
whatever the stamps of the two streams) and ``powertrain/torque_request`` (the control signal u,
delayed by L_e inside the filter); runs
:class:`~backlash_estimator.size_estimator.SizeEstimator` at every grid
instant and publishes ``estimation/backlash/size`` (backlash_msgs/BacklashSize)
and ``/diagnostics`` (update rate, innovation RMS, rejected and stale
inputs). Bad input (see :mod:`.common`) is dropped and counted; angle
samples flagged ``stale`` (the prefilter saw no edge for too long) are not
used: the filter holds its estimate and the status reports the stale input.
"""
from __future__ import annotations

import time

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

    def __init__(self, **node_kwargs):
        super().__init__('size_estimator', **node_kwargs)
        vehicle_file = declare(self, 'vehicle_file', '', "the estimator's vehicle model; its alpha "
                               'is the initial guess; empty: reference car', read_only=True)
        initial_alpha = declare(self, 'initial_alpha', -1.0, 'initial guess of alpha (rad, load side); < 0: '
                                "the vehicle file's (a vehicle file allows [0, 0.5] rad)", lo=-1.0, hi=0.5,
                                read_only=True)
        self.declare_inputs()
        params = declare_dataclass(self, SizeParams, 'size')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        if initial_alpha >= 0:
            vehicle = vehicle.replace(alpha=initial_alpha)
        self.seq = 0
        self.pub = self.create_publisher(BacklashSize, 'estimation/backlash/size', SENSOR_QOS)
        self.setup_inputs(SizeEstimator(vehicle, params), vehicle, 1.0 / params.rate, phased=True)
        self.get_logger().info(f'size estimator at {params.rate} Hz, initial alpha {vehicle.alpha} rad')

    def _on_pairs(self, pairs) -> None:
        est = self.est
        for t_ns, th_m, om_m, th_l, om_l in pairs:
            est.step(self.seconds(t_ns), th_m, th_l, om_m, om_l)
            if est.x is None:
                continue  # waiting for the first torque request
            self.steps += 1
            out = BacklashSize(alpha_hat=est.alpha_hat, alpha_hat_filtered=est.alpha_filtered,
                               theta_o_pos=est.theta_o_pos, theta_o_neg=est.theta_o_neg,
                               mode=est.mode_index, traverses=est.traverses, seq=self.seq)
            out.header.stamp = ns_to_time(t_ns)
            out.header.frame_id = 'wheel'
            self.pub.publish(out)
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            self.timing.record('size', t_ns, time.time_ns())

    def _diag_values(self) -> dict:
        return {'alpha_hat': self.est.alpha_hat, 'alpha_hat_filtered': self.est.alpha_filtered,
                'mode': self.est.mode, 'traverses': self.est.traverses}


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = SizeEstimatorNode


def main(args=None):
    """Console script ``size_estimator``."""
    raise SystemExit(run_node(SizeEstimatorNode, args))


if __name__ == '__main__':
    main()
