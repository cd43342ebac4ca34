"""A lockstep start that waits for DDS to match each publisher with its subscribers.

A lockstep plant starts once the graph is complete (its ``wait_topics``). What the plant sees is its own
view of the graph: that the size estimator subscribes ``powertrain/torque_request`` says nothing about
whether the *scenario's* publisher has matched that subscription yet. Under load DDS matches pairs
seconds apart (measured in CI, 2026-12-23: the size estimator of a lockstep drive missed the drive's
first requests and its live estimates left the offline replay of the same bag by 0.042 rad). A
publisher's ``get_subscription_count()`` is the writer's own count of matched readers: what decides
whether a message published now reaches them.

:class:`MatchGate` polls the node's publishers on the steady clock and, once each has its expected
number of matched subscriptions, subscribes a ready topic (std_msgs/Empty, nothing is published
there); the plant lists that topic in ``wait_topics`` with the number of gated nodes
(``sim/prefilter_ready:2``). A node in a car has no gate (``wait_subscribers`` 0).
"""
from __future__ import annotations

import time
from typing import Sequence, Tuple

__all__ = ['MatchGate']


class MatchGate:
    """Subscribe ``ready_topic`` once every publisher has ``n`` matched subscriptions.

    Parameters
    ----------
    node : rclpy.node.Node
        The node (its steady-clock timer polls every ``period`` s).
    publishers : sequence of (Publisher, int)
        Each publisher and the matched subscriptions it needs.
    ready_topic : str
        The topic subscribed when they all have them.
    warn_after : float
        Wall seconds after which a warning names the publishers still short (once); the gate keeps
        waiting (the plant's ``start_timeout`` bounds the start).
    """

    def __init__(self, node, publishers: Sequence[Tuple[object, int]], ready_topic: str, warn_after: float = 10.0,
                 period: float = 0.02):
        from rclpy.clock import Clock, ClockType
        self.node = node
        self.publishers = [(p, int(n)) for p, n in publishers if int(n) > 0]
        self.ready_topic = ready_topic
        self.warn_after = warn_after
        self.started = time.monotonic()
        self.warned = False
        self.ready_sub = None
        self.timer = None
        if not self.publishers:
            self._ready()
        else:
            self.timer = node.create_timer(period, self._check, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def short(self) -> list:
        """``topic matched/needed`` of each publisher still short of its subscriptions."""
        return [f'{p.topic_name} {p.get_subscription_count()}/{n}' for p, n in self.publishers
                if p.get_subscription_count() < n]

    @property
    def ready(self) -> bool:
        return self.ready_sub is not None

    def _check(self) -> None:
        missing = self.short()
        waited = time.monotonic() - self.started
        if missing:
            if waited > self.warn_after and not self.warned:
                self.warned = True
                self.node.get_logger().warn(f'after {waited:.1f} s still waiting for DDS to match '
                                            f'{", ".join(missing)} (subscriptions matched/needed)')
            return
        self.timer.cancel()
        self.node.get_logger().info(f'outputs matched after {waited:.2f} s: {self.ready_topic}')
        self._ready()

    def _ready(self) -> None:
        from std_msgs.msg import Empty
        self.ready_sub = self.node.create_subscription(Empty, self.ready_topic, lambda _m: None, 1)
