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

Restarts: with ``state_file`` set, the node persists its estimate
(:mod:`backlash_common.state_file`: alpha_hat, the filtered alpha, the
traverse count) every ``state_period`` s from a timer (never in the
per-message path) and on a clean shutdown, and on start continues from a
valid file instead of the initial guess (the arbiter's ``min_traverses``
then holds at once). An unusable file is ignored with a warning naming the
file and the key. ``/diagnostics`` reports ``state_restored``,
``state_file``, ``restored_alpha_hat`` and the writes' cost.
"""
from __future__ import annotations

import math
import time

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import BacklashSize  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.ros import POSITIVE, SENSOR_QOS, declare, run_node  # noqa: E402
from backlash_common.state_file import EstimatorState, StateFileError, StateWriter, load_state, vehicle_id  # noqa: E402
from backlash_common.wire import set_header  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..size_estimator import SizeEstimator, SizeParams  # noqa: E402
from ..estimator_input import size_steps  # noqa: E402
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
        self.state_file = declare(self, 'state_file', '', 'JSON file the estimate is persisted to (every '
                                  'state_period s and on shutdown) and restored from at start; empty: off',
                                  read_only=True)
        state_period = declare(self, 'state_period', 1.0, 'period of the state file writes (wall s)',
                               *POSITIVE, lo=0.0, hi=3600.0, read_only=True)
        self.declare_inputs()
        params = declare_dataclass(self, SizeParams, 'size')
        vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        if initial_alpha >= 0:
            vehicle = vehicle.replace(alpha=initial_alpha)
        self.seq = 0
        self.pub = self.wire.publisher(BacklashSize, 'estimation/backlash/size', SENSOR_QOS)
        est = SizeEstimator(vehicle, params)
        self.setup_inputs(est, vehicle, 1.0 / params.rate, phased=True)
        self.vehicle_id = vehicle_id(vehicle)
        self.restored_alpha = math.nan
        self.last_t_ns = 0
        self.writer = None
        self._steps_written = 0
        self.state_problem = ''             # why the state file was not used ('' if it was, or is off)
        if self.state_file:
            self._restore()
            self.writer = StateWriter(self.state_file)
            self.create_timer(state_period, self._persist, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'size estimator at {params.rate} Hz, initial alpha {est.vehicle.alpha} rad'
                               + (' (restored)' if self.state_restored else ''))

    # ---------------------------------------------------------------- state file
    @property
    def state_restored(self) -> bool:
        """True when the estimate continues from the state file."""
        return not math.isnan(self.restored_alpha)

    def _restore(self) -> None:
        log = self.get_logger()
        try:
            st = load_state(self.state_file, self.get_name(), self.vehicle_id)
        except FileNotFoundError:
            log.info(f'state file {self.state_file}: not there yet: starting from the initial guess')
            return
        except StateFileError as exc:
            self.state_problem = str(exc)
            log.warning(f'{exc}: file ignored, starting from the initial guess')
            return
        self.est.restore(st.alpha_hat, st.alpha_hat_filtered, st.traverses)
        self.restored_alpha = st.alpha_hat
        self.last_t_ns = st.stamp_ns
        log.info(f'state file {self.state_file}: restored alpha_hat {st.alpha_hat:.6f} rad (filtered '
                 f'{st.alpha_hat_filtered:.6f}), {st.traverses} traverses, written {st.wall_time_utc}')

    def _persist(self) -> None:
        """Hand the estimate to the state file's writer thread (nothing new since the last time: nothing)."""
        est = self.est
        w = self.writer
        if w.last_error:
            self.get_logger().warning(w.last_error, throttle_duration_sec=10.0)
        if self.steps == self._steps_written:
            return
        w.submit(EstimatorState(node=self.get_name(), vehicle=self.vehicle_id, alpha_hat=est.alpha_hat,
                                alpha_hat_filtered=est.alpha_filtered, traverses=est.traverses,
                                stamp_ns=self.last_t_ns, last_est_side=est.last_est_side, P=est.P.tolist()))
        self._steps_written = self.steps

    def close(self) -> None:
        """Called on shutdown: persist the estimate (if a state file is set), then the timing log."""
        if self.writer is not None:
            self._persist()
            if not self.writer.close(timeout=2.0):
                self.get_logger().warning(f'state file {self.state_file}: the last write did not finish')
            elif self.writer.last_error:
                self.get_logger().warning(self.writer.last_error)
        super().close()

    def _on_pairs(self, pairs) -> None:
        est = self.est
        for t_ns in size_steps(est, self.seconds, pairs):
            self.steps += 1
            self.last_t_ns = t_ns
            out = self.pub.new()
            out.alpha_hat, out.alpha_hat_filtered = est.alpha_hat, est.alpha_filtered
            out.theta_o_pos, out.theta_o_neg = est.theta_o_pos, est.theta_o_neg
            out.mode, out.traverses, out.seq = est.mode_index, est.traverses, self.seq
            set_header(out, t_ns, 'wheel')
            self.pub.publish(out)
            self.seq = (self.seq + 1) & 0xFFFFFFFF
            self.timing.record('size', t_ns, time.time_ns())

    def _diag_values(self) -> dict:
        values = {'alpha_hat': self.est.alpha_hat, 'alpha_hat_filtered': self.est.alpha_filtered,
                  'mode': self.est.mode, 'traverses': self.est.traverses, 'state_restored': self.state_restored}
        if self.state_file:
            w = self.writer
            values.update({'state_file': self.state_file, 'state_file_problem': self.state_problem or 'none',
                           'restored_alpha_hat': self.restored_alpha, 'state_writes': w.writes,
                           'state_write_errors': w.errors, 'state_write_ms': w.last_ms,
                           'state_write_ms_max': w.max_ms})
        return values


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = SizeEstimatorNode


def main(args=None):
    """Console script ``size_estimator``."""
    raise SystemExit(run_node(SizeEstimatorNode, args))


if __name__ == '__main__':
    main()
