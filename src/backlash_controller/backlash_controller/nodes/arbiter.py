"""``arbiter`` node: driver pedal -> backlash controller -> torque request.

Subscribes

- ``driver/pedal`` (backlash_msgs/DriverDemand): the pedal (or, with
  ``pedal_input: acceleration``, the acceleration request);
- ``powertrain/engine/torque`` (backlash_msgs/EngineTorque): the ECS sample,
  whose counter ticks the control period (lockstep with the plant);
- with ``inputs: estimated`` (default) ``estimation/powertrain/state`` and
  ``estimation/backlash/size``; with ``inputs: truth`` ``sim/truth`` (the
  plant's truth, as in Paper I);

and publishes ``powertrain/torque_request`` (backlash_msgs/TorqueRequest,
answering the ECS counter), ``control/status`` (backlash_msgs/ControllerStatus)
and ``/diagnostics``.

Per ECS tick k at stamp t_k the node waits (at most ``input_timeout`` wall
seconds) until the pedal stamped t_k and an input no older than
``max_input_lag`` have arrived (inputs only once the first one has come:
the estimators start after the first request), then runs the ROS-free
:class:`~backlash_controller.arbiter.Arbiter` once: pedal map, tip-in/out
detection, law and mode choice with hysteresis, bumpless transfer, limits,
and the fallback to ``industrial`` in the same period when the inputs are
stale or invalid. Bad input (non-finite pedal, a pedal outside [0, 1],
non-finite estimates, stamps going backwards) is dropped or clamped and
counted on ``/diagnostics``. The torque request always lies in
[u_min, T_m_max].

Parameters: ``controller``, ``rate`` (must match the ECS period; 100 Hz
default, 1 kHz with a 1 ms ECS period), the other
:class:`~backlash_controller.arbiter.ArbiterParams`, ``params_file`` (tuned
law parameters; default the shipped ``config/controllers``) and
``vehicle_file``.
"""
from __future__ import annotations

import math
import time
from collections import deque

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import (BacklashSize, ControllerStatus, DriverDemand, EngineTorque,  # noqa: E402
                               PlantTruth, PowertrainState, TorqueRequest)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.ros import (COMMAND_QOS, DIAG_QOS, SENSOR_QOS, declare, diag_array,  # noqa: E402
                                         diag_status, ns_to_time, run_node, time_to_ns)
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..arbiter import Arbiter, ArbiterParams  # noqa: E402
from ..config import load_law_params  # noqa: E402
from ..signals import ControlInput, from_estimate  # noqa: E402


class ArbiterNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('arbiter')
        d = lambda *a, **k: declare(self, *a, **k)  # noqa: E731
        spec = ArbiterParams.SPEC
        defaults = ArbiterParams()
        values = {}
        for key in ('controller', 'rate', 'a_released', 'a_full', 'tip_hysteresis', 'mode_hysteresis',
                    'min_dwell', 'stale_after', 'recover_time', 'min_traverses', 'max_gap_time',
                    'max_gap_attempts', 'switch_rate', 'bumpless_time'):
            s = spec[key]
            values[key] = d(key, getattr(defaults, key), s.description, s.check, f'must be {s.must}')
        self.inputs = d('inputs', 'estimated', "'estimated' (state and size estimators) or 'truth' "
                        '(sim/truth)', lambda v: v in ('estimated', 'truth'), "must be 'estimated' or 'truth'")
        self.pedal_input = d('pedal_input', 'pedal', "'pedal' (DriverDemand.pedal) or 'acceleration' "
                             '(DriverDemand.acceleration_request)', lambda v: v in ('pedal', 'acceleration'),
                             "must be 'pedal' or 'acceleration'")
        vehicle_file = d('vehicle_file', '', "the controllers' vehicle file; empty: reference car")
        params_file = d('params_file', '', 'tuned law parameters (file or folder); empty: shipped')
        self.max_lag = d('max_input_lag', 0.002, 'inputs this much older than the tick are waited for (s)',
                         lambda v: v >= 0, 'must be >= 0')
        self.input_timeout = d('input_timeout', 1.0, 'wall s to wait for the inputs of a tick',
                               lambda v: v > 0, 'must be > 0')
        self.vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        law_params = load_law_params(params_file or None)
        self.params = ArbiterParams.from_mapping(values)
        self.arbiter = Arbiter(self.vehicle, self.params, law_params)
        self.counters = {'ticks': 0, 'pedal_msgs': 0, 'state_msgs': 0, 'bad_state': 0, 'stamp_backwards': 0,
                         'input_timeouts': 0, 'rate_mismatch': 0}
        self.pedal_stamp = -1
        self.input = None          # newest ControlInput
        self.input_stamp = -1
        self.size_alpha = math.nan
        self.size_traverses = -1
        self.ticks = deque()       # pending (counter, stamp_ns, wall)
        self.last_tick_ns = None
        self.last_out = None
        self.create_subscription(DriverDemand, 'driver/pedal', self._on_pedal, COMMAND_QOS)
        self.create_subscription(EngineTorque, 'powertrain/engine/torque', self._on_tick, SENSOR_QOS)
        if self.inputs == 'estimated':
            self.create_subscription(PowertrainState, 'estimation/powertrain/state', self._on_state, SENSOR_QOS)
            self.create_subscription(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
        else:
            self.create_subscription(PlantTruth, 'sim/truth', self._on_truth, SENSOR_QOS)
        self.pub = self.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
        self.pub_status = self.create_publisher(ControllerStatus, 'control/status', COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.001, self._serve, clock=steady)
        self.create_timer(1.0, self._diag, clock=steady)
        self.get_logger().info(f'arbiter: controller {self.params.controller} at {self.params.rate} Hz, '
                               f'inputs {self.inputs}, laws tuned from '
                               f'{params_file or "config/controllers"}')

    # ---------------------------------------------------------------- inputs
    def _on_pedal(self, msg: DriverDemand) -> None:
        self.counters['pedal_msgs'] += 1
        stamp = time_to_ns(msg.header.stamp)
        if stamp < self.pedal_stamp:
            self.counters['stamp_backwards'] += 1
            return
        self.pedal_stamp = stamp
        if self.pedal_input == 'pedal':
            self.arbiter.set_pedal(msg.pedal)
        else:
            self.arbiter.set_accel_request(msg.acceleration_request)

    def _on_size(self, msg: BacklashSize) -> None:
        if math.isfinite(msg.alpha_hat_filtered) and msg.alpha_hat_filtered > 0:
            self.size_alpha = msg.alpha_hat_filtered
        self.size_traverses = int(msg.traverses)

    def _on_state(self, msg: PowertrainState) -> None:
        self.counters['state_msgs'] += 1
        stamp = time_to_ns(msg.header.stamp)
        if stamp < self.input_stamp:
            self.counters['stamp_backwards'] += 1
            return
        alpha = msg.alpha if math.isfinite(msg.alpha) and msg.alpha > 0 else self.size_alpha
        inp = from_estimate(stamp * 1e-9, list(msg.x), msg.mode == PowertrainState.MODE_CONTACT, alpha,
                            self.vehicle, traverses=self.size_traverses)
        if not inp.valid:
            self.counters['bad_state'] += 1   # kept: the arbiter sees it invalid and falls back
        self.input, self.input_stamp = inp, stamp

    def _on_truth(self, msg: PlantTruth) -> None:
        if not len(msg.t):
            return
        k = len(msg.t) - 1
        stamp = int(round(msg.t[k] * 1e9))
        if stamp < self.input_stamp:
            self.counters['stamp_backwards'] += 1
            return
        self.counters['state_msgs'] += 1
        self.input = ControlInput(
            t=msg.t[k], theta_m=msg.theta_m[k], omega_m=msg.omega_m[k], theta_l=msg.theta_l[k],
            omega_l=msg.omega_l[k], accel=msg.accel[k], t_m=msg.t_m[k], t_l=msg.t_l[k],
            theta_d=msg.theta_d[k], alpha=msg.alpha, source='truth',
            valid=all(math.isfinite(v) for v in (msg.theta_m[k], msg.omega_m[k], msg.theta_l[k],
                                                 msg.omega_l[k], msg.accel[k], msg.t_m[k], msg.theta_d[k])))
        self.input_stamp = stamp

    def _on_tick(self, msg: EngineTorque) -> None:
        stamp = time_to_ns(msg.header.stamp)
        if self.last_tick_ns is not None:
            if stamp <= self.last_tick_ns:
                self.counters['stamp_backwards'] += 1
                return
            if abs((stamp - self.last_tick_ns) * 1e-9 * self.params.rate - 1.0) > 0.01:
                self.counters['rate_mismatch'] += 1
        self.last_tick_ns = stamp
        self.ticks.append((msg.counter, stamp, time.monotonic()))
        self._serve()

    # ---------------------------------------------------------------- control
    def _ready(self, stamp: int, since: float) -> bool:
        pedal_ok = self.pedal_stamp >= stamp or self.count_publishers('driver/pedal') == 0
        lag_ns = int(self.max_lag * 1e9)
        # before the first input nothing is waited for (the estimators start only
        # after the first request): the arbiter runs the fallback meanwhile
        input_ok = self.input_stamp < 0 or self.input_stamp >= stamp - lag_ns
        if pedal_ok and input_ok:
            return True
        if time.monotonic() - since > self.input_timeout:
            self.counters['input_timeouts'] += 1
            return True
        return False

    def _serve(self) -> None:
        while self.ticks:
            counter, stamp, since = self.ticks[0]
            if not self._ready(stamp, since):
                return
            self.ticks.popleft()
            self._control(counter, stamp)

    def _control(self, counter: int, stamp: int) -> None:
        self.counters['ticks'] += 1
        out = self.arbiter.step(stamp * 1e-9, self.input)
        self.last_out = out
        req = TorqueRequest(torque=float(out.u), counter=counter)
        req.header.stamp = ns_to_time(stamp)
        self.pub.publish(req)
        st = ControllerStatus(controller=out.controller, mode=str(out.mode), a_ref=float(out.a_ref),
                              torque_request=float(out.u), torque_unlimited=float(out.u_unlimited)
                              if math.isfinite(out.u_unlimited) else math.nan,
                              fallback=bool(out.fallback), decision=out.decision)
        st.header.stamp = ns_to_time(stamp)
        self.pub_status.publish(st)
        if out.decision:
            self.get_logger().info(f't={stamp * 1e-9:.3f} s: {out.decision}')

    def _diag(self) -> None:
        values = dict(self.counters)
        values.update({f'arbiter_{k}': v for k, v in self.arbiter.counters.items()})
        out = self.last_out
        if out is not None:
            values.update({'controller': out.controller, 'mode': out.mode, 'fallback': out.fallback,
                           'torque_request': out.u, 'a_ref': out.a_ref})
        bad = (self.arbiter.counters['pedal_rejected'] or self.counters['bad_state']
               or self.counters['stamp_backwards'] or self.counters['input_timeouts'])
        fallback = out is not None and out.fallback
        level = 1 if (bad or fallback) else 0
        msg = ('fallback to industrial: inputs stale or invalid' if fallback else
               'inputs dropped or repaired (see values)' if bad else 'ok')
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))


def main(args=None):
    """Console script ``arbiter``."""
    raise SystemExit(run_node(ArbiterNode, args))


if __name__ == '__main__':
    main()
