"""Bags and the live graph (issue 12, sections 1-2): record a lockstep drive, kill a recorder, play a bag back.

Each test starts real node processes on a DDS domain of its own (graph_util block 'bag').
"""
from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from backlash_common.bag import open_bag
from graph_util import next_domain

REPO = Path(__file__).resolve().parents[1]
SECONDS = 6.0


def _env() -> dict:
    return dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(next_domain('bag')))


@pytest.fixture(scope='module')
def lockstep_bag(tmp_path_factory):
    """A 6 s lockstep estimation drive recorded by ``run_graph --record`` (MCAP)."""
    tmp = tmp_path_factory.mktemp('rec')
    bag = tmp / 'drive_bag'
    cmd = [sys.executable, '-m', 'powertrain_sim.run_graph', '--config', 'sim_estimation.yaml',
           '--set', f'plant.duration={SECONDS}', '--set', f'scenario.seconds={SECONDS}',
           '--record', str(bag), '--quiet', '--log-dir', str(tmp / 'logs')]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=_env(), cwd=REPO)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return bag, tmp / 'logs'


def test_run_graph_records_every_graph_topic_of_a_lockstep_drive(lockstep_bag):
    bag, logs = lockstep_bag
    assert (bag / 'metadata.yaml').is_file() and len(list(bag.glob('*.mcap'))) == 1
    r = open_bag(bag)
    assert r.recovered == ''
    n = {t: c for t, (_, c) in r.topics.items()}
    # the plant's 10 ms batches and ECS samples of the whole drive: the plant waited for the recorder
    for topic in ('powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/engine/torque', 'sim/truth'):
        assert n[topic] == pytest.approx(SECONDS * 100, abs=2), (topic, n)
    # ... and for the recorder to match every publisher: the estimates of the whole drive are there too
    # (one angle batch per pulse batch once min_edges edges came: the slow wheel's first 3 give none)
    for topic in ('estimation/engine/angle', 'estimation/wheel/angle'):
        assert n[topic] >= SECONDS * 100 - 5, (topic, n)
    # in lockstep no stale prediction: a slow machine is not a dead sensor (the plant sets the pace)
    assert not any(any(m.msg.stale) for m in r.messages(['estimation/engine/angle', 'estimation/wheel/angle']))
    assert n['estimation/backlash/size'] == pytest.approx(SECONDS * 100, abs=5), n
    assert n['estimation/powertrain/state'] >= SECONDS * 100, n
    assert n['control/status'] == 0            # no arbiter in this graph: registered, empty
    # stamped on simulated time (use_sim_time: the graph runs in lockstep): the drive's 6 s, not wall time
    t = [m.t_ns for m in r.messages(['powertrain/engine/torque'])]
    assert (t[-1] - t[0]) * 1e-9 == pytest.approx(SECONDS - 0.01, abs=0.03)
    first = next(r.messages(['powertrain/engine/pulses'])).msg
    assert first.seq == 0 and first.teeth == 60 and first.missing_teeth == 2
    assert 'bag_recorder: closed' in (logs / 'bag_recorder.log').read_text()


def _plain(x):
    """A message as nested tuples of plain values, whichever reader made it: rosbags (dataclasses, numpy
    arrays, its ``__msgtype__``, the constants as upper-case fields) or mcap_ros2 (objects, lists, uint8[]
    as bytes). ROS field names are lower case."""
    if isinstance(x, (bytes, bytearray)):
        return tuple(x)
    if isinstance(x, np.ndarray):
        return tuple(_plain(v) for v in x.tolist())
    if isinstance(x, (list, tuple)):
        return tuple(_plain(v) for v in x)
    if isinstance(x, (bool, int, float, str, np.generic)):
        return x.item() if isinstance(x, np.generic) else x
    names = [f.name for f in dataclasses.fields(x)] if dataclasses.is_dataclass(x) else dir(x)
    return tuple((n, _plain(getattr(x, n))) for n in sorted(names)
                 if not n.startswith('_') and not n.isupper() and not callable(getattr(x, n)))


