"""Helpers of the multi-process graph tests (not a test module).

DDS domains. Every graph test runs on a domain of its own, in 0-101 (the
project's range: higher IDs map to UDP ports in the ephemeral range), and a
new one for every graph run: a participant that has just died stays in the
others' discovery data until its lease runs out, so a plant started on the
same domain would count the dead test's subscribers and start before its
own estimators have matched. Each test module owns a block of IDs
(:data:`BLOCKS`) and walks through it.
"""
from __future__ import annotations

import itertools
import os

import pytest

#: first domain ID and count per test module (0-101 in all, disjoint; 67-72 stay free: .ci/run's
#: default ROS_DOMAIN_ID, that of the tests without a block)
BLOCKS = {'nodes_integration': (1, 12), 'closed_loop_graph': (13, 6), 'estimation_graph': (19, 12),
          'realtime_graph': (31, 18), 'hil': (49, 6), 'no_simulator': (73, 8), 'outputs': (91, 6),
          'can_bridge_node': (97, 5), 'can_bench': (55, 6), 'bag': (81, 6), 'wire': (87, 2)}
_COUNTERS: dict = {}


def next_domain(block: str) -> int:
    """The next domain ID of a module's block (rotating)."""
    first, count = BLOCKS[block]
    counter = _COUNTERS.setdefault(block, itertools.count(os.getpid() % count))
    return first + next(counter) % count


def use_domain(block: str) -> int:
    """Move this process (rclpy and the children it starts) to a fresh domain of ``block``.

    Shuts rclpy down if it is running and initialises it again on the new
    domain (``ROS_DOMAIN_ID`` in the environment, inherited by the nodes).
    """
    import rclpy
    rclpy.try_shutdown()
    d = next_domain(block)
    os.environ['ROS_DOMAIN_ID'] = str(d)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    rclpy.init()
    return d


def log_tails(log_dir, codes) -> str:
    """The last 30 log lines of every node that exited non-zero (``codes``: name -> exit code)."""
    from powertrain_sim.demo import node_log_tails
    bad = {n: c for n, c in codes.items() if c != 0}
    return f'\nexit codes {bad}\n' + node_log_tails(log_dir, 30, bad) if bad else ''


def domain_fixture(block: str):
    """A pytest fixture: a fresh domain of ``block``, rclpy initialised on it around the test."""
    @pytest.fixture
    def domain(monkeypatch):
        import rclpy
        monkeypatch.setenv('ROS_DOMAIN_ID', os.environ.get('ROS_DOMAIN_ID', '0'))  # restored after
        monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        d = use_domain(block)
        yield d
        rclpy.try_shutdown()
    return domain
