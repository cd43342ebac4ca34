"""``pulse_prefilter`` node: event-based Kalman prefilter of one tooth wheel.

Parameter ``sensor`` (engine | wheel) picks the wheel: subscribes
``powertrain/<sensor>/pulses`` (backlash_msgs/PulseEvents), decodes the
edges (60-2 gap, lost and spurious edges, :mod:`backlash_estimator.pulses`),
optionally corrects each edge for the learnt flank error of its tooth
(``prefilter.<sensor>.learn_pattern``, :mod:`backlash_estimator.tooth_pattern`),
runs the event-based prefilter of Paper IV §3.2 at every edge and publishes,
for every pulse batch, the estimate at the batch stamp on
``estimation/<sensor>/angle`` (backlash_msgs/AngleEstimate), so the
estimators downstream get theta, omega, a at their 1 kHz instants.

Bad input: stamps not increasing or non-finite, duplicates, a cumulative
edge count that does not match the edges received (edges lost on the way),
a tooth geometry other than the vehicle file's -- dropped or counted, and
reported on ``/diagnostics``. When no pulse batch arrives for
``stale_after`` wall seconds (cable cut, node upstream stopped) the node
keeps publishing bounded predictions flagged ``stale`` (the prefilter never
extrapolates the acceleration then). Sensors are direction-blind: reversing
shows as forward motion. Reversing needs a standstill, so every standstill
(no edge for the prefilter's stale time while batches keep coming) is
counted and flagged on ``/diagnostics`` (``standstills``,
``direction_unknown``: WARN for 10 s after the wheel turns again): the
direction after it is assumed forward.
"""
from __future__ import annotations

import time

from backlash_common.cli import single_threaded_blas

single_threaded_blas()

from backlash_msgs.msg import AngleEstimate, PulseEvents  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.clock import Clock, ClockType  # noqa: E402
from rclpy.node import Node  # noqa: E402

from backlash_common.ros import (DIAG_QOS, SENSOR_QOS, declare, diag_array,  # noqa: E402
                                         diag_status, ns_to_time, run_node, time_to_ns)
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from ..prefilter import DEFAULTS, make_prefilter  # noqa: E402
from ..pulses import PulseDecoder, count_delta  # noqa: E402
from ..tooth_pattern import make_pattern_learner  # noqa: E402


class PulsePrefilterNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__('pulse_prefilter')
        self.sensor = declare(self, 'sensor', 'engine', "tooth wheel: 'engine' (60-2) or 'wheel' (ABS)",
                              lambda v: v in ('engine', 'wheel'), "must be 'engine' or 'wheel'")
        vehicle_file = declare(self, 'vehicle_file', '', 'vehicle file (tooth counts, timer); '
                               'empty: reference car')
        s = self.sensor
        err = declare(self, f'prefilter.{s}.tooth_error_std', 0.0,
                      'std of the per-tooth flank position error (rad)', lambda v: v >= 0, 'must be >= 0')
        q = declare(self, f'prefilter.{s}.q_jerk', float(DEFAULTS[s]['q_jerk']),
                    'intensity of the white jerk of the triple integrator (rad^2/s^5)',
                    lambda v: v > 0, 'must be > 0')
        learn = declare(self, f'prefilter.{s}.learn_pattern', False,
                        'learn the per-tooth flank errors online and correct the edge angles '
                        '(backlash_estimator.tooth_pattern)')
        memory = declare(self, f'prefilter.{s}.pattern_memory', 30,
                         'revolutions the learnt tooth pattern remembers (-)', lambda v: v >= 1,
                         'must be >= 1')
        self.min_edges = declare(self, 'min_edges', 5, 'edges before the first estimate is published '
                                 '(the filter converges on the first edges)', lambda v: v >= 1,
                                 'must be >= 1')
        self.stale_after = declare(self, 'stale_after', 0.5,
                                   'wall s without pulse batches before stale predictions are published',
                                   lambda v: v > 0, 'must be > 0')
        v = load_vehicle(vehicle_file or reference_vehicle_path())
        self.teeth = v.engine_teeth if s == 'engine' else v.wheel_teeth
        self.missing = v.engine_missing_teeth if s == 'engine' else 0
        self.decoder = PulseDecoder(self.teeth, self.missing, s, v.pulse_timer_resolution)
        self.pf = make_prefilter(self.teeth, self.missing, v.pulse_timer_resolution, err, sensor=s, q_jerk=q)
        self.pattern = make_pattern_learner(self.teeth, self.missing,
                                            {'learn_pattern': learn, 'pattern_memory': memory})
        self.count = None
        self.counters = {'batches': 0, 'edges': 0, 'count_jumps': 0, 'edges_lost_in_transport': 0,
                         'bad_geometry': 0, 'stamp_backwards': 0, 'stale_published': 0,
                         'standstills': 0}
        self._at_rest = False
        self._moved_again_at = None  # wall time the wheel turned again after a standstill
        self.last_stamp = -1
        self.last_wall = time.monotonic()
        self.sub = self.create_subscription(PulseEvents, f'powertrain/{s}/pulses', self._on_pulses,
                                            SENSOR_QOS)
        self.pub = self.create_publisher(AngleEstimate, f'estimation/{s}/angle', SENSOR_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.1, self._check_stale, clock=steady)
        self.create_timer(1.0, self._diag, clock=steady)
        self.wall0 = time.monotonic()
        self.get_logger().info(f'{s} prefilter: {self.teeth}-{self.missing} wheel, q_jerk={q}, '
                               f'tooth error {err} rad, tooth pattern '
                               f'{"learnt (memory " + str(memory) + " rev)" if learn else "not learnt"}')

    def _on_pulses(self, msg: PulseEvents) -> None:
        c = self.counters
        if (msg.teeth, msg.missing_teeth) != (self.teeth, self.missing):
            c['bad_geometry'] += 1
            return
        stamp = time_to_ns(msg.header.stamp)
        if stamp < self.last_stamp:
            c['stamp_backwards'] += 1
            return
        c['batches'] += 1
        edges = list(msg.edge_stamps_ns)
        if self.count is not None:
            delta = count_delta(self.count, msg.edge_count)
            if delta != len(edges):
                c['count_jumps'] += 1
                if delta > len(edges):
                    c['edges_lost_in_transport'] += delta - len(edges)
        self.count = msg.edge_count
        restarts = self.decoder.counters.get('restarts', 0)
        decoded = self.decoder.push(edges, now_ns=stamp)
        # edges lost on the way are re-inserted by the decoder (the tooth count
        # stays right); a restart of the decoder loses it: relearn the pattern
        if self.pattern is not None and self.decoder.counters.get('restarts', 0) != restarts:
            self.pattern.forget()
        for j, (t_ns, angle) in enumerate(decoded):
            nxt = decoded[j + 1][1] if j + 1 < len(decoded) else self.decoder.next_angle
            if self.pattern is not None:
                angle = self.pattern.correct(t_ns * 1e-9, angle)
            self.pf.edge(t_ns * 1e-9, angle, nxt)
        if not decoded and self.decoder.next_angle is not None:
            self.pf.set_next_angle(self.decoder.next_angle)
        c['edges'] += len(decoded)
        self.last_stamp = stamp
        self.last_wall = time.monotonic()
        at_rest = self.pf.initialised and self.pf.stale(stamp * 1e-9)
        if at_rest and not self._at_rest:
            c['standstills'] += 1
        elif self._at_rest and not at_rest:
            self._moved_again_at = time.monotonic()
        self._at_rest = at_rest
        self._publish(stamp, stale=at_rest)

    def _publish(self, stamp_ns: int, stale: bool) -> None:
        if not self.pf.initialised or self.pf.counters['edges'] < self.min_edges:
            return
        x, p = self.pf.estimate_at(stamp_ns * 1e-9)
        out = AngleEstimate(theta=float(x[0]), omega=float(x[1]), accel=float(x[2]),
                            covariance=[float(v) for v in p.reshape(-1)],
                            edges_used=self.pf.counters['edges'],
                            time_since_edge=float(self.pf.time_since_edge(stamp_ns * 1e-9)),
                            stale=bool(stale))
        out.header.stamp = ns_to_time(stamp_ns)
        out.header.frame_id = self.sensor
        self.pub.publish(out)

    def _check_stale(self) -> None:
        if time.monotonic() - self.last_wall < self.stale_after or self.last_stamp < 0:
            return
        now = self.get_clock().now().nanoseconds
        stamp = max(now, self.last_stamp + 1)
        self.counters['stale_published'] += 1
        self._publish(stamp, stale=True)

    def _diag(self) -> None:
        wall = max(time.monotonic() - self.wall0, 1e-9)
        values = dict(self.counters)
        values.update({f'decoder_{k}': v for k, v in self.decoder.counters.items()})
        values.update({f'prefilter_{k}': v for k, v in self.pf.counters.items()})
        if self.pattern is not None:
            values.update({f'pattern_{k}': v for k, v in self.pattern.counters.items()})
            values['pattern_learnt_teeth'] = self.pattern.learnt_teeth
            values['pattern_rms'] = self.pattern.pattern_rms
            values['pattern_fit_rms'] = self.pattern.fit_rms
        values['update_rate_hz'] = self.counters['edges'] / wall
        values['innovation'] = float(getattr(self.pf, 'innovation', 0.0) or 0.0)
        stale = time.monotonic() - self.last_wall > self.stale_after
        values['stale'] = stale
        direction_unknown = (self._moved_again_at is not None
                             and time.monotonic() - self._moved_again_at < 10.0)
        values['direction_unknown'] = direction_unknown
        values['at_rest'] = self._at_rest
        bad = (self.counters['count_jumps'] or self.counters['bad_geometry']
               or self.counters['stamp_backwards'] or self.decoder.counters.get('spurious', 0)
               or self.decoder.counters.get('duplicates', 0))
        level = 1 if (stale or bad or direction_unknown) else 0
        msg = 'no pulses: publishing stale predictions' if stale else (
            'inputs dropped or repaired (see values)' if bad else (
                'turning again after a standstill: direction not observable, assumed forward'
                if direction_unknown else 'ok'))
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))


def main(args=None):
    """Console script ``pulse_prefilter``."""
    raise SystemExit(run_node(PulsePrefilterNode, args))


if __name__ == '__main__':
    main()