def test_every_recorded_message_decodes_with_the_foxglove_ros2_decoder(lockstep_bag):
    """mcap_ros2 (the Foxglove team's decoder: the ros2msg schemas embedded in the file and CDR, neither ROS
    nor rosbags) reads every message of every topic of the recorded drive, field for field as rosbags does
    (per topic the same (log time, message) pairs; messages of one log time in either order)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bag, _ = lockstep_bag
    ours: dict = {}
    for m in open_bag(bag).messages():
        ours.setdefault(m.topic.lstrip('/'), []).append((m.t_ns, repr(_plain(m.msg))))
    theirs: dict = {}
    with open(next(bag.glob('*.mcap')), 'rb') as f:
        for _, channel, message, decoded in make_reader(f, decoder_factories=[DecoderFactory()]) \
                .iter_decoded_messages(log_time_order=True):
            theirs.setdefault(channel.topic.lstrip('/'), []).append((message.log_time, repr(_plain(decoded))))
    assert sorted(theirs) == sorted(ours) and len(ours) >= 8, (sorted(theirs), sorted(ours))
    for topic, msgs in ours.items():
        a, b = sorted(msgs), sorted(theirs[topic])
        bad = next((k for k, (x, y) in enumerate(zip(a, b)) if x != y), None)
        assert len(a) == len(b) and bad is None, (topic, len(a), len(b), bad, a[bad or 0], b[bad or 0])
    print({t: len(v) for t, v in theirs.items()})


def test_the_bag_of_a_drive_replays_through_the_estimator_chain(lockstep_bag, tmp_path):
    """``read_bag`` turns the bag into the chain's data set; the offline chain agrees with the live graph's
    estimates recorded in the same bag (the node path and the offline chain agree closely, not to the bit)."""
    from backlash_estimator.bag_replay import read_bag
    from backlash_estimator.replay import replay
    bag, _ = lockstep_bag
    d = read_bag(bag)
    ds = d.dataset
    assert len(ds.ecs['t']) == pytest.approx(SECONDS * 100, abs=2) and ds.truth is not None
    assert ds.engine_t[0] >= 0 and np.all(np.diff(ds.engine_t) > 0) and np.all(np.diff(ds.wheel_t) > 0)
    # engine: 58 edges per revolution; the drive's first seconds at idle-ish speed give thousands of edges
    assert len(ds.engine_t) > 5000 and len(ds.wheel_t) > 300
    res = replay(ds, initial_alpha=0.0145)
    live = d.live_size
    a_off = res['summary']['alpha_hat']
    assert a_off == pytest.approx(0.029, rel=0.05)
    assert live['alpha_hat'][-1] == pytest.approx(a_off, rel=0.02)


def test_replay_command_on_a_bag_writes_the_dataset_outputs_and_the_live_comparison(lockstep_bag, tmp_path):
    """``replay BAG --out DIR``: the Step 2 outputs, ``input_kind: bag``, the topics' counts and the live
    estimates next to the offline ones; faster than real time."""
    import json
    from backlash_estimator import replay
    bag, _ = lockstep_bag
    out = tmp_path / 'out'
    assert replay.main([str(bag), '--out', str(out), '--initial-alpha', '0.0145', '--quiet']) == 0
    s = json.loads((out / 'summary.json').read_text())
    assert s['input_kind'] == 'bag' and s['bag']['recovered'] == ''
    assert s['bag']['topics']['powertrain/engine/torque'] == pytest.approx(SECONDS * 100, abs=2)
    live = s['bag']['live']
    assert live['compared_estimates'] > 0.9 * SECONDS * 100
    assert live['offline_alpha_hat_final'] == pytest.approx(s['alpha_filter_output_rad'])
    assert live['alpha_hat_final'] == pytest.approx(live['offline_alpha_hat_final'], rel=0.02)
    assert 0 <= live['alpha_hat_max_abs_diff_rad'] < 2e-3
    # the nodes' own message path reproduces the live lockstep run: every estimate, within 1e-6
    node = s['bag']['node_path']
    assert node['size']['compared'] == node['size']['live'] == node['size']['replayed'] > 0.9 * SECONDS * 100
    assert node['size']['alpha_hat_max_abs_diff_rad'] < 1e-6
    for sensor in ('engine', 'wheel'):
        a = node['angles'][sensor]
        assert a['compared'] > 0.95 * SECONDS * 1000 and a['theta_max_abs_diff_rad'] < 1e-12, (sensor, a)
    assert node['input_counters']['size_estimator']['engine_angle_msgs_lost'] == 0
    assert s['alpha_error'] is not None           # the truth came with the bag (sim/truth)
    assert s['speed_vs_realtime'] > 1.0
    assert {p.name for p in out.glob('*.png')} >= {'alpha.png', 'theta_b.png'}
    head = (out / 'estimates.csv').read_text().splitlines()
    assert head[0].startswith('t,alpha_hat') and len(head) > 0.9 * SECONDS * 1000
    # --dbc is for CAN logs only: refused naming both
    with pytest.raises(ValueError, match='--dbc .* read as a data set folder or a rosbag2 bag'):
        replay.main([str(bag), '--out', str(tmp_path / 'x'), '--dbc', 'config/can/backlash.dbc'])


def test_a_fleet_batch_takes_a_bag_beside_a_broken_one(lockstep_bag, tmp_path):
    """``replay BAG BROKEN_BAG --out DIR``: the bag is a row like a data set (its alpha, its truth); a
    bag without metadata nor storage file is a row with its error, and the batch goes on."""
    import csv
    import shutil
    from backlash_estimator.batch import ReplayOptions, run_batch
    bag, _ = lockstep_bag
    good = tmp_path / 'in' / 'drive_bag'
    shutil.copytree(bag, good)
    broken = tmp_path / 'in' / 'broken_bag'
    broken.mkdir()
    (broken / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9}\n')
    res = run_batch([str(good), str(broken)], tmp_path / 'out', ReplayOptions(initial_alpha=0.0145, plots=False),
                    workers=1, quiet=True)
    rows = {r['drive']: r for r in csv.DictReader(open(tmp_path / 'out' / 'fleet_summary.csv'))}
    assert set(rows) == {'drive_bag', 'broken_bag'} and res.exit_code == 3
    ok = rows['drive_bag']
    assert ok['input_kind'] == 'bag' and ok['quality'] in ('ok', 'degraded')
    assert float(ok['alpha_hat']) == pytest.approx(0.029, rel=0.05) and float(ok['alpha_true']) == 0.029
    bad = rows['broken_bag']
    assert bad['quality'] == 'error' and 'broken_bag' in bad['error'] and bad['alpha_hat'] == ''


def test_the_node_path_comparison_sees_a_different_estimator(lockstep_bag):
    """The 1e-6 agreement is not a tautology: the same bag through a size estimator that starts from
    another guess differs from the live run by far more."""
    from backlash_common.vehicle import load_vehicle, reference_vehicle_path
    from backlash_estimator.node_path import replay_node_path
    from backlash_estimator.params import load_estimator_config
    bag, _ = lockstep_bag
    sections = load_estimator_config(REPO / 'config' / 'estimator.yaml')
    vehicle = load_vehicle(reference_vehicle_path())
    same = replay_node_path(open_bag(bag), vehicle, sections, 0.0145).summary['size']
    other = replay_node_path(open_bag(bag), vehicle, sections, 0.02).summary['size']
    assert same['alpha_hat_max_abs_diff_rad'] < 1e-6
    assert other['compared'] == same['compared'] and other['alpha_hat_max_abs_diff_rad'] > 1e-4


class _RequestsLate:
    """A bag reader whose torque requests come ``lag`` messages after their place in the bag: the
    order a loaded machine's DDS delivers them in (the requests and the angles have different
    publishers)."""

    def __init__(self, reader, lag: int):
        self.reader, self.lag, self.topics = reader, lag, reader.topics

    def messages(self, topics):
        queue = []
        for m in self.reader.messages(topics):
            if m.topic == 'powertrain/torque_request':
                queue.append([self.lag, m])
                continue
            yield m
            for item in queue:
                item[0] -= 1
            while queue and queue[0][0] <= 0:
                yield queue.pop(0)[1]
        yield from (m for _, m in queue)


def test_the_node_path_does_not_depend_on_the_order_requests_and_angles_come_in(lockstep_bag):
    """In lockstep the size estimator waits for the request each pair needs, so the order in which the
    requests and the angle batches arrive cannot change an estimate. It did: the pair at exactly one
    request interval plus L_e past the newest request was released before the request it takes (the
    live graph under a 1-core quota differed from its bag's replay by 3.9e-5 rad, the replay with the
    requests 3 and 6 messages late by 3.5e-5 and 5.0e-5)."""
    from backlash_common.vehicle import load_vehicle, reference_vehicle_path
    from backlash_estimator.node_path import replay_node_path
    from backlash_estimator.params import load_estimator_config
    bag, _ = lockstep_bag
    sections = load_estimator_config(REPO / 'config' / 'estimator.yaml')
    vehicle = load_vehicle(reference_vehicle_path())
    ref = replay_node_path(open_bag(bag), vehicle, sections, 0.0145).alpha_hat
    for lag in (1, 3, 6):
        late = replay_node_path(_RequestsLate(open_bag(bag), lag), vehicle, sections, 0.0145).alpha_hat
        assert np.array_equal(late['t_ns'], ref['t_ns']) and len(ref['t_ns']) > 0.9 * SECONDS * 100
        assert np.array_equal(late['alpha_hat'], ref['alpha_hat']), \
            (lag, np.abs(late['alpha_hat'] - ref['alpha_hat']).max())


def _recorder(bag: Path, env: dict, flush: float, *params: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, '-m', 'backlash_estimator.nodes.bag_recorder', '--ros-args',
                             '-p', f'out:={bag}', '-p', "topics:=['powertrain/engine/torque']",
                             '-p', f'flush_period:={flush}', *params,
                             '-p', "wait_publishers:=['powertrain/engine/torque']"], env=env, cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def _burst(pub, first: int, n: int) -> int:
    """Publish EngineTorque counters ``first`` .. ``first + n - 1`` at once; the next counter."""
    from backlash_msgs.msg import EngineTorque
    for c in range(first, first + n):
        pub.publish(EngineTorque(counter=c, torque_request=float(c), engine_torque=1.0))
    return first + n


def _publish_ecs(env: dict, seconds: float, burst: int = 0, then=None) -> int:
    """Publish EngineTorque at 100 Hz for ``seconds`` (in this process, on ``env``'s domain); the count.

    ``burst``: that many at once instead, then ``then()`` while the publisher is still there."""
    import rclpy
    from backlash_msgs.msg import EngineTorque
    from rclpy.node import Node
    from std_msgs.msg import Empty

    from backlash_common.bag_topics import READY_TOPIC
    from backlash_common.ros import SENSOR_QOS
    os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
    rclpy.init()
    try:
        node = Node('ecs_source')
        pub = node.create_publisher(EngineTorque, 'powertrain/engine/torque', SENSOR_QOS)
        ready = node.create_publisher(Empty, READY_TOPIC, 1)
        # the recorder subscribes recorder/ready once its side has matched this publisher (wait_publishers)
        end = time.monotonic() + 20
        while ready.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        assert ready.get_subscription_count() >= 1, 'the recorder never got ready'
        while pub.get_subscription_count() < 1 and time.monotonic() < end:
            time.sleep(0.05)
        n = 0
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            n = _burst(pub, n, 1)
            time.sleep(0.01)
        n = _burst(pub, n, burst)
        if then is not None:
            then(pub)
        time.sleep(0.3)
        node.destroy_node()
        return n
    finally:
        rclpy.try_shutdown()


def test_a_recorder_stopped_with_sigint_closes_its_bag_and_a_killed_one_leaves_a_readable_bag(tmp_path):
    env = _env()
    closed, killed = tmp_path / 'closed', tmp_path / 'killed'
    proc = _recorder(closed, env, 0.2)
    try:
        sent = _publish_ecs(env, 1.5)
    finally:
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=20)[0]
    assert proc.returncode == 0, out
    r = open_bag(closed)
    assert r.recovered == '' and r.topics['powertrain/engine/torque'][1] == sent
    assert [m.msg.counter for m in r.messages()] == list(range(sent))
    env = _env()
    proc = _recorder(killed, env, 0.2)
    try:
        sent = _publish_ecs(env, 1.5)
        time.sleep(0.5)                         # > flush_period: everything received is flushed
    finally:
        proc.kill()
        proc.communicate(timeout=20)
    assert not (killed / 'metadata.yaml').exists()
    r = open_bag(killed)
    assert 'did not close' in r.recovered
    counters = [m.msg.counter for m in r.messages()]
    assert counters == list(range(sent)), (len(counters), sent)


def test_a_recorder_stopped_behind_records_its_backlog_before_it_closes(tmp_path):
    """SIGINT with thousands of messages still queued for the recorder: it records them, then closes
    (rclpy's own handler would have shut the context down and lost them)."""
    import re
    env = _env()
    bag = tmp_path / 'bag'
    proc = _recorder(bag, env, 0.2, '-p', 'drain_limit:=60.0')     # a loaded machine drains slowly
    stopped = []
    try:
        def stop_now(pub):
            from rclpy.duration import Duration
            proc.send_signal(signal.SIGINT)
            stopped.append(True)
            # the second half of the burst goes out after the signal: on a machine where the recorder
            # kept up with the first half, these are still certain to reach it stopping (CI once had
            # all 8 000 recorded before it read the signal)
            _burst(pub, 4000, 4000)
            # the publisher stays until the recorder has every message (a writer that goes away takes
            # what it has not delivered with it)
            assert pub.wait_for_all_acked(Duration(seconds=30))
        sent = _publish_ecs(env, 0.0, burst=4000, then=stop_now) + 4000
    finally:
        if not stopped:
            proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=60)[0]
    assert proc.returncode == 0, out
    m = re.search(r'recorded (\d+) messages queued at the stop in [\d.]+ s \(until ([^)]*)\)', out)
    assert m and int(m.group(1)) > 0, out
    r = open_bag(bag)
    got = [x.msg.counter for x in r.messages()]
    missing = sorted(set(range(sent)) - set(got))
    runs = []                                   # the missing counters as (first, last) runs
    for c in missing:
        if runs and runs[-1][1] == c - 1:
            runs[-1][1] = c
        else:
            runs.append([c, c])
    assert r.recovered == '' and sent == 8000 and got == list(range(sent)), (m.group(0), r.topics, 'missing', runs)


def test_bag_player_publishes_a_bag_with_its_timing_and_a_clock(lockstep_bag):
    import rclpy
    from backlash_msgs.msg import EngineTorque
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from backlash_common.ros import CLOCK_QOS, SENSOR_QOS
    bag, _ = lockstep_bag
    env = _env()
    os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
    rclpy.init()
    got, clocks = [], []
    try:
        node = Node('bag_listener')
        proc = subprocess.Popen([sys.executable, '-m', 'backlash_estimator.nodes.bag_player', '--ros-args',
                                 '-p', f'bag:={bag}', '-p', 'rate:=2.0', '-p', 'clock:=true',
                                 '-p', 'wait_subscribers:=1', '-p', 'start_delay:=0.5',
                                 '-p', "topics:=['powertrain/engine/torque']"],
                                env=env, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        # the listener subscribes 4 s after the player started (past its start_delay): the player waits for it
        late = time.monotonic() + 4.0
        while time.monotonic() < late:
            rclpy.spin_once(node, timeout_sec=0.05)
        node.create_subscription(EngineTorque, 'powertrain/engine/torque',
                                 lambda m: got.append((time.monotonic(), m.counter)), SENSOR_QOS)
        node.create_subscription(Clock, '/clock', lambda m: clocks.append(m.clock.sec + m.clock.nanosec * 1e-9),
                                 CLOCK_QOS)
        end = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        out = proc.communicate(timeout=10)[0]
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert proc.returncode == 0, out
    recorded = [m.msg.counter for m in open_bag(bag).messages(['powertrain/engine/torque'])]
    assert [c for _, c in got] == recorded                      # every message, in order
    span = got[-1][0] - got[0][0]
    assert span == pytest.approx((SECONDS - 0.01) / 2.0, rel=0.15)   # rate 2: half the drive's 6 s
    assert len(clocks) > 100 and all(b >= a for a, b in zip(clocks, clocks[1:]))   # /clock on the bag's time
    assert 'published 600 messages' in out or f'published {len(recorded)} messages' in out


def test_bag_player_without_the_subscribers_it_waits_for_plays_anyway_and_names_the_topics(lockstep_bag):
    bag, _ = lockstep_bag
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, '-m', 'backlash_estimator.nodes.bag_player', '--ros-args',
                          '-p', f'bag:={bag}', '-p', 'rate:=50.0', '-p', 'clock:=true', '-p', 'wait_subscribers:=1',
                          '-p', 'start_timeout:=1.5', '-p', 'start_delay:=0.0',
                          '-p', "topics:=['powertrain/engine/torque']"],
                         env=_env(), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    text = out.stdout + out.stderr
    assert ('after 1.5 s, fewer than 1 subscriber(s) on /powertrain/engine/torque (0), /clock (0); '
            'playing anyway') in text
    assert 'published 600 messages' in text
    assert time.monotonic() - t0 > 1.5                          # it did wait
