"""Helpers of the estimator nodes: parameter dataclasses as ROS parameters, input handling.

:class:`EstimatorInputs` (a mixin of the size and state estimator nodes)
subscribes the two angle streams and the torque requests and hands them to
the ROS-free :class:`~backlash_estimator.estimator_input.EstimatorInput`
(stamp, loss and value checks, pairing on the estimator's grid, the wait for
the request each pair depends on: its docstring), the same path the offline
node-path replay of a bag runs (:mod:`backlash_estimator.node_path`).
"""
from __future__ import annotations

import dataclasses
import math
import time

from backlash_common.match_gate import MatchGate
from backlash_common.ros_wire import WireIO
from backlash_common.ros import GC_WATCH, NON_NEGATIVE, POSITIVE, declare, stamp_reference_ns, time_to_ns
from backlash_common.timing import Budget, TimingLog

from ..estimator_input import EstimatorInput

__all__ = ['declare_dataclass', 'EstimatorInputs']


def declare_dataclass(node, cls, prefix: str):
    """Declare every field of a parameter dataclass as ``prefix.field``.

    Returns the validated dataclass (ValueError names ``prefix.field``).
    Each parameter gets its :class:`~backlash_estimator.params.ParamSpec`'s
    description, check and range (in its descriptor) and is read-only: the
    filter is built from it at start.
    """
    values = {}
    for f in dataclasses.fields(cls):
        spec = cls.SPEC.get(f.name)
        if spec is None:
            values[f.name] = declare(node, f'{prefix}.{f.name}', f.default, f.name, read_only=True)
            continue
        must = f'must be {spec.must}' if spec.must else ''
        lo, hi = (spec.lo, spec.hi) if isinstance(f.default, (int, float)) and not isinstance(f.default, bool) \
            else (None, None)
        values[f.name] = declare(node, f'{prefix}.{f.name}', f.default, spec.description, spec.check, must,
                                 lo=lo, hi=hi, read_only=True)
    return cls.from_mapping(values, source=f'parameters {prefix}.*')


