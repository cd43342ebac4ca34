"""``pulse_prefilter`` node: event-based Kalman prefilter of one tooth wheel.

Parameter ``sensor`` (engine | wheel) picks the wheel: subscribes
``powertrain/<sensor>/pulses`` (backlash_msgs/PulseEvents), decodes the
edges (60-2 gap, lost and spurious edges, :mod:`backlash_estimator.pulses`),
or takes the sender's tooth index of each edge (``edge_teeth``: the CAN
bridge, which stamps one edge per 1 ms frame and counts the rest),
optionally corrects each edge for the learnt flank error of its tooth
(``prefilter.<sensor>.learn_pattern``, :mod:`backlash_estimator.tooth_pattern`),
runs the event-based prefilter of Paper IV section 3.2 at every edge and
publishes, per pulse batch, its estimate at every instant of a fixed
``output_period`` grid (1 ms) up to the batch stamp on
``estimation/<sensor>/angle`` (backlash_msgs/AngleEstimates, one message
per batch; :class:`~backlash_estimator.channel.SensorChannel`, fed by the
ROS-free :class:`~backlash_estimator.pulse_input.PulseInput`). The grid is
absolute, so two sensors whose ECUs stamp their batches with an offset and
jitter still give samples at the same instants.

Bad input: stamps going backwards or further than ``stamp_tolerance`` ahead
of the node's clock, non-finite or duplicate edge stamps, a cumulative edge
count that does not match the edges received (edges lost on the way), lost
messages (``seq``), a tooth geometry other than the vehicle file's --
dropped or counted, and reported on ``/diagnostics``. When no pulse batch
arrives for ``stale_after`` wall seconds (cable cut, node upstream stopped)
the node keeps publishing bounded predictions flagged ``stale`` (the
prefilter never extrapolates the acceleration then). Sensors are
direction-blind: reversing shows as forward motion. Reversing needs a
standstill, so every standstill (no edge for the prefilter's stale time
while batches keep coming) is counted and flagged on ``/diagnostics``
(``standstills``, ``direction_unknown``: WARN for 10 s after the wheel
turns again): the direction after it is assumed forward.

In lockstep (``use_sim_time``) there are no stale predictions: the plant sets
the pace, a pause of the wall clock is a slow machine, not a dead sensor, and a
prediction stamped on a ``/clock`` that runs ahead of the batches still queued
would move the output grid past them (seen in CI, 2026-12-23: a lockstep drive's
live estimates then left the bag's replay). ``wait_subscribers`` > 0 (the
lockstep graphs): subscribe ``sim/prefilter_ready`` once the angle output has
that many matched subscriptions, for the plant's ``wait_topics``
(:class:`backlash_common.match_gate.MatchGate`).
"""
from __future__ import annotations

import time

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import AngleEstimates, PulseEvents  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.match_gate import MatchGate  # noqa: E402
from backlash_common.ros_wire import WireIO  # noqa: E402
from backlash_common.wire import set_header  # noqa: E402
from backlash_common.timing import Budget  # noqa: E402
from backlash_common.ros import (GC_WATCH, DIAG_QOS, NON_NEGATIVE, POSITIVE, SENSOR_QOS, declare,  # noqa: E402
                                 diag_array, diag_status, now_ns, run_node, stamp_reference_ns,
                                 time_to_ns)
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..prefilter import DEFAULTS  # noqa: E402
from ..pulse_input import PulseInput, make_channel  # noqa: E402



