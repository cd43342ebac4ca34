"""``bag_player`` node: a bag's topics published into a live graph with their recorded timing.

For installs without ``ros2 bag play``. Reads a rosbag2 bag (:func:`~backlash_common.bag.open_bag`:
MCAP or sqlite3, closed or recovered) and publishes its messages *serialized*, as recorded, at their
recorded receive times scaled by ``rate`` (2.0: twice as fast), on the topics they were recorded
from (``topics``: a subset; ``remap_prefix``: e.g. ``replay/`` to keep them apart from a live
source). With ``clock`` it publishes ``/clock`` at ``clock_rate`` Hz from the bag's time, so nodes
with ``use_sim_time`` run on the drive's time. ``loop`` starts over at the end (the clock then jumps
back: nodes on sim time see time go backwards and must reset, as with ``ros2 bag play --loop``).

The publishing runs in its own thread on the wall clock (a player is a bench tool, not an in-vehicle
node); the node ends (exit code 0) after the last message unless ``loop``. ``/diagnostics`` once a
second: messages published, how far behind schedule (ms), loops.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

from rclpy.node import Node

from backlash_common.bag import BagError, open_bag
from backlash_common.ros import CLOCK_QOS, DIAG_QOS, declare, run_node

from .bag_recorder import RECORD_QOS, message_class


class BagPlayer(Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__('bag_player', **node_kwargs)
        bag = declare(self, 'bag', '', 'the bag folder (or its .mcap / .db3 file)', lambda v: bool(v),
                      'must name a bag', read_only=True)
        self.rate = declare(self, 'rate', 1.0, 'playback speed factor (2.0: twice as fast)',
                            lambda v: 0.001 <= v <= 1000, 'within [0.001, 1000]', lo=0.001, hi=1000.0,
                            read_only=True)
        self.loop = declare(self, 'loop', False, 'start over at the end', read_only=True)
        self.clock = declare(self, 'clock', False, 'publish /clock from the bag time', read_only=True)
        clock_rate = declare(self, 'clock_rate', 100.0, '/clock messages per second of wall time',
                             lambda v: 1 <= v <= 10000, 'within [1, 10000] Hz', lo=1.0, hi=10000.0,
                             read_only=True)
        topics = declare(self, 'topics', [''], 'topics to play (empty: all of the bag)', read_only=True)
        self.prefix = declare(self, 'remap_prefix', '', 'prefix put before every topic name', read_only=True)
        self.wait_subscribers = declare(self, 'wait_subscribers', 0,
                                        'matched subscriptions every played topic (and /clock) must have '
                                        'before the start_delay begins (0: none)',
                                        lambda v: 0 <= v <= 1000, 'within [0, 1000]', lo=0, hi=1000,
                                        read_only=True)
        self.start_timeout = declare(self, 'start_timeout', 30.0, 'wall seconds to wait for wait_subscribers; '
                                     'then it plays anyway, with a warning naming the topics short of them',
                                     lambda v: 0 <= v <= 3600, 'within [0, 3600] s', lo=0.0, hi=3600.0,
                                     read_only=True)
        self.start_delay = declare(self, 'start_delay', 0.5, 'wall seconds between the subscribers seen (or '
                                   'the start) and the first message (lets the rest of the graph match)',
                                   lambda v: 0 <= v <= 3600, 'within [0, 3600] s', lo=0.0, hi=3600.0,
                                   read_only=True)
        self.reader = open_bag(Path(bag))
        if self.reader.recovered:
            self.get_logger().warn(f'{bag}: {self.reader.recovered}')
        want = [t for t in topics if t] or sorted(self.reader.topics)
        unknown = [t for t in want if t not in self.reader.topics]
        if unknown:
            raise BagError(f'{bag}: no topic(s) {", ".join(unknown)} in the bag (it has '
                           f'{", ".join(sorted(self.reader.topics))})')
        self.topics = want
        self.pubs = {}
        for t in want:
            msgtype = self.reader.topics[t][0]
            self.pubs[t] = self.create_publisher(message_class(msgtype), self.prefix + t, RECORD_QOS)
        self.pub_clock = None
        if self.clock:
            from rosgraph_msgs.msg import Clock as ClockMsg
            self.pub_clock = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self.clock_period = 1.0 / clock_rate
        self.published = 0
        self.loops = 0
        self.behind_ms_max = 0.0
        self.done = None
        from rclpy.task import Future
        self.done = Future()
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.clock import Clock, ClockType
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.create_timer(1.0, self._diag, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._play, name='bag_player', daemon=True)
        self.thread.start()
        n = sum(self.reader.topics[t][1] for t in want)
        self.get_logger().info(f'playing {n} messages of {len(want)} topics from {bag} at rate {self.rate:g}'
                               + (', with /clock' if self.clock else '') + (', looping' if self.loop else ''))

    def _publish_clock(self, bag_ns: int) -> None:
        from rosgraph_msgs.msg import Clock as ClockMsg
        m = ClockMsg()
        m.clock.sec, m.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        self.pub_clock.publish(m)

    def _play(self) -> None:
        code = 0
        try:
            self._wait_for_subscribers()
            if self._stop.wait(self.start_delay):
                return
            while not self._stop.is_set():
                self._play_once()
                if not self.loop:
                    break
                self.loops += 1
        except Exception as exc:  # noqa: BLE001 - reported, and the node ends with exit code 1
            self.get_logger().error(f'playback stopped: {type(exc).__name__}: {exc}')
            code = 1
        finally:
            if not self.done.done():
                self.done.set_result(code)

    def _short_topics(self) -> list[str]:
        """Played topics (and ``/clock``) with fewer matched subscriptions than ``wait_subscribers``."""
        pubs = list(self.pubs.values()) + ([self.pub_clock] if self.pub_clock is not None else [])
        counts = [(p.topic_name, p.get_subscription_count()) for p in pubs]   # the writers' counts
        return [f'{t} ({n})' for t, n in counts if n < self.wait_subscribers]

    def _wait_for_subscribers(self) -> None:
        """Wait up to ``start_timeout`` for every played topic's writer to match ``wait_subscribers``."""
        end = time.monotonic() + self.start_timeout
        while self._short_topics():
            if time.monotonic() >= end:
                self.get_logger().warn(f'after {self.start_timeout:g} s, fewer than {self.wait_subscribers} '
                                       f'subscriber(s) on {", ".join(self._short_topics())}; playing anyway')
                return
            if self._stop.wait(0.05):
                return

    def _play_once(self) -> None:
        t0_bag = None
        t0_wall = 0.0
        next_clock = 0.0
        for topic, t_ns, data, _ in self.reader.raw_messages(self.topics):
            if self._stop.is_set():
                return
            if t0_bag is None:            # the schedule starts with the first message read, not before
                t0_bag, t0_wall = t_ns, time.monotonic()
            due = t0_wall + (t_ns - t0_bag) * 1e-9 / self.rate
            while True:                   # sleep to the message, publishing /clock on the way
                now = time.monotonic()
                if self.pub_clock is not None and now >= next_clock:
                    self._publish_clock(t0_bag + int((min(now, due) - t0_wall) * self.rate * 1e9))
                    next_clock = now + self.clock_period
                wait = due - now
                if wait <= 0:
                    break
                time.sleep(min(wait, self.clock_period) if self.pub_clock is not None else wait)
            self.behind_ms_max = max(self.behind_ms_max, (time.monotonic() - due) * 1e3)
            self.pubs[topic].publish(data)
            self.published += 1

    def _diag(self) -> None:
        from backlash_common.ros import diag_array, diag_status
        values = {'published': self.published, 'loops': self.loops, 'behind_ms_max': self.behind_ms_max,
                  'rate': self.rate}
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, 0, 'playing')]))

    def close(self) -> None:
        """On shutdown: stop the playback thread."""
        self._stop.set()
        self.thread.join(timeout=2.0)
        print(f'bag_player: published {self.published} messages ({self.loops} loops), at most '
              f'{self.behind_ms_max:.1f} ms behind schedule', flush=True)


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = BagPlayer


def main(args=None):
    """Console script ``bag_player``."""
    raise SystemExit(run_node(BagPlayer, args))


if __name__ == '__main__':
    main()
