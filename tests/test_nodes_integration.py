"""Integration tests: real nodes as separate processes, data checked on the topics.

Each test starts nodes with the pip-only runner (one process per node) on
its own ROS_DOMAIN_ID with discovery limited to localhost, subscribes from
this process, and checks what comes out.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from backlash_msgs.msg import EngineTorque, PlantTruth, PulseEvents, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from powertrain_sim.graph import GraphSpec, NodeSpec, load_graph  # noqa: E402
from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS, drain, time_to_ns  # noqa: E402
from powertrain_sim.run_graph import GraphRunner, graph_env  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402

from graph_util import domain_fixture  # noqa: E402

domain = domain_fixture('nodes_integration')


class Collector:
    """Subscribes to the plant's outputs from the test process."""

    def __init__(self, node):
        self.node = node
        self.engine, self.wheel, self.ecs, self.truth, self.diag = [], [], [], [], []
        node.create_subscription(PulseEvents, 'powertrain/engine/pulses', self.engine.append, SENSOR_QOS)
        node.create_subscription(PulseEvents, 'powertrain/wheel/pulses', self.wheel.append, SENSOR_QOS)
        node.create_subscription(EngineTorque, 'powertrain/engine/torque', self.ecs.append, SENSOR_QOS)
        node.create_subscription(PlantTruth, 'sim/truth', self.truth.append, SENSOR_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, DIAG_QOS)

    def spin_until(self, runner, timeout):
        end = time.monotonic() + timeout
        exited = None
        while exited is None and time.monotonic() < end:
            rclpy.spin_once(self.node, timeout_sec=0.05)
            exited = runner.poll()
        drain(self.node, lambda: sum(map(len, (self.engine, self.wheel, self.ecs, self.truth, self.diag))))
        return exited

    def plant_diag(self):
        out = {}
        for arr in self.diag:
            for st in arr.status:
                if st.name.endswith('plant'):
                    out = {kv.key: kv.value for kv in st.values}
        return out


def _sim_graph(duration, extra_plant=None):
    plant = {'duration': duration, 'start_delay': 2.0,
             'wait_topics': ['powertrain/engine/torque', 'sim/truth', 'powertrain/engine/pulses']}
    plant.update(extra_plant or {})
    return load_graph('sim_open_loop.yaml', {'plant': plant, 'scenario': {'seconds': duration}})


def _run_plant_alone(col, duration, lockstep_timeout, **params):
    """The plant as the only process, driven by this test's node, until it ends."""
    spec = GraphSpec('plant_only', '', [NodeSpec(
        'plant', 'powertrain_sim', 'plant', load_graph('sim_open_loop.yaml').nodes[0].params,
        {'duration': duration, 'diagnostics_period': 0.1, 'lockstep_timeout': lockstep_timeout,
         'start_delay': 2.0, 'wait_topics': ['powertrain/engine/torque', 'sim/truth'], **params})], None)
    with GraphRunner(spec, echo=False) as runner:
        exited = col.spin_until(runner, 60)
        runner.stop()
        assert exited == 'plant' and runner.exit_code() == 0


def test_plant_and_scenario_processes_publish_consistent_data(domain):
    """Plant + scenario (two processes, lockstep): check every topic."""
    node = rclpy.create_node('test_collector')
    col = Collector(node)
    spec = _sim_graph(2.0)
    with GraphRunner(spec, echo=False) as runner:
        exited = col.spin_until(runner, 60)
        runner.stop()
        assert exited == 'plant', 'the plant should end the run at its duration'
        assert runner.exit_code() == 0, f'a node failed: {runner.codes}'
    v = default_vehicle()
    # truth: 1 kHz, contiguous, 2 s
    t = np.concatenate([m.t for m in col.truth])
    assert len(t) == 2000
    assert np.allclose(np.diff(t), 1e-3, atol=1e-9)
    theta_m = np.concatenate([m.theta_m for m in col.truth])
    # ECS: 100 Hz, counters 0..199 in order, stamps k * 10 ms
    counters = [m.counter for m in col.ecs]
    assert counters == list(range(len(counters))) and len(counters) >= 200
    assert all(time_to_ns(m.header.stamp) == 10_000_000 * m.counter for m in col.ecs)
    # engine pulses: batches every 10 ms (one per control period), edges inside
    # their batch window, message counter and cumulative edge count consistent,
    # 58 edges per revolution of the 60-2 wheel
    stamps = [time_to_ns(m.header.stamp) for m in col.engine]
    assert stamps == [10_000_000 * (k + 1) for k in range(200)]
    assert [m.seq for m in col.engine] == list(range(200))
    edges = []
    prev_count = 0
    for m in col.engine:
        s = list(m.edge_stamps_ns)
        end = time_to_ns(m.header.stamp)
        assert all(end - 10_000_000 < x <= end for x in s)
        assert m.edge_count == prev_count + len(s)
        assert all(x % 2000 == 0 for x in s), 'stamps quantised to the 2 us timer'
        prev_count = m.edge_count
        edges.extend(s)
        assert (m.teeth, m.missing_teeth) == (60, 2)
    assert np.all(np.diff(edges) > 0)
    revs = (theta_m[-1] - theta_m[0]) / (2 * math.pi)
    assert abs(len(edges) - 58 * revs) <= 3
    wheel_edges = sum(len(m.edge_stamps_ns) for m in col.wheel)
    theta_l = np.concatenate([m.theta_l for m in col.truth])
    assert abs(wheel_edges - 48 * (theta_l[-1] - theta_l[0]) / (2 * math.pi)) <= 2
    # the open-loop tip-in happened: gap opened and closed at +alpha
    theta_b = np.concatenate([m.theta_b for m in col.truth])
    assert theta_b[0] == pytest.approx(-v.alpha) and theta_b[-1] == pytest.approx(v.alpha)
    diag = col.plant_diag()
    assert diag, 'the plant publishes /diagnostics'
    assert diag['lockstep_timeouts'] == '0' and diag['requests_rejected_nonfinite'] == '0'
    node.destroy_node()


