"""A node's hot topics as CDR bytes (:mod:`backlash_common.wire`): raw subscriptions and publishers.

:class:`WireIO` gives a node subscriptions whose callbacks get light messages decoded from the raw
CDR bytes, and :class:`WirePublisher`\\ s that publish light messages (or rclpy ones) as CDR bytes:
rclpy's Python message classes are never built on these paths, the largest share of a node's CPU per
message on the project machine (:mod:`backlash_common.wire`). What the callbacks read is what rclpy's
messages hold; what other nodes receive is the same message type on the same topic.

Bytes that do not decode are dropped, counted per topic (``wire_rejected_<topic>`` and the total
``wire_rejected`` in :meth:`WireIO.values`, for ``/diagnostics``) and logged (throttled).
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List

from .wire import WireError, codec

__all__ = ['WireIO', 'WirePublisher']

_THROTTLE = 5.0     # s between repeats of a warning


class WirePublisher:
    """An rclpy publisher (``pub``) sending light messages of ``msg_class`` as CDR bytes.

    Its other attributes (``topic_name``, ``get_subscription_count``, ...) are the publisher's.

    Parameters
    ----------
    pub : rclpy.publisher.Publisher
        Created for ``msg_class`` (``create_publisher`` or ``create_lifecycle_publisher``).
    msg_class : type
        Its rclpy message class.
    """

    def __init__(self, pub, msg_class):
        self.pub = pub
        self.msg_class = msg_class
        c = codec(msg_class)
        self.new: Callable[[], Any] = c.new
        self._encode = c.encode

    def publish(self, msg) -> None:
        """Publish a light message (or an rclpy one: encoded the same way)."""
        self.pub.publish(self._encode(msg))

    def __getattr__(self, name: str):
        # everything else (topic_name, get_subscription_count, wait_for_all_acked, ...) is the publisher's
        return getattr(self.pub, name)


class WireIO:
    """Raw subscriptions and CDR publishers of one node, with the count of undecodable messages.

    Parameters
    ----------
    node : rclpy.node.Node
        The node the subscriptions and publishers are created on.
    """

    def __init__(self, node):
        self.node = node
        self.rejected: Dict[str, int] = {}

    def subscribe(self, msg_class, topic: str, callback: Callable[[Any], None], qos):
        """A raw subscription of ``topic``; ``callback`` gets each message decoded (a light message)."""
        decode = codec(msg_class).decode
        self.rejected.setdefault(topic, 0)

        def on_raw(raw: bytes) -> None:
            try:
                msg = decode(raw)
            except WireError as exc:
                self._reject(topic, exc)
                return
            callback(msg)

        return self.node.create_subscription(msg_class, topic, on_raw, qos, raw=True)

    def publisher(self, msg_class, topic: str, qos) -> WirePublisher:
        """A :class:`WirePublisher` of ``topic`` (``node.create_publisher``)."""
        return WirePublisher(self.node.create_publisher(msg_class, topic, qos), msg_class)

    def _reject(self, topic: str, exc: Exception) -> None:
        self.rejected[topic] += 1
        self.node.get_logger().warn(f'dropped a message on {topic} that does not decode: {exc}',
                                    throttle_duration_sec=_THROTTLE)

    def values(self) -> Dict[str, int]:
        """``wire_rejected`` (all topics) and ``wire_rejected_<topic>`` (``/`` as ``_``), for ``/diagnostics``."""
        out = {'wire_rejected': sum(self.rejected.values())}
        out.update({'wire_rejected_' + t.strip('/').replace('/', '_'): n for t, n in self.rejected.items()})
        return out

    def problems(self) -> List[str]:
        """The topics with undecodable messages so far, for a ``/diagnostics`` message."""
        return [f'{t}: {n} undecodable' for t, n in self.rejected.items() if n]
