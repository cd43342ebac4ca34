"""``bag_recorder`` node: the graph's topics into a rosbag2 bag (MCAP by default, sqlite3 on request).

Subscribes every topic of ``topics`` (default :data:`~backlash_common.bag_topics.GRAPH_TOPICS`, the
topics of the project's graphs, SPEC section 4 as Step 4 batched them) at start, *serialized*
(``raw=True``: nothing is deserialized, the CDR bytes go to the bag as they came), and, with
``discover``, every other topic that appears later (except ``exclude``). Each message is stamped with
its receive time on the node's clock (simulated time with ``use_sim_time``, as in lockstep;
``ros2 bag record`` stamps on the system clock unless ``--use-sim-time``). The bag
(:class:`~backlash_common.bag.BagWriter`) carries every message definition, so ``ros2 bag info`` /
``ros2 bag play``, the ``rosbags`` reader and Foxglove open it.

Durability: every ``flush_period`` s the open chunk is written out (sqlite3: committed), so a
recorder killed with SIGKILL leaves a bag that :func:`~backlash_common.bag.open_bag` reads up to the
last flush; SIGINT / SIGTERM (Ctrl-C, the runner's stop) close it cleanly (summary, metadata.yaml),
after recording the messages still queued for the recorder (at most ``drain_limit`` s; a second
signal closes at once): a recorder that fell behind keeps its backlog.
Last of all it subscribes ``recorder/ready``: a plant that lists that topic in its ``wait_topics``
starts only once the recorder listens (``run_graph --record`` adds it). With ``wait_publishers``
(``run_graph --record`` lists every topic the graph's nodes publish) that subscription comes only once
each of those topics has a matched publisher on the recorder's side (or after ``wait_timeout`` s, with
a warning naming the topics still unmatched): DDS matches endpoints pair by pair, seconds apart on a
loaded machine, and a lockstep drive published before the match would be missing from the bag.

``/diagnostics`` once a second: messages and bytes per topic, flushes, the write time per message
(the recorder's budget) and whether the bag is open.
"""
from __future__ import annotations

import importlib
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from backlash_common.bag import STORAGES, BagWriter
from backlash_common.bag_topics import GRAPH_TOPICS, READY_TOPIC
from backlash_common.ros import DIAG_QOS, declare, drain, run_node
from backlash_common.timing import Budget

#: quiet time (s) of the stop's drain while a publisher is still matched (longer than Fast DDS's 3 s heartbeat)
LINGER = 5.0
#: the recorder's subscriptions: reliable (every publisher of the graph is), deep enough for seconds of
#: 100 Hz batches when the disk stalls
RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)


def message_class(msgtype: str):
    """The Python class of ``'pkg/msg/Name'`` (ValueError naming it when it cannot be imported)."""
    try:
        pkg, kind, name = msgtype.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise ValueError(f'message type {msgtype!r} cannot be imported (its package is not installed?)') from None