def test_bad_torque_requests_are_held_saturated_and_counted(domain):
    """Out-of-range saturated; NaN and inf rejected without losing the period's real reply; on /diagnostics."""
    node = rclpy.create_node('test_controller')
    col = Collector(node)
    pub = node.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
    # per counter: the requests sent, in order (a corrupted one, then the real reply)
    requests = {5: [1e9], 6: [float('nan'), 30.0], 7: [float('inf'), 40.0]}
    answered = set()

    def on_tick(msg):
        if msg.counter in answered:
            return
        answered.add(msg.counter)
        for u in requests.get(msg.counter, [20.0]):
            pub.publish(TorqueRequest(torque=u, counter=msg.counter))

    node.create_subscription(EngineTorque, 'powertrain/engine/torque', on_tick, SENSOR_QOS)
    _run_plant_alone(col, duration=0.2, lockstep_timeout=5.0)
    v = default_vehicle()
    # ECS torque_request reports the request in force: 20, then T_m_max, then the real replies
    by_counter = {m.counter: m.torque_request for m in col.ecs}
    assert by_counter[6] == pytest.approx(v.T_m_max), 'saturated to T_m_max'
    assert by_counter[7] == pytest.approx(30.0), 'NaN rejected, the real reply of the period used'
    assert by_counter[8] == pytest.approx(40.0), 'inf rejected, the real reply of the period used'
    assert by_counter[9] == pytest.approx(20.0)
    diag = col.plant_diag()
    assert diag['requests_rejected_nonfinite'] == '2'
    assert diag['requests_saturated'] == '1'
    assert diag['lockstep_timeouts'] == '0', 'the plant did not wait for a reply that had come'
    # WARN, naming what happened
    st = [st for arr in col.diag for st in arr.status if st.name.endswith('plant')][-1]
    assert st.level == b'\x01'
    assert 'requests rejected nonfinite: 2' in st.message and 'requests saturated: 1' in st.message
    node.destroy_node()


def test_undecodable_requests_are_dropped_counted_and_named(domain):
    """Bytes on powertrain/torque_request that are no TorqueRequest (truncated, big-endian, garbage)
    are dropped before any check, counted per topic on /diagnostics and named in its message; the
    period's real reply still drives the plant."""
    node = rclpy.create_node('test_controller_bytes')
    col = Collector(node)
    pub = node.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
    from rclpy.serialization import serialize_message
    good = serialize_message(TorqueRequest(torque=25.0, counter=6))
    bad = {5: good[:10], 6: b'\x00\x00\x00\x00' + good[4:], 7: bytes(range(40))}
    answered = set()

    def on_tick(msg):
        if msg.counter in answered:
            return
        answered.add(msg.counter)
        if msg.counter in bad:
            pub.publish(bad[msg.counter])
        pub.publish(TorqueRequest(torque=20.0 + msg.counter, counter=msg.counter))

    node.create_subscription(EngineTorque, 'powertrain/engine/torque', on_tick, SENSOR_QOS)
    _run_plant_alone(col, duration=0.2, lockstep_timeout=5.0)
    by_counter = {m.counter: m.torque_request for m in col.ecs}
    for k in (5, 6, 7):
        assert by_counter[k + 1] == pytest.approx(20.0 + k), f'the real reply of period {k} used'
    diag = col.plant_diag()
    assert diag['wire_rejected'] == '3' and diag['wire_rejected_powertrain_torque_request'] == '3'
    assert diag['lockstep_timeouts'] == '0' and diag['requests_rejected_nonfinite'] == '0'
    st = [st for arr in col.diag for st in arr.status if st.name.endswith('plant')][-1]
    assert st.level == b'\x01' and 'powertrain/torque_request: 3 undecodable' in st.message
    node.destroy_node()


