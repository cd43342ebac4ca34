"""``arbiter`` node: driver pedal -> backlash controller -> torque request.

Subscribes

- ``driver/pedal`` (backlash_msgs/DriverDemand): the pedal (or, with
  ``pedal_input: acceleration``, the acceleration request);
- ``powertrain/engine/torque`` (backlash_msgs/EngineTorque): the ECS sample,
  whose counter ticks the control period;
- with ``inputs: estimated`` (default) ``estimation/powertrain/state``
  (backlash_msgs/PowertrainStates, the newest sample is used) and
  ``estimation/backlash/size``; with ``inputs: truth`` ``sim/truth`` (the
  plant's truth, as in Paper I);

and publishes ``powertrain/torque_request`` (backlash_msgs/TorqueRequest,
answering the ECS counter), ``control/status`` (backlash_msgs/ControllerStatus)
and ``/diagnostics``.

Timing. Per ECS tick k at stamp t_k the node runs the ROS-free
:class:`~backlash_controller.arbiter.Arbiter` as soon as every input is
fresh -- the pedal stamped t_k, a state estimate no older than
``max_input_lag``, a size estimate no older than ``size_timeout`` -- (on
their arrival events, no polling), and at the latest ``input_timeout`` wall seconds
after the tick came: then with what it has. In lockstep ``input_timeout``
is long (1 s: the run is reproducible, nothing is missed); in real time it
is a deadline of half a period, so one stalled estimator never delays the
request by more than that.

Inputs that stop. A state estimate older than ``stale_after`` or a size
estimate older than ``size_timeout`` at the tick (stamps, not wall time)
is *gone*: the arbiter falls back to ``industrial`` in that period, stays
there until the input is back for ``recover_time``, and ``/diagnostics``
names the input and its age. A pedal older than ``pedal_timeout`` is
taken as released (the driver's request cannot be held stuck), counted and
named.

Bad input: stamps going backwards or further than ``stamp_tolerance`` ahead
of the node's clock (a single far-future pedal must not make every later
one look old), non-finite values, lost messages (``seq``) -- dropped or
counted on ``/diagnostics``; a pedal outside [0, 1] is clamped. The torque
request always lies in [u_min, T_m_max].

A law that says what ran in each period (the MPC laws: ``phase1`` and
``phase2`` when a plan was solved, ``lq``, ``backup`` or ``timeout`` when
their ``lq`` back-up ran) has its periods counted on ``/diagnostics`` as
``periods_<law>_<status>``.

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
                               PlantTruth, PowertrainStates, TorqueRequest)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.inputs import SeqCounter, StampGate  # noqa: E402
from backlash_common.match_gate import MatchGate  # noqa: E402
from backlash_common.ros_wire import WireIO  # noqa: E402
from backlash_common.wire import set_header  # noqa: E402
from backlash_common.ros import (GC_WATCH, COMMAND_QOS, DIAG_QOS, NON_NEGATIVE, POSITIVE, SENSOR_QOS,  # noqa: E402
                                 declare, diag_array, diag_status, run_node, stamp_reference_ns,
                                 time_to_ns)
from backlash_common.timing import Budget, TimingLog  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..arbiter import Arbiter, ArbiterParams  # noqa: E402
from ..config import load_law_params  # noqa: E402
from ..laws import CONTROLLERS  # noqa: E402
from ..signals import ControlInput, from_estimate  # noqa: E402

_PARAMS = ('controller', 'rate', 'a_released', 'a_full', 'tip_hysteresis', 'mode_hysteresis', 'min_dwell',
           'stale_after', 'recover_time', 'min_traverses', 'max_gap_time', 'max_gap_attempts',
           'switch_rate', 'bumpless_time', 'alpha_band')


class ArbiterNode(Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__('arbiter', **node_kwargs)
        d = lambda *a, **k: declare(self, *a, **k)  # noqa: E731
        spec = ArbiterParams.SPEC
        defaults = ArbiterParams()
        values = {}
        for key in _PARAMS:
            s = spec[key]
            # the law, its rate and the tuning build the arbiter at start: read-only
            values[key] = d(key, getattr(defaults, key), s.description, s.check, f'must be {s.must}',
                            lo=s.lo, hi=s.hi, read_only=True)
        self.inputs = d('inputs', 'estimated', "'estimated' (state and size estimators) or 'truth' "
                        '(sim/truth)', lambda v: v in ('estimated', 'truth'), "must be 'estimated' or 'truth'",
                        read_only=True)
        self.pedal_input = d('pedal_input', 'pedal', "'pedal' (DriverDemand.pedal) or 'acceleration' "
                             '(DriverDemand.acceleration_request)', lambda v: v in ('pedal', 'acceleration'),
                             "must be 'pedal' or 'acceleration'", read_only=True)
        vehicle_file = d('vehicle_file', '', "the controllers' vehicle file; empty: reference car", read_only=True)
        params_file = d('params_file', '', 'tuned law parameters (file or folder); empty: shipped', read_only=True)
        self.max_lag = d('max_input_lag', 0.002, 'inputs this much older than the tick are waited for (s)',
                         *NON_NEGATIVE, lo=0.0, hi=1.0)
        self.input_timeout = d('input_timeout', 1.0, 'wall s after a tick arrived at which it runs with '
                               'the inputs it has (real time: a deadline of half a period)', *POSITIVE,
                               lo=0.0, hi=3600.0, read_only=True)
        self.size_timeout = d('size_timeout', 0.015, 'a size estimate older than this at the tick is gone '
                              '(s): the fallback runs', *POSITIVE, lo=0.0, hi=10.0)
        self.pedal_timeout = d('pedal_timeout', 0.1, 'a pedal older than this at the tick is taken as '
                               'released (s)', *POSITIVE, lo=0.0, hi=60.0)
        tolerance = d('stamp_tolerance', 0.5, "how far (s) an input stamp may lie ahead of the node's "
                      'clock before it is rejected', *NON_NEGATIVE, lo=0.0, hi=3600.0, read_only=True)
        wait_n = d('wait_subscribers', 0, 'lockstep start: subscribe sim/arbiter_ready once the torque request '
                   'has this many matched subscriptions (0: no gate, as in a car)', *NON_NEGATIVE, lo=0, hi=100,
                   read_only=True)
        timing_dir = d('timing_log', '', 'folder for arbiter_timing.npz (tick arrival and request '
                       'publish wall times); empty: none', read_only=True)
        self.vehicle = load_vehicle(vehicle_file or reference_vehicle_path())
        law_params = load_law_params(params_file or None)
        self.params = ArbiterParams.from_mapping(values)
        self.arbiter = Arbiter(self.vehicle, self.params, law_params)
        self.counters = {'ticks': 0, 'pedal_msgs': 0, 'state_msgs': 0, 'bad_state': 0, 'bad_size': 0,
                         'input_timeouts': 0, 'rate_mismatch': 0, 'pedal_timeouts': 0}
        self.gates = {k: StampGate(k, tolerance) for k in ('pedal', 'state', 'size', 'tick')}
        self.seqs = {k: SeqCounter(f'{k}_msgs') for k in ('pedal', 'state', 'size')}
        self.timing = TimingLog(timing_dir, 'arbiter')
        # ms per control period (10 ms): the configured law's (2 ms, an online MPC's 5 ms)
        self.budget = Budget('control_step', CONTROLLERS[self.params.controller][0].step_budget_ms)
        self.input = None          # newest ControlInput
        self.input_stamp = -1
        self.size_alpha = math.nan
        self.size_traverses = -1
        self.size_stamp = -1
        self.pedal_stamp = -1
        self.gone: list = []       # inputs missing at the last tick
        self.ticks = deque()       # pending (counter, stamp_ns, wall arrival)
        self.last_tick_ns = None
        self.last_out = None
        self.has_pedal = False     # a driver/pedal publisher exists (refreshed once a second, set by a pedal)
        self._pedal_query = 0.0    # monotonic s of the last graph query while no pedal publisher is known
        wire = self.wire = WireIO(self)     # the 100 Hz inputs and outputs as CDR bytes
        wire.subscribe(DriverDemand, 'driver/pedal', self._on_pedal, COMMAND_QOS)
        wire.subscribe(EngineTorque, 'powertrain/engine/torque', self._on_tick, SENSOR_QOS)
        if self.inputs == 'estimated':
            wire.subscribe(PowertrainStates, 'estimation/powertrain/state', self._on_state, SENSOR_QOS)
            wire.subscribe(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
        else:
            self.create_subscription(PlantTruth, 'sim/truth', self._on_truth, SENSOR_QOS)
        self.pub = wire.publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
        self.pub_status = wire.publisher(ControllerStatus, 'control/status', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        # lockstep: the requests reach the plant and both estimators from the first tick
        self.gate_out = MatchGate(self, [(self.pub, wait_n)], 'sim/arbiter_ready')
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.deadline = self.create_timer(self.input_timeout, self._on_deadline, clock=steady,
                                          autostart=False)
        self.create_timer(1.0, self._diag, clock=steady)
        self._refresh_publishers()
        self.get_logger().info(f'arbiter: controller {self.params.controller} at {self.params.rate} Hz, '
                               f'inputs {self.inputs}, deadline {self.input_timeout * 1e3:g} ms, laws tuned '
                               f'from {params_file or "config/controllers"}')

    # ---------------------------------------------------------------- inputs
    def _on_pedal(self, msg: DriverDemand) -> None:
        self.counters['pedal_msgs'] += 1
        self.has_pedal = True      # (not only at the next refresh: from now on the ticks wait for the pedal)
        stamp = time_to_ns(msg.header.stamp)
        if not self.gates['pedal'].accept(stamp, stamp_reference_ns(self)):
            return
        self.seqs['pedal'].push(msg.seq)
        ok = (self.arbiter.set_pedal(msg.pedal) if self.pedal_input == 'pedal'
              else self.arbiter.set_accel_request(msg.acceleration_request))
        if ok:
            self.pedal_stamp = stamp
        self._serve()

    def _on_size(self, msg: BacklashSize) -> None:
        stamp = time_to_ns(msg.header.stamp)
        if not self.gates['size'].accept(stamp, stamp_reference_ns(self)):
            return
        self.seqs['size'].push(msg.seq)
        if not (math.isfinite(msg.alpha_hat_filtered) and 0 < msg.alpha_hat_filtered < 0.5):
            self.counters['bad_size'] += 1
            return
        self.size_alpha = msg.alpha_hat_filtered
        self.size_traverses = int(msg.traverses)
        self.size_stamp = stamp
        if self.ticks:
            self._serve()

    def _on_state(self, msg: PowertrainStates) -> None:
        self.counters['state_msgs'] += 1
        n = len(msg.stamps_ns)
        if n == 0 or len(msg.x) != 7 * n or len(msg.mode) != n or len(msg.alpha) != n:
            self.counters['bad_state'] += 1
            return
        stamp = int(msg.stamps_ns[-1])
        if not self.gates['state'].accept(stamp, stamp_reference_ns(self)):
            return
        self.seqs['state'].push(msg.seq)
        a = msg.alpha[-1]
        alpha = a if math.isfinite(a) and a > 0 else self.size_alpha
        inp = from_estimate(stamp * 1e-9, msg.x[7 * n - 7:], msg.mode[-1] == PowertrainStates.MODE_CONTACT,
                            alpha, self.vehicle, traverses=self.size_traverses)
        if not inp.valid:
            self.counters['bad_state'] += 1   # kept: the arbiter sees it invalid and falls back
        self.input, self.input_stamp = inp, stamp
        self._serve()

    def _on_truth(self, msg: PlantTruth) -> None:
        if not len(msg.t):
            return
        k = len(msg.t) - 1
        stamp = int(msg.epoch_ns) + int(round(msg.t[k] * 1e9))
        if not self.gates['state'].accept(stamp, stamp_reference_ns(self)):
            return
        self.counters['state_msgs'] += 1
        vals = (msg.theta_m[k], msg.omega_m[k], msg.theta_l[k], msg.omega_l[k], msg.accel[k], msg.t_m[k],
                msg.theta_d[k])
        self.input = ControlInput(
            t=stamp * 1e-9, theta_m=msg.theta_m[k], omega_m=msg.omega_m[k], theta_l=msg.theta_l[k],
            omega_l=msg.omega_l[k], accel=msg.accel[k], t_m=msg.t_m[k], t_l=msg.t_l[k],
            theta_d=msg.theta_d[k], alpha=msg.alpha, source='truth', valid=all(math.isfinite(v) for v in vals))
        self.input_stamp = stamp
        self._serve()

    def _on_tick(self, msg: EngineTorque) -> None:
        stamp = time_to_ns(msg.header.stamp)
        if not self.gates['tick'].accept(stamp, stamp_reference_ns(self)):
            return
        if self.last_tick_ns is not None and abs(
                (stamp - self.last_tick_ns) * 1e-9 * self.params.rate - 1.0) > 0.01:
            self.counters['rate_mismatch'] += 1
        self.last_tick_ns = stamp
        now = time.monotonic()
        if not self.has_pedal and now - self._pedal_query > 0.05:
            # no pedal publisher known yet: ask the graph now and then (at most 20 times a second), not
            # only once a second, so that a lockstep run waits for the driver's pedal from its start
            self._pedal_query = now
            self._refresh_publishers()
        self.ticks.append((msg.counter, stamp, now))
        self._serve()

    # ---------------------------------------------------------------- control
    def _ready(self, stamp: int) -> bool:
        """Every input fresh for the tick at ``stamp`` (those never seen are not waited for)."""
        pedal_ok = self.pedal_stamp >= stamp or not self.has_pedal
        # before the first input nothing is waited for (the estimators start only
        # after the first request): the arbiter runs the fallback meanwhile
        input_ok = self.input_stamp < 0 or self.input_stamp >= stamp - int(self.max_lag * 1e9)
        size_ok = self.size_stamp < 0 or self.size_stamp >= stamp - int(self.size_timeout * 1e9)
        return pedal_ok and input_ok and size_ok

    def _serve(self, deadline: bool = False) -> None:
        while self.ticks:
            counter, stamp, since = self.ticks[0]
            if not self._ready(stamp):
                if time.monotonic() - since < self.input_timeout - 1e-4:
                    if deadline or self.deadline.is_canceled():
                        self.deadline.reset()    # wake up at the deadline of this tick at the latest
                    return
                self.counters['input_timeouts'] += 1
            self.ticks.popleft()
            self._control(counter, stamp, since)
        self.deadline.cancel()

    def _on_deadline(self) -> None:
        self._serve(deadline=True)

    def _gone(self, stamp: int) -> list:
        """Inputs that have stopped, with their age at the tick."""
        gone = []
        if self.inputs == 'estimated':
            if self.input_stamp >= 0 and stamp - self.input_stamp > self.params.stale_after * 1e9:
                gone.append(f'estimation/powertrain/state ({(stamp - self.input_stamp) * 1e-6:.0f} ms old)')
            if self.size_stamp >= 0 and stamp - self.size_stamp > self.size_timeout * 1e9:
                gone.append(f'estimation/backlash/size ({(stamp - self.size_stamp) * 1e-6:.0f} ms old)')
        return gone

    def _control(self, counter: int, stamp: int, arrival: float) -> None:
        with self.budget:
            self._step(counter, stamp, arrival)

    def _step(self, counter: int, stamp: int, arrival: float) -> None:
        self.counters['ticks'] += 1
        if self.pedal_stamp >= 0 and stamp - self.pedal_stamp > self.pedal_timeout * 1e9:
            if self.arbiter.pedal != 0.0:
                self.counters['pedal_timeouts'] += 1
                self.get_logger().warn(f'driver/pedal: nothing for {(stamp - self.pedal_stamp) * 1e-9:.2f} s: '
                                       'pedal released assumed', throttle_duration_sec=5.0)
            self.arbiter.set_pedal(0.0)
        self.gone = self._gone(stamp)
        out = self.arbiter.step(stamp * 1e-9, self.input, self.gone)
        self.last_out = out
        req = self.pub.new()
        req.torque, req.counter = float(out.u), counter
        set_header(req, stamp, '')
        self.pub.publish(req)
        # tick stamp, request publish (system clock) and the time the tick waited in this node
        self.timing.record('tick', counter, stamp, time.time_ns(), int((time.monotonic() - arrival) * 1e9))
        st = self.pub_status.new()
        st.controller, st.mode = out.controller, str(out.mode)
        st.a_ref, st.torque_request = float(out.a_ref), float(out.u)
        st.torque_unlimited = float(out.u_unlimited) if math.isfinite(out.u_unlimited) else math.nan
        st.fallback, st.decision = bool(out.fallback), out.decision
        set_header(st, stamp, '')
        self.pub_status.publish(st)
        if out.decision:
            self.get_logger().info(f't={stamp * 1e-9:.3f} s: {out.decision}')

    def _refresh_publishers(self) -> None:
        # the graph query stays off the per-tick path
        self.has_pedal = self.count_publishers('driver/pedal') > 0

    def _diag(self) -> None:
        self._refresh_publishers()
        values = dict(self.counters)
        values.update(GC_WATCH.values())
        values.update(self.budget.values())
        for g in self.gates.values():
            values.update(g.counters)
        for s in self.seqs.values():
            values.update(s.counters)
        values.update({f'arbiter_{k}': v for k, v in self.arbiter.counters.items()})
        values.update({f'periods_{k}': v for k, v in self.arbiter.law_period_counts().items()})
        values.update(self.wire.values())
        out = self.last_out
        tick = self.last_tick_ns
        if tick is not None:
            for key, st in (('state', self.input_stamp), ('size', self.size_stamp), ('pedal', self.pedal_stamp)):
                values[f'{key}_age_ms'] = (tick - st) * 1e-6 if st >= 0 else math.nan
        values['inputs_gone'] = '; '.join(self.gone) if self.gone else 'none'
        if out is not None:
            values.update({'controller': out.controller, 'mode': out.mode, 'fallback': out.fallback,
                           'torque_request': out.u, 'a_ref': out.a_ref})
        rejected = sum(g.rejected for g in self.gates.values())
        bad = [k for k, n in (('pedal rejected', self.arbiter.counters['pedal_rejected']),
                              ('bad state estimates', self.counters['bad_state']),
                              ('stamps rejected', rejected),
                              ('input deadlines missed', self.counters['input_timeouts']),
                              ('pedal timeouts', self.counters['pedal_timeouts'])) if n] + self.wire.problems()
        fallback = out is not None and out.fallback
        level = 1 if (bad or fallback) else 0
        if self.gone:
            msg = 'fallback to industrial: input gone: ' + '; '.join(self.gone)
        elif fallback:
            msg = 'fallback to industrial: inputs stale, invalid or alpha not learnt yet'
        else:
            msg = 'inputs dropped or repaired: ' + ', '.join(bad) if bad else 'ok'
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))

    def close(self) -> None:
        """Called on shutdown: write the timing log (if asked for)."""
        self.timing.save()


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = ArbiterNode


def main(args=None):
    """Console script ``arbiter``."""
    raise SystemExit(run_node(ArbiterNode, args))


if __name__ == '__main__':
    main()