class PulsePrefilterNode(Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__('pulse_prefilter', **node_kwargs)
        self.sensor = declare(self, 'sensor', 'engine', "tooth wheel: 'engine' (60-2) or 'wheel' (ABS)",
                              lambda v: v in ('engine', 'wheel'), "must be 'engine' or 'wheel'", read_only=True)
        vehicle_file = declare(self, 'vehicle_file', '', 'vehicle file (tooth counts, timer); '
                               'empty: reference car', read_only=True)
        s = self.sensor
        err = declare(self, f'prefilter.{s}.tooth_error_std', 0.0,
                      'std of the per-tooth flank position error (rad)', *NON_NEGATIVE,
                      lo=0.0, hi=0.1, read_only=True)
        q = declare(self, f'prefilter.{s}.q_jerk', float(DEFAULTS[s]['q_jerk']),
                    'intensity of the white jerk of the triple integrator (rad^2/s^5)', *POSITIVE,
                    lo=0.0, hi=1e12, read_only=True)
        learn = declare(self, f'prefilter.{s}.learn_pattern', False,
                        'learn the per-tooth flank errors online and correct the edge angles '
                        '(backlash_estimator.tooth_pattern)', read_only=True)
        memory = declare(self, f'prefilter.{s}.pattern_memory', 30,
                         'revolutions the learnt tooth pattern remembers (-)', lambda v: v >= 1,
                         'must be >= 1', lo=1, hi=100000, read_only=True)
        min_edges = declare(self, 'min_edges', 5, 'edges before the first estimate is published '
                            '(the filter converges on the first edges)', lambda v: v >= 1, 'must be >= 1',
                            lo=1, hi=100000, read_only=True)
        period = declare(self, 'output_period', 0.001, 'spacing of the output grid (s): the state '
                         "estimator's step", lambda v: 1e-5 <= v <= 0.1, 'within [1e-5, 0.1] s',
                         lo=1e-5, hi=0.1, read_only=True)
        max_lost = declare(self, 'max_lost_edges', 3, 'consecutive lost edges the decoder bridges from '
                           'the edge timing alone (-); edges lost with a whole message are bridged by the '
                           'cumulative edge count instead', lambda v: 1 <= v <= 1000, 'within [1, 1000]',
                           lo=1, hi=1000, read_only=True)
        self.stale_after = declare(self, 'stale_after', 0.5,
                                   'wall s without pulse batches before stale predictions are published',
                                   *POSITIVE, lo=0.0, hi=3600.0)
        wait_n = declare(self, 'wait_subscribers', 0, 'lockstep start: subscribe sim/prefilter_ready once the '
                         'angle output has this many matched subscriptions (0: no gate, as in a car)',
                         *NON_NEGATIVE, lo=0, hi=100, read_only=True)
        tolerance = declare(self, 'stamp_tolerance', 0.5, 'how far (s) a batch stamp may lie ahead of '
                            "the node's clock before it is rejected", *NON_NEGATIVE,
                            lo=0.0, hi=3600.0, read_only=True)
        v = load_vehicle(vehicle_file or reference_vehicle_path())
        self.channel = make_channel(v, s, {'tooth_error_std': err, 'q_jerk': q, 'learn_pattern': learn,
                                           'pattern_memory': memory}, period, min_edges, max_lost)
        self.teeth, self.missing = self.channel.n_teeth, self.channel.missing
        self.pf = self.channel.pf
        self.input = PulseInput(self.channel, tolerance)
        self.gate, self.seq = self.input.gate, self.input.seq
        self.budget = Budget('batch_callback', 2.0)   # ms per pulse batch (one per 10 ms)
        # the input's counters and the node's own (stale predictions, standstills), one dict for /diagnostics
        self.counters = self.input.counters
        self.counters.update({'stale_published': 0, 'standstills': 0})
        self.out_seq = 0
        self._at_rest = False
        self._moved_again_at = None  # wall time the wheel turned again after a standstill
        self.last_wall = time.monotonic()
        self.wire = WireIO(self)        # the batches in and the estimates out as CDR bytes
        self.sub = self.wire.subscribe(PulseEvents, f'powertrain/{s}/pulses', self._on_pulses, SENSOR_QOS)
        self.pub = self.wire.publisher(AngleEstimates, f'estimation/{s}/angle', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.gate_out = MatchGate(self, [(self.pub, wait_n)], 'sim/prefilter_ready')
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.lockstep = bool(getattr(self.get_clock(), 'ros_time_is_active', False))
        if not self.lockstep:
            self.create_timer(0.1, self._check_stale, clock=steady)
        self.create_timer(1.0, self._diag, clock=steady)
        self.wall0 = time.monotonic()
        self.get_logger().info(f'{s} prefilter: {self.teeth}-{self.missing} wheel, q_jerk={q}, '
                               f'tooth error {err} rad, tooth pattern '
                               f'{"learnt (memory " + str(memory) + " rev)" if learn else "not learnt"}, '
                               f'output every {period * 1e3:g} ms')

    def _on_pulses(self, msg: PulseEvents) -> None:
        with self.budget:
            self._handle_pulses(msg)
        if self.budget.last_ms > 10.0:
            self.get_logger().warn(f'a pulse batch ({len(msg.edge_stamps_ns)} edges) took '
                                   f'{self.budget.last_ms:.1f} ms', throttle_duration_sec=5.0)

    def _handle_pulses(self, msg: PulseEvents) -> None:
        stamp = time_to_ns(msg.header.stamp)
        ok, out = self.input.push(msg.teeth, msg.missing_teeth, stamp, msg.seq, msg.edge_count,
                                  msg.edge_stamps_ns.tolist(),
                                  msg.edge_teeth.tolist() if len(msg.edge_teeth) else None,
                                  stamp_reference_ns(self))
        if not ok:
            return
        self.last_wall = time.monotonic()
        at_rest = self.pf.initialised and self.pf.stale(self.channel.seconds(stamp))
        if at_rest and not self._at_rest:
            self.counters['standstills'] += 1
        elif self._at_rest and not at_rest:
            self._moved_again_at = time.monotonic()
        self._at_rest = at_rest
        if out is not None:
            self._publish(out)

    def _publish(self, out) -> None:
        msg = self.pub.new()
        msg.seq, msg.stamps_ns, msg.theta, msg.omega, msg.accel = (self.out_seq, out.stamps_ns, out.theta, out.omega,
                                                                   out.accel)
        msg.stale, msg.covariance = out.stale, out.covariance.reshape(-1)
        msg.edges_used, msg.time_since_edge = self.pf.counters['edges'], out.time_since_edge
        set_header(msg, int(out.stamps_ns[-1]), self.sensor)
        self.pub.publish(msg)
        self.out_seq = (self.out_seq + 1) & 0xFFFFFFFF

    def _check_stale(self) -> None:
        if time.monotonic() - self.last_wall < self.stale_after or self.gate.last_ns < 0:
            return
        out = self.channel.predict_stale(max(now_ns(self), self.gate.last_ns + 1))
        if out is not None:
            self.counters['stale_published'] += 1
            self._publish(out)

    def _diag(self) -> None:
        wall = max(time.monotonic() - self.wall0, 1e-9)
        values = dict(self.counters)
        values.update(self.gate.counters)
        values.update(GC_WATCH.values())
        values.update(self.budget.values())
        values.update(self.seq.counters)
        values.update(self.channel.counters)
        values.update(self.wire.values())
        values.update({f'decoder_{k}': v for k, v in self.channel.decoder.counters.items()})
        values.update({f'prefilter_{k}': v for k, v in self.pf.counters.items()})
        pattern = self.channel.pattern
        if pattern is not None:
            values.update({f'pattern_{k}': v for k, v in pattern.counters.items()})
            values['pattern_learnt_teeth'] = pattern.learnt_teeth
            values['pattern_rms'] = pattern.pattern_rms
            values['pattern_fit_rms'] = pattern.fit_rms
        values['update_rate_hz'] = self.counters['edges'] / wall
        values['innovation'] = float(getattr(self.pf, 'innovation', 0.0) or 0.0)
        stale = time.monotonic() - self.last_wall > self.stale_after
        values['stale'] = stale
        direction_unknown = (self._moved_again_at is not None
                             and time.monotonic() - self._moved_again_at < 10.0)
        values['direction_unknown'] = direction_unknown
        values['at_rest'] = self._at_rest
        dec = self.channel.decoder.counters
        bad = [k for k, n in (('count_jumps', self.counters['count_jumps']),
                              ('bad_geometry', self.counters['bad_geometry']),
                              ('stamps rejected', self.gate.rejected), ('batches lost', self.seq.lost),
                              ('spurious edges', dec.get('spurious', 0)),
                              ('duplicate edges', dec.get('duplicates', 0))) if n] + self.wire.problems()
        level = 1 if (stale or bad or direction_unknown) else 0
        msg = 'no pulses: publishing stale predictions' if stale else (
            'inputs dropped or repaired: ' + ', '.join(bad) if bad else (
                'turning again after a standstill: direction not observable, assumed forward'
                if direction_unknown else 'ok'))
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = PulsePrefilterNode


def main(args=None):
    """Console script ``pulse_prefilter``."""
    raise SystemExit(run_node(PulsePrefilterNode, args))


if __name__ == '__main__':
    main()
