"""Lockstep start gates (backlash_common.match_gate): the plant starts once every publisher of the
graph has matched its subscribers, counted by the writer; a recorder is one subscriber more."""
from __future__ import annotations

import time

import pytest

from graph_util import next_domain


def test_a_recorder_raises_the_gates_that_count_its_subscription(tmp_path):
    from powertrain_sim.graph import load_graph
    from powertrain_sim.graph_record import add_recorder
    spec = load_graph('sim_estimation.yaml')
    new = add_recorder(spec, tmp_path / 'bag')
    by = {n.name: n.parameters for n in new.nodes}
    orig = {n.name: n.parameters for n in spec.nodes}
    assert orig['engine_prefilter']['wait_subscribers'] == 2 and by['engine_prefilter']['wait_subscribers'] == 3
    assert by['wheel_prefilter']['wait_subscribers'] == 3
    assert orig['scenario']['wait_subscribers'] == 3 and by['scenario']['wait_subscribers'] == 4
    assert 'wait_subscribers' not in by['size_estimator']          # no gate in this graph: none added
    wait = by['plant']['wait_topics']
    assert 'powertrain/torque_request:4' in wait and 'powertrain/engine/torque:2' in wait
    assert 'estimation/engine/angle:3' in wait and 'sim/prefilter_ready:2' in wait   # not recorded: kept
    assert wait[-1] == 'recorder/ready'
    # only the recorded topics count: a recorder of the ECS samples alone leaves the prefilters' gates
    only = {n.name: n.parameters for n in add_recorder(spec, tmp_path / 'b2', ['powertrain/engine/torque']).nodes}
    assert only['engine_prefilter']['wait_subscribers'] == 2 and only['scenario']['wait_subscribers'] == 3
    assert 'powertrain/engine/torque:2' in only['plant']['wait_topics']


def test_the_gate_subscribes_its_ready_topic_once_the_writer_has_matched_every_subscriber():
    rclpy = pytest.importorskip('rclpy')
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from std_msgs.msg import Empty

    from backlash_common.match_gate import MatchGate
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=next_domain('bag'))
    ex = SingleThreadedExecutor(context=ctx)
    try:
        node = Node('gated', context=ctx)
        pub = node.create_publisher(Empty, 'gate_test/out', 10)
        gate = MatchGate(node, [(pub, 2)], 'gate_test/ready')
        watcher = Node('watcher', context=ctx)
        for n in (node, watcher):
            ex.add_node(n)

        def spin(seconds, until=lambda: False):
            end = time.monotonic() + seconds
            while time.monotonic() < end and not until():
                ex.spin_once(timeout_sec=0.02)

        watcher.create_subscription(Empty, 'gate_test/out', lambda _m: None, 10)
        spin(3.0, lambda: pub.get_subscription_count() >= 1)
        spin(0.3)
        assert pub.get_subscription_count() == 1 and not gate.ready
        assert watcher.count_subscribers('gate_test/ready') == 0
        assert gate.short() == ['/gate_test/out 1/2']
        watcher.create_subscription(Empty, 'gate_test/out', lambda _m: None, 10)
        spin(5.0, lambda: gate.ready)
        assert gate.ready and gate.short() == []
        spin(5.0, lambda: watcher.count_subscribers('gate_test/ready') == 1)
        assert watcher.count_subscribers('gate_test/ready') == 1
        # no publisher to wait for (a node in a car: wait_subscribers 0): ready at once
        assert MatchGate(node, [(pub, 0)], 'gate_test/ready2').ready
    finally:
        ex.shutdown()
        rclpy.try_shutdown(context=ctx)


def test_the_demo_recorder_is_counted_by_the_start_gates():
    """The demo's in-process recorder subscribes the estimates, the requests and the ECS: every gate that
    counts those topics' subscribers counts it too (one more), and the plant waits for it."""
    from backlash_controller.demo import DEMO_TOPICS, with_recorder
    from powertrain_sim.graph import load_graph
    base = {n.name: n.parameters for n in load_graph('sim_closed_loop.yaml').nodes}
    ov = with_recorder('sim_closed_loop.yaml', {'plant': {'duration': 5.0}})
    assert ov['plant']['duration'] == 5.0
    for name in ('size_estimator', 'state_estimator', 'arbiter'):      # their outputs are in DEMO_TOPICS
        assert ov[name]['wait_subscribers'] == base[name]['wait_subscribers'] + 1, name
    for name in ('engine_prefilter', 'wheel_prefilter'):               # estimation/*/angle is not recorded
        assert ov[name]['wait_subscribers'] == base[name]['wait_subscribers'], name
    wait = dict(str(e).partition(':')[::2] for e in ov['plant']['wait_topics'])
    before = dict(str(e).partition(':')[::2] for e in base['plant']['wait_topics'])
    assert wait['powertrain/torque_request'] == str(int(before['powertrain/torque_request']) + 1)
    assert wait['estimation/powertrain/state'] == '2' and wait['control/status'] == '' and 'sim/truth' in wait
    assert wait['estimation/engine/angle'] == before['estimation/engine/angle']
    assert set(DEMO_TOPICS) >= {'control/status', 'sim/truth'}