class BagRecorder(Node):
    """See the module docstring."""

    def __init__(self, **node_kwargs):
        super().__init__('bag_recorder', **node_kwargs)
        out = declare(self, 'out', '', 'the bag folder to create (must not exist)', lambda v: bool(v),
                      'must name a folder', read_only=True)
        storage = declare(self, 'storage', 'mcap', 'storage plugin: mcap or sqlite3',
                          lambda v: v in STORAGES, 'must be mcap or sqlite3', read_only=True)
        topics = declare(self, 'topics', [''], "topics to record (empty: the graph's topics)", read_only=True)
        self.discover = declare(self, 'discover', False, 'also record topics that appear later '
                                '(every discovery_period s)', read_only=True)
        self.exclude = set(declare(self, 'exclude', ['/rosout', '/parameter_events'],
                                   'topics never recorded', read_only=True))
        flush_period = declare(self, 'flush_period', 2.0, 'how often the open chunk is made durable (s of '
                               'wall time)', lambda v: 0.05 <= v <= 3600, 'within [0.05, 3600] s',
                               lo=0.05, hi=3600.0, read_only=True)
        discovery_period = declare(self, 'discovery_period', 1.0, 'how often new topics are looked for (s)',
                                   lambda v: 0.05 <= v <= 3600, 'within [0.05, 3600] s', lo=0.05, hi=3600.0,
                                   read_only=True)
        self.wait_publishers = [t for t in declare(
            self, 'wait_publishers', [''], 'topics whose publishers must be matched before the recorder '
            "subscribes recorder/ready (empty: none)", read_only=True) if t]
        self.wait_timeout = declare(self, 'wait_timeout', 30.0, 'longest wait for wait_publishers (s of wall '
                                    'time); then recorder/ready anyway, with a warning',
                                    lambda v: 0.0 <= v <= 3600, 'within [0, 3600] s', lo=0.0, hi=3600.0,
                                    read_only=True)
        self.drain_limit = declare(self, 'drain_limit', 10.0, 'on SIGINT / SIGTERM: longest time (wall s) to '
                                   'record the messages still queued before the bag is closed (a second '
                                   'signal stops at once)', lambda v: 0.0 <= v <= 600, 'within [0, 600] s',
                                   lo=0.0, hi=600.0, read_only=True)
        wanted = [t for t in topics if t] or list(GRAPH_TOPICS)
        self.bag = BagWriter(Path(out), storage)
        self.budget = Budget('write', 0.5)
        self.subs = {}
        self.errors = 0
        for topic in wanted:
            msgtype = GRAPH_TOPICS.get(topic) or self._discovered_type(topic)
            if msgtype is None:
                self.get_logger().warn(f'topic {topic}: type unknown and not discovered yet: '
                                       'recorded once it appears' if self.discover else
                                       f'topic {topic}: type unknown (not a graph topic, not on the graph): '
                                       'not recorded; set discover:=true to wait for it')
                continue
            self._subscribe(topic, msgtype)
        from rclpy.clock import Clock, ClockType
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.ready_sub = None
        self.wait_started = time.monotonic()
        if self._matched():
            self.get_logger().info('every publisher matched at start: ready')
            self._ready()
        else:
            self.ready_timer = self.create_timer(0.05, self._check_ready, clock=steady)
        self.create_timer(flush_period, self.bag.flush, clock=steady)
        if self.discover:
            self.create_timer(discovery_period, self._discover, clock=steady)
        from diagnostic_msgs.msg import DiagnosticArray
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', DIAG_QOS)
        self.create_timer(1.0, self._diag, clock=steady)
        self.get_logger().info(f'recording {len(self.subs)} topics into {out} ({storage})')

    def _unmatched(self) -> list:
        return [t for t in self.wait_publishers
                if t.lstrip('/') in self.subs and self.subs[t.lstrip('/')].get_publisher_count() == 0]

    def _matched(self) -> bool:
        return not self._unmatched()

    def _ready(self) -> None:
        from std_msgs.msg import Empty
        self.ready_sub = self.create_subscription(Empty, READY_TOPIC, lambda _m: None, 1)

    def _check_ready(self) -> None:
        missing = self._unmatched()
        waited = time.monotonic() - self.wait_started
        if missing and waited < self.wait_timeout:
            return
        self.ready_timer.cancel()
        if missing:
            self.get_logger().warn(f'no publisher matched after {waited:.1f} s on {", ".join(missing)}: '
                                   'recording anyway (the bag may miss their first messages)')
        else:
            self.get_logger().info(f'every publisher matched after {waited:.2f} s: ready')
        self._ready()

    def _discovered_type(self, topic: str):
        full = topic if topic.startswith('/') else f'/{topic}'
        for name, types in self.get_topic_names_and_types():
            if name in (topic, full) and types:
                return types[0]
        return None

    def _subscribe(self, topic: str, msgtype: str) -> None:
        try:
            cls = message_class(msgtype)
            self.bag.add_topic(topic, msgtype)
        except ValueError as exc:
            self.get_logger().warn(f'topic {topic}: {exc}: not recorded')
            return
        clock = self.get_clock()
        bag, budget = self.bag, self.budget

        def cb(data: bytes) -> None:
            with budget:
                bag.write(topic, clock.now().nanoseconds, data)
        self.subs[topic] = self.create_subscription(cls, topic, cb, RECORD_QOS, raw=True)

    def _discover(self) -> None:
        for name, types in self.get_topic_names_and_types():
            short = name.lstrip('/')
            if name in self.exclude or short in self.subs or name in self.subs or not types:
                continue
            if short == READY_TOPIC:
                continue
            self._subscribe(short if short in GRAPH_TOPICS else name, types[0])

    def _diag(self) -> None:
        from backlash_common.ros import diag_array, diag_status
        values = {f'messages_{t}': n for t, n in self.bag.counts.items()}
        values.update({'bytes': self.bag.bytes, 'topics': len(self.subs), 'open': not self.bag.closed})
        values.update(self.budget.values())
        self.pub_diag.publish(diag_array(self.get_clock().now().to_msg(),
                                         [diag_status(self.get_fully_qualified_name(), values, 0, 'recording')]))

    def drain(self, stopping, executor, quiet: float = 0.5) -> None:
        """After the first SIGINT / SIGTERM: record what is still queued until nothing came for ``quiet`` s,
        ``drain_limit`` s passed or ``stopping()`` (a second signal); ``executor``: the node's.

        Each subscription's queue is read directly as well (:meth:`_take_queued`): the events executor
        hears of a message only through its event, and on this stop path some never came (measured:
        145 of 8 000 messages acknowledged to the writer but never handed to the node). While a
        publisher is still matched the quiet time is :data:`LINGER` s: its resends of what a full
        queue dropped come after its heartbeat (:func:`backlash_common.ros.drain`)."""
        count = lambda: sum(self.bag.counts.values())  # noqa: E731
        n0, t0 = count(), time.monotonic()
        why = drain(self, count, quiet, self.drain_limit, executor, stop=stopping,
                    take=lambda: self._take_queued(stopping),
                    publishers=lambda: sum(s.get_publisher_count() for s in list(self.subs.values())),
                    linger=LINGER)
        why = {'stop': 'a second signal', 'limit': f'drain_limit {self.drain_limit:g} s',
               'quiet': f'{quiet:g} s without a message, {LINGER:g} s while a publisher was there'}[why]
        print(f'bag_recorder: stopping: recorded {count() - n0} messages queued at the stop in '
              f'{time.monotonic() - t0:.2f} s (until {why})', flush=True)

    def _take_queued(self, stopping) -> int:
        """Record what each subscription's queue holds now (rclpy's own take, as its executors do)."""
        n = 0
        for sub in list(self.subs.values()):
            while not stopping():
                with sub.handle:
                    got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    break
                sub.callback(got[0])
                n += 1
        return n

    def close(self) -> None:
        """On shutdown: the bag is closed (summary, metadata.yaml)."""
        t = time.monotonic()
        self.bag.close()
        n = sum(self.bag.counts.values())
        print(f'bag_recorder: closed {self.bag.path} ({n} messages, {self.bag.bytes / 1e6:.1f} MB) in '
              f'{time.monotonic() - t:.2f} s', flush=True)


#: the node class (for the composed mode, backlash_common.container)
NODE_CLASS = BagRecorder


def main(args=None):
    """Console script ``bag_recorder``."""
    raise SystemExit(run_node(BagRecorder, args, ordered_stop=True))


if __name__ == '__main__':
    main()