def test_plant_holds_requests_one_ecs_period_and_echoes_the_request_in_force(domain):
    """request_delay_periods 1 (an ECS's timing, the HIL reference): the answer to sample k acts from
    t_{k+1}; ecs_request_topic carries, with sample k, the request in force from t_k."""
    node = rclpy.create_node('test_controller_hold')
    col = Collector(node)
    pub = node.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
    echoes = []
    node.create_subscription(TorqueRequest, 'powertrain/ecs_request', echoes.append, COMMAND_QOS)
    answered = set()

    def on_tick(msg):
        if msg.counter not in answered:
            answered.add(msg.counter)
            pub.publish(TorqueRequest(torque=10.0 + msg.counter, counter=msg.counter))

    node.create_subscription(EngineTorque, 'powertrain/engine/torque', on_tick, SENSOR_QOS)
    _run_plant_alone(col, duration=0.2, lockstep_timeout=5.0, request_delay_periods=1,
                     ecs_request_topic='powertrain/ecs_request')
    drain(node, lambda: len(echoes))
    # sample k reports the request that acted over the period before it: the answer to k - 2
    by_counter = {m.counter: m.torque_request for m in col.ecs}
    assert all(by_counter[k] == pytest.approx(10.0 + k - 2) for k in range(3, 20)), by_counter
    echo = {m.counter: m.torque for m in echoes}
    assert all(echo[k] == pytest.approx(10.0 + k - 1) for k in range(2, 20)), echo
    assert all(time_to_ns(m.header.stamp) == 10_000_000 * m.counter for m in echoes)
    assert col.plant_diag()['lockstep_timeouts'] == '0'
    node.destroy_node()


def test_plant_reports_lockstep_timeouts_as_warn(domain):
    """No reply for one period: the plant holds the last request after lockstep_timeout, WARN names it."""
    node = rclpy.create_node('test_controller')
    col = Collector(node)
    pub = node.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)

    def on_tick(msg):
        if msg.counter != 3:
            pub.publish(TorqueRequest(torque=20.0, counter=msg.counter))

    node.create_subscription(EngineTorque, 'powertrain/engine/torque', on_tick, SENSOR_QOS)
    _run_plant_alone(col, duration=0.1, lockstep_timeout=0.5)
    assert col.plant_diag()['lockstep_timeouts'] == '1'
    st = [st for arr in col.diag for st in arr.status if st.name.endswith('plant')][-1]
    assert st.level == b'\x01' and 'lockstep timeouts: 1' in st.message
    node.destroy_node()


def _run_node(args, timeout=30):
    env = graph_env({'ROS_DOMAIN_ID': os.environ.get('ROS_DOMAIN_ID', '0')})
    return subprocess.run([sys.executable, '-m', 'powertrain_sim.nodes.plant', '--ros-args'] + args,
                          capture_output=True, text=True, timeout=timeout, env=env)


def test_bad_vehicle_file_names_file_and_key(domain, tmp_path):
    bad = tmp_path / 'car.yaml'
    text = default_vehicle().as_dict()
    text['k'] = -5.0
    import yaml
    bad.write_text(yaml.safe_dump(text))
    res = _run_node(['-p', f'vehicle_file:={bad}'])
    assert res.returncode == 2
    assert str(bad) in res.stderr and "'k'" in res.stderr


def test_bad_parameter_names_the_parameter(domain):
    res = _run_node(['-p', 'mode:=sometimes'])
    assert res.returncode == 2
    assert "'mode'" in res.stderr


def test_sigint_stops_a_waiting_plant_cleanly(domain):
    env = graph_env({'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID']})
    proc = subprocess.Popen([sys.executable, '-m', 'powertrain_sim.nodes.plant'], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        out = ''
        while 'plant ready' not in out and time.monotonic() < deadline:
            out += proc.stdout.readline()
        assert 'plant ready' in out
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


def test_runner_stops_the_graph_when_a_node_fails(domain):
    spec = _sim_graph(5.0, {'backlash_model': 'rubber'})
    with GraphRunner(spec, echo=False) as runner:
        code = runner.wait(timeout=60)
    assert code == 1
    assert runner.codes['plant'] == 2
    assert runner.codes['scenario'] == 0, 'the healthy node is stopped cleanly'
    # the failing plant ended by itself and the runner then stopped the scenario (not the 60 s
    # timeout: that would have stopped both, and printed a timeout)
    assert 'plant' not in runner.stopped_by_us and 'scenario' in runner.stopped_by_us
