"""Helpers of the estimator nodes: parameter dataclasses as ROS parameters,
time-synchronising the two angle streams."""
from __future__ import annotations

import dataclasses
import math
import time

from backlash_common.ros import declare, time_to_ns

__all__ = ['declare_dataclass', 'AnglePairs', 'EstimatorInputs']


def declare_dataclass(node, cls, prefix: str):
    """Declare every field of a parameter dataclass as ``prefix.field``.

    Returns the validated dataclass (ValueError names ``prefix.field``).
    """
    values = {}
    for f in dataclasses.fields(cls):
        spec = cls.SPEC.get(f.name)
        desc = spec.description if spec else f.name
        values[f.name] = declare(node, f'{prefix}.{f.name}', f.default, desc)
    return cls.from_mapping(values, source=f'parameters {prefix}.*')


class AnglePairs:
    """Pairs engine and wheel AngleEstimate messages with equal stamps.

    Messages of one stream are kept until the other stream reaches the same
    stamp; a stamp that one stream skips is dropped (counted) when the
    other has moved past it.
    """

    def __init__(self, limit: int = 60000):
        self.engine: dict = {}
        self.wheel: dict = {}
        self.limit = limit
        self.unpaired = 0
        self.last_ns = -1

    def add(self, which: str, msg) -> list:
        """Add a message; returns the completed (t_ns, engine, wheel) pairs in time order."""
        t = time_to_ns(msg.header.stamp)
        if t <= self.last_ns:
            self.unpaired += 1
            return []
        (self.engine if which == 'engine' else self.wheel)[t] = msg
        out = []
        for t_ns in sorted(set(self.engine) & set(self.wheel)):
            out.append((t_ns, self.engine.pop(t_ns), self.wheel.pop(t_ns)))
            self.last_ns = t_ns
        if out:
            for store in (self.engine, self.wheel):
                for old in [k for k in store if k <= self.last_ns]:
                    del store[old]
                    self.unpaired += 1
        for store in (self.engine, self.wheel):
            while len(store) > self.limit:
                del store[min(store)]
                self.unpaired += 1
        return out


class EstimatorInputs:
    """Input handling shared by the size and state estimator nodes (a mixin).

    Subscribes the two angle topics (paired by stamp) and
    ``powertrain/torque_request`` (into ``est.delay``), counts rejected and
    stale inputs, and publishes ``/diagnostics`` once a second with the
    node's own values plus the input health. The node implements
    ``_on_pairs(pairs)`` and ``_diag_values()``.
    """

    def setup_inputs(self, est, stale_after: float) -> None:
        """Create the subscriptions, counters and the diagnostics timer."""
        from backlash_msgs.msg import AngleEstimate, TorqueRequest
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType

        from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS
        self.est = est
        self.stale_after = stale_after
        self.pairs = AnglePairs()
        self.rejected = 0
        self.stale_inputs = 0
        self._stale_seen = 0
        self.steps = 0
        self.last_input = time.monotonic()
        self.wall0 = time.monotonic()
        self.create_subscription(AngleEstimate, 'estimation/engine/angle',
                                 lambda m: self._on_angle('engine', m), SENSOR_QOS)
        self.create_subscription(AngleEstimate, 'estimation/wheel/angle',
                                 lambda m: self._on_angle('wheel', m), SENSOR_QOS)
        self.create_subscription(TorqueRequest, 'powertrain/torque_request', self._on_request, COMMAND_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.create_timer(1.0, self._diag, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _on_request(self, msg) -> None:
        t = time_to_ns(msg.header.stamp) * 1e-9
        if not math.isfinite(msg.torque) or not self.est.delay.push(t, msg.torque):
            self.rejected += 1

    def _on_angle(self, which: str, msg) -> None:
        if not (math.isfinite(msg.theta) and math.isfinite(msg.omega)):
            self.rejected += 1
            return
        if msg.stale:  # a prediction without edges: hold (predict only), report
            self.stale_inputs += 1
            return
        self.last_input = time.monotonic()
        self._on_pairs(self.pairs.add(which, msg))

    def _diag(self) -> None:
        from backlash_common.ros import diag_array, diag_status
        age = time.monotonic() - self.last_input
        stale = age > self.stale_after or self.stale_inputs > self._stale_seen
        self._stale_seen = self.stale_inputs
        innov = [math.sqrt(v) for v in self.est.innovation_sq]
        values = {'steps': self.steps,
                  'update_rate_hz': self.steps / max(time.monotonic() - self.wall0, 1e-9)}
        values.update(self._diag_values())
        values.update({'innovation_rms_theta_m': innov[0], 'innovation_rms_theta_l': innov[1],
                       'rejected_inputs': self.rejected, 'unpaired_angles': self.pairs.unpaired,
                       'stale_angle_inputs': self.stale_inputs, 'input_age_s': age, 'stale': stale})
        level = 1 if stale or self.rejected else 0
        msg = 'inputs stale: holding the estimate' if stale else (
            'inputs rejected (see values)' if self.rejected else 'ok')
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, level, msg)]))