class EstimatorInputs:
    """Input handling shared by the size and state estimator nodes (a mixin).

    The node calls :meth:`declare_inputs` (parameters) and then
    :meth:`setup_inputs`, and implements ``_on_pairs(pairs)`` (pairs of
    :meth:`StreamAligner.pairs`) and ``_diag_values()``; ``/diagnostics``
    goes out once a second with the node's values and the input health.
    """

    def declare_inputs(self) -> None:
        """Declare the input parameters (``stale_after``, tolerances, ``timing_log``); the node's CDR
        subscriptions and publishers (``self.wire``, :class:`~backlash_common.ros_wire.WireIO`)."""
        self.wire = WireIO(self)
        self.stale_after = declare(self, 'stale_after', 0.5, 'input age (wall s) reported as stale',
                                   *POSITIVE, lo=0.0, hi=3600.0)
        self.stamp_tolerance = declare(self, 'stamp_tolerance', 0.5, 'how far (s) an input stamp may '
                                       "lie ahead of the node's clock before it is rejected",
                                       *NON_NEGATIVE, lo=0.0, hi=3600.0, read_only=True)
        self.request_margin = declare(self, 'request_margin', 50.0, 'torque requests up to this far '
                                      'outside [u_min, T_m_max] (Nm) are clamped, further ones rejected',
                                      *NON_NEGATIVE, lo=0.0, hi=5000.0, read_only=True)
        self.max_gap = declare(self, 'max_gap', 0.05, 'longest gap in an angle stream bridged by '
                               'interpolation (s)', *POSITIVE, lo=0.0, hi=10.0,
                               read_only=True)
        self.max_skew = declare(self, 'max_skew', 60.0, 'how far (s) one angle stream may run ahead of the '
                                'other before its oldest samples are dropped (a lockstep run lets a slow '
                                'prefilter fall seconds behind); bounds the buffers', lambda v: 0.01 <= v <= 600,
                                'within [0.01, 600] s', lo=0.01, hi=600.0, read_only=True)
        self.wait_subscribers = declare(self, 'wait_subscribers', 0, 'lockstep start: subscribe '
                                        'sim/estimator_ready once the estimate output has this many matched '
                                        'subscriptions (0: no gate, as in a car)', *NON_NEGATIVE, lo=0, hi=100,
                                        read_only=True)
        self.timing_dir = declare(self, 'timing_log', '', 'folder for <node>_timing.npz (publish '
                                  'times, for the graph benchmark); empty: none', read_only=True)

    def setup_inputs(self, est, vehicle, period: float, phased: bool = False) -> None:
        """Create the subscriptions, the input core, the diagnostics timer, the start gate of ``self.pub``.

        ``phased``: the estimator's grid goes through the first torque
        request's stamp (the ECS sample instants), not through 0.
        """
        from backlash_msgs.msg import AngleEstimates, TorqueRequest
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType

        from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS
        self.est = est
        self.vehicle = vehicle
        # pairs wait for the request they depend on: in real time at most
        # stale_after / 10 of wall time, in lockstep (sim time) until it comes
        sim_time = bool(getattr(self.get_clock(), 'ros_time_is_active', False))
        self.inputs = EstimatorInput(est, vehicle, period, phased, self.max_gap, self.max_skew, self.stamp_tolerance,
                                     self.request_margin,
                                     math.inf if sim_time else min(0.05, self.stale_after / 10))
        self.seconds = self.inputs.seconds
        self.steps = 0
        self.timing = TimingLog(self.timing_dir, self.get_name())
        self.budget = Budget('angle_callback', 2.0)   # ms per angle batch (two per 10 ms)
        self.last_input = time.monotonic()
        self.wall0 = time.monotonic()
        wire = self.wire
        wire.subscribe(AngleEstimates, 'estimation/engine/angle', lambda m: self._on_angle('engine', m), SENSOR_QOS)
        wire.subscribe(AngleEstimates, 'estimation/wheel/angle', lambda m: self._on_angle('wheel', m), SENSOR_QOS)
        wire.subscribe(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.create_timer(1.0, self._diag, clock=Clock(clock_type=ClockType.STEADY_TIME))
        # the node's estimate publisher (self.pub) reaches its subscribers before the plant starts
        self.gate_out = MatchGate(self, [(self.pub, self.wait_subscribers)], 'sim/estimator_ready')

    def _on_request(self, msg) -> None:
        ready = self.inputs.request(time_to_ns(msg.header.stamp), msg.torque, stamp_reference_ns(self),
                                    time.monotonic())
        if ready:
            self._on_pairs(ready)

    def _on_angle(self, which: str, msg) -> None:
        with self.budget:
            ready = self.inputs.angles(which, time_to_ns(msg.header.stamp), msg.seq, msg.stamps_ns, msg.theta,
                                       msg.omega, msg.stale, stamp_reference_ns(self), time.monotonic())
            if ready is not None:
                self.last_input = time.monotonic()
                if ready:
                    self._on_pairs(ready)
        if self.budget.last_ms > 10.0:
            self.get_logger().warn(f'an angle batch took {self.budget.last_ms:.1f} ms',
                                   throttle_duration_sec=5.0)

    def input_health(self) -> tuple[dict, list]:
        """Input counters for /diagnostics and the names of the problems seen."""
        return self.inputs.health()

    def _diag(self) -> None:
        from backlash_common.ros import diag_array, diag_status
        ready = self.inputs.release(time.monotonic())  # requests stopped and no angle since
        if ready:
            self._on_pairs(ready)
        age = time.monotonic() - self.last_input
        stale = age > self.stale_after
        innov = [math.sqrt(v) for v in self.est.innovation_sq]
        values = {'steps': self.steps,
                  'update_rate_hz': self.steps / max(time.monotonic() - self.wall0, 1e-9)}
        values.update(self._diag_values())
        health, problems = self.input_health()
        values.update(health)
        values.update(self.wire.values())
        problems = list(problems) + self.wire.problems()
        values.update(GC_WATCH.values())
        values.update(self.budget.values())
        values.update({'innovation_rms_theta_m': innov[0], 'innovation_rms_theta_l': innov[1],
                       'input_age_s': age, 'stale': stale})
        level = 1 if stale or problems else 0
        parts = (['inputs stale: holding the estimate'] if stale else []) + (
            ['inputs rejected: ' + ', '.join(problems)] if problems else [])
        msg = '; '.join(parts) or 'ok'
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))

    def close(self) -> None:
        """Called on shutdown: write the timing log (if asked for)."""
        c = self.inputs.horizon.counters
        if c['waited']:
            self.get_logger().info(f"{c['waited']} angle pairs waited for their torque request "
                                   f"({c['released_on_timeout']} released by the timeout, at most "
                                   f"{c['held_max']} held)")
        self.timing.save()
