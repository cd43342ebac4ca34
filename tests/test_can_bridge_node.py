"""``can_bridge`` node (issue 11, section 2): the lifecycle bridge between a CAN bus and the topics.

In this process, on python-can's ``virtual`` bus: the node spun on an events executor with a test
node that subscribes to its topics; frames from the CAN plant (closed loop: the test node answers
every EngineTorque with a TorqueRequest that the bridge sends back to the plant) or made by hand
with FrameEncoder; a sniffer bus on the channel sees every frame the bridge sends. Then the node as
a separate process on a python-can-remote server (127.0.0.1, free port), driven through its
lifecycle services, with the CAN plant as a third process: CPU per frame and latency at the
nominal load, the server killed and restarted (reported, reconnected), SIGINT (clean exit).
Also the listen-only ECS request echo, the core's batching and receive-stamp policies, the filter
syntax, the parameter file and the launch file (stand-in launch modules).
"""
from __future__ import annotations

import importlib.util
import math
import re
import signal
import subprocess
import sys
import threading
import time
import types
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from backlash_msgs.msg import CanFrame, DriverDemand, EngineTorque, PulseEvents, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from lifecycle_msgs.msg import Transition  # noqa: E402
from lifecycle_msgs.srv import ChangeState, GetState  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.lifecycle import TransitionCallbackReturn  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from scipy.interpolate import CubicHermiteSpline  # noqa: E402

import graph_util  # noqa: E402
from backlash_common.can_codec import FrameDecoder, FrameEncoder, load_dbc  # noqa: E402
from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS, ParameterError, time_to_ns  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402
from backlash_estimator.nodes.can_bridge import CAN_ERR_BUSOFF, CanBridgeNode, parse_filters  # noqa: E402
from graph_util import domain_fixture  # noqa: E402
from powertrain_sim.can_plant import CanPlant, EcuTimer  # noqa: E402
from powertrain_sim.scenarios import tip_in  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TWO_PI = 2 * math.pi
STEPS = 3000                        # plant steps (ms) of the closed loop
HIGH_K, LOW_K = 120, 181            # ECS samples answered with absurd requests (the bridge saturates them)
INJECTED = (0x100, 0x101, 0x102, 0x110, 0x130)    # ids the tests and the plant send (the bridge sends 0x120)

# this module's block of DDS domains (97-101: free in graph_util.BLOCKS when written)
domain = domain_fixture('can_bridge_node')


# --------------------------------------------------------------------------- harness
def _vbus(channel: str, preserve: bool = False) -> can.BusABC:
    return can.Bus(interface='virtual', channel=channel, receive_own_messages=False, preserve_timestamps=preserve)


def _status_values(msg: DiagnosticArray) -> dict:
    return {kv.key: kv.value for kv in msg.status[0].values}


class Harness:
    """The bridge and a test node on one events executor; the sniffer and injector buses on its channel."""

    def __init__(self, bus_factory=None, reply=None, **params):
        self.channel = f'bridge-{uuid.uuid4().hex[:8]}'
        params.setdefault('channel', self.channel)
        self.node = CanBridgeNode(bus_factory=bus_factory,
                                  parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        self.test = rclpy.create_node(f'can_bridge_test_{uuid.uuid4().hex[:6]}')
        self.got = {k: [] for k in ('engine', 'wheel', 'ecs', 'pedal', 'rx', 'tx', 'diag')}
        t = self.test
        t.create_subscription(PulseEvents, 'powertrain/engine/pulses', self.got['engine'].append, SENSOR_QOS)
        t.create_subscription(PulseEvents, 'powertrain/wheel/pulses', self.got['wheel'].append, SENSOR_QOS)
        t.create_subscription(EngineTorque, 'powertrain/engine/torque', self._on_ecs, SENSOR_QOS)
        t.create_subscription(DriverDemand, 'driver/pedal', self.got['pedal'].append, COMMAND_QOS)
        t.create_subscription(CanFrame, 'can/rx', self.got['rx'].append, SENSOR_QOS)
        t.create_subscription(CanFrame, 'can/tx', self.got['tx'].append, SENSOR_QOS)
        t.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAG_QOS)
        self.pub_request = t.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
        self.reply = reply
        self.replies: list = []
        self.executor = EventsExecutor()
        self.executor.add_node(self.node)
        self.executor.add_node(t)
        self.sniffer = _vbus(self.channel)
        self.tx = _vbus(self.channel)
        self.enc = FrameEncoder(load_dbc())
        n = self.node
        pubs = [n.io.pub_ecs, n.io.pub_pedal, n._pub_diag, n.io.pubs['engine'], n.io.pubs['wheel']] + (
            [n.io.pub_rx, n.io.pub_tx] if n.publish_raw else [])
        self.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                        and self.pub_request.get_subscription_count() >= 1, 20, 'the topics to match')

    def _on_ecs(self, msg: EngineTorque) -> None:
        self.got['ecs'].append(msg)
        if self.reply is not None:
            u = self.reply(len(self.replies), msg)
            self.replies.append(u)
            self.request(u, msg.counter)

    def _on_diag(self, msg: DiagnosticArray) -> None:
        if msg.status and msg.status[0].name.endswith('can_bridge'):
            self.got['diag'].append(msg)

    def request(self, u: float, counter: int = 0) -> None:
        self.pub_request.publish(TorqueRequest(torque=float(u), counter=counter))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def spin_until(self, done, timeout: float = 10.0, what: str = '') -> None:
        end = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < end, f'timed out waiting for {what or done}'
            self.executor.spin_once(timeout_sec=0.01)

    def diag_until(self, done, timeout: float = 10.0) -> dict:
        """Spin until a published /diagnostics status of the bridge satisfies ``done(values, msg)``."""
        seen = len(self.got['diag'])
        end = time.monotonic() + timeout
        while True:
            for msg in self.got['diag'][seen:]:
                values = _status_values(msg)
                if done(values, msg.status[0]):
                    return values
            seen = len(self.got['diag'])
            assert time.monotonic() < end, f'no such /diagnostics within {timeout} s; last: ' + (
                f'{self.got["diag"][-1].status[0].message} {_status_values(self.got["diag"][-1])}'
                if self.got['diag'] else 'none')
            self.executor.spin_once(timeout_sec=0.05)

    def sent(self) -> list:
        """Frames on the bus since the last call but those the test or the plant sent: what the bridge sent."""
        out = []
        while (msg := self.sniffer.recv(timeout=0)) is not None:
            if not msg.is_error_frame and msg.arbitration_id not in INJECTED:
                out.append(msg)
        return out

    def ecs(self, k: int, **kw) -> None:
        self.tx.send(self.enc.encode('ECS_TORQUE', {'TorqueRequest': 10.0 + k, 'EngineTorque': 9.0}, **kw))

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.test.destroy_node()
        self.sniffer.shutdown()
        self.tx.shutdown()


@pytest.fixture
def harness(domain):
    made = []

    def make(**kw) -> Harness:
        h = Harness(**kw)
        made.append(h)
        return h
    yield make
    for h in made:
        h.close()


def _notifier_threads() -> list:
    return [t.name for t in threading.enumerate() if t.name.startswith('Notifier') and t.is_alive()]


# --------------------------------------------------------------------------- lifecycle
def test_only_an_active_bridge_publishes_and_sends(harness):
    h = harness()
    node = h.node
    for k in range(3):
        h.request(10.0 + k)
    v = h.diag_until(lambda v, s: v['state'] == 'unconfigured')
    assert v['requests_not_active'] == '3' and v['bus'] == 'closed'
    assert node.bus is None and h.sent() == []

    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node.bus is not None and node.notifier is None
    h.request(11.0)
    h.ecs(0)                                           # inactive: not read, dropped at activation
    h.diag_until(lambda v, s: v['state'] == 'inactive' and v['requests_not_active'] == '4'
                 and s.message.startswith('inactive'))
    assert h.sent() == [] and h.got['ecs'] == []

    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert node.counters['flushed_frames'] == 1 and node.notifier is not None
    for k in range(1, 4):
        h.ecs(k)
    h.spin_until(lambda: len(h.got['ecs']) == 3, what='3 EngineTorque')
    assert [m.torque_request for m in h.got['ecs']] == pytest.approx([11.0, 12.0, 13.0])
    # the counter continues the frames' AliveCounter (the first ECS frame read had 1)
    assert [m.counter for m in h.got['ecs']] == [1, 2, 3]
    h.request(42.0, counter=19)                        # answers the sample with AliveCounter 19 mod 16
    h.spin_until(lambda: node.counters['requests_sent'] == 1, what='the request sent')
    frames = h.sent()
    assert len(frames) == 1
    frame = FrameDecoder(load_dbc()).decode(frames[0])
    assert frame.name == 'TORQUE_REQUEST' and frame.signals['TorqueRequest'] == pytest.approx(42.0)
    assert frame.signals['ControllerMode'] == 1 and frame.alive_counter == 3

    assert node.trigger_deactivate() == TransitionCallbackReturn.SUCCESS
    assert node.notifier is None and _notifier_threads() == []
    h.request(43.0)
    h.ecs(4)
    h.spin(0.3)
    assert h.sent() == [] and len(h.got['ecs']) == 3 and node.counters['requests_not_active'] == 5

    bus = node.bus
    assert node.trigger_cleanup() == TransitionCallbackReturn.SUCCESS
    assert node.bus is None and node.core is None and bus._is_shutdown
    h.diag_until(lambda v, s: v['state'] == 'unconfigured' and v['bus'] == 'closed')
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS     # configure again
    assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    bus = node.bus
    assert node.trigger_shutdown() == TransitionCallbackReturn.SUCCESS        # from active
    assert node.state == 'finalized' and node.bus is None and bus._is_shutdown and _notifier_threads() == []


def test_listen_only_never_sends_and_echoes_the_ecs_request(harness):
    h = harness(send_requests=False, autostart=True, echo_ecs_request=True)
    echoes = []
    h.test.create_subscription(TorqueRequest, 'powertrain/torque_request', echoes.append, COMMAND_QOS)
    h.spin_until(lambda: h.node.io.pub_echo.get_subscription_count() >= 1)
    for k in range(5):
        h.ecs(k)
        h.request(20.0 + k)
    h.spin_until(lambda: len(h.got['ecs']) == 5 and len(echoes) == 10)
    h.spin(0.2)
    assert h.sent() == [] and h.node.counters['requests_sent'] == 0 and h.node.core.counters['requests_encoded'] == 0
    assert h.node.counters['requests_listen_only'] == h.node.counters['requests_received'] == 10   # echoes too
    echo = [m for m in echoes if m.torque < 15.0]                  # not the test's own requests (20-24 Nm)
    assert [(m.counter, m.torque) for m in echo] == [(k, pytest.approx(10.0 + k)) for k in range(5)]
    assert [m.header.stamp for m in echo] == [m.header.stamp for m in h.got['ecs']]
    v = h.diag_until(lambda v, s: True)
    assert v['listen_only'] == 'True' and v['state'] == 'active' and v['published_echo'] == '5'
    assert 'listen-only' in h.got['diag'][-1].status[0].message
    # the echo with sending on would go back to the ECS: refused at configure
    bad = Harness(echo_ecs_request=True)
    try:
        assert bad.node.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert 'echo_ecs_request' in bad.node.last_failure
    finally:
        bad.close()


def test_a_bad_dbc_or_vehicle_file_fails_configure_with_its_name(harness, tmp_path):
    bad = tmp_path / 'broken.dbc'
    bad.write_text('this is not a DBC\n')
    h = harness(dbc_file=str(bad))
    assert h.node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert 'broken.dbc' in h.node.last_failure and h.node.core is None and h.node.bus is None
    with pytest.raises(ParameterError, match='no_such_car.yaml'):
        Harness(autostart=True, vehicle_file=str(tmp_path / 'no_such_car.yaml'))


# --------------------------------------------------------------------------- closed loop on the CAN plant
def _reply(k: int, msg: EngineTorque) -> float:
    if k == HIGH_K:
        return 5000.0
    if k == LOW_K:
        return -5000.0
    return 20.0 + 3.0 * (k % 7) + 0.04


@pytest.fixture(scope='module')
def loop():
    """STEPS ms of the CAN plant (virtual bus, plant-time stamps) <-> the active bridge <-> the test node."""
    graph_util.use_domain('can_bridge_node')
    h = Harness(reply=_reply, autostart=True, receive_stamps='interface', publish_raw=True)
    plant_bus = _vbus(h.channel, preserve=True)
    # the plant stamps its frames on plant time, its t = 0 frames 0.0 -- "no stamp", which the bridge
    # would stamp on arrival (system time, 1.8e9 s after the plant-time frames that follow: the ECS and
    # pedal streams would go back in time and be clamped); 1 ns keeps every frame on plant time
    send = plant_bus.send

    def send_stamped(msg, timeout=None):
        if msg.timestamp == 0:
            msg.timestamp = 1e-9
        return send(msg, timeout)
    plant_bus.send = send_stamped
    plant = CanPlant(plant_bus, default_vehicle(), engine_timer=EcuTimer(2 ** 32 - 800_000, 50.0),
                     wheel_timer=EcuTimer(123_456_789, -30.0), count_offset=(65536 - 1500, 65536 - 50),
                     v0=1.5, a0=1.0, keep_edges=True, profile=tip_in(t0=1.0, duration=STEPS / 1000 + 1))
    node = h.node
    try:
        plant.start()
        for _ in range(STEPS):
            # every ECS sample is answered before the plant goes on (the reply is applied at the next period)
            h.spin_until(lambda: node.counters['requests_sent'] == plant.counters['ecs_periods'], 10,
                         'the bridge to send the reply')
            plant.step()
            h.executor.spin_once(timeout_sec=0)
        n_batches = STEPS // 10
        h.spin_until(lambda: len(h.got['engine']) == len(h.got['wheel']) == n_batches
                     and len(h.got['ecs']) == len(h.got['pedal']) == STEPS // 10 + 1
                     and node.counters['requests_sent'] == STEPS // 10 + 1, 20, 'every message')
        plant.drain()
        h.spin_until(lambda: len(h.got['rx']) == node.published['rx'] and len(h.got['tx']) == node.published['tx'])
        sent = [m for m in h.sent() if m.arbitration_id == 0x120]
        level, message, values = node.diagnostics()
        out = {'plant': plant, 'got': h.got, 'replies': list(h.replies), 'sent': sent, 'level': level,
               'message': message, 'values': values, 'counters': dict(node.counters),
               'published': dict(node.published)}
    finally:
        h.close()
        plant_bus.shutdown()
        rclpy.try_shutdown()
    return out


def _angle_error(plant, stamps_ns, teeth, n, col):
    truth = np.array(plant.truth()[1])
    spline = CubicHermiteSpline(truth[:, 0], truth[:, col], truth[:, col + 1])
    t = np.asarray(stamps_ns) * 1e-9
    ok = t > truth[0, 0]
    return (TWO_PI * np.asarray(teeth) / n)[ok] - spline(t[ok]), t[ok]


@pytest.mark.parametrize('sensor, frame, col, teeth, missing', [('engine', 'ENGINE_PULSES', 1, 60, 2),
                                                                 ('wheel', 'WHEEL_PULSES', 3, 48, 0)])
def test_pulses_batched_with_teeth_and_mapped_stamps(loop, sensor, frame, col, teeth, missing):
    msgs = loop['got'][sensor]
    plant = loop['plant']
    assert len(msgs) == STEPS // 10
    assert [m.seq for m in msgs] == list(range(len(msgs)))
    assert all(m.header.frame_id == sensor and (m.teeth, m.missing_teeth) == (teeth, missing)
               and m.timer_resolution == 1e-6 and len(m.edge_stamps_ns) == len(m.edge_teeth) for m in msgs)
    stamps = np.concatenate([np.asarray(m.edge_stamps_ns) for m in msgs])
    tooth = np.concatenate([np.asarray(m.edge_teeth) for m in msgs])
    assert len(stamps) == loop['values'][f'edges_{sensor}'] > (1000 if missing else 100)
    assert np.all(np.diff(stamps) > 0) and np.all(np.diff(tooth) > 0)
    # header: the time up to which the batch's edges are complete: the send tick of the batch's last
    # frame (SensorTimer.tick_ns) -- frames on time here: their receive time (plant time), 10 frames
    # of 1 ms per batch, also for the sparse wheel edges (a frame without a new edge says there was
    # none up to its send tick); at most that receive time, never backwards
    heads = np.array([time_to_ns(m.header.stamp) for m in msgs])
    last_frame = (np.arange(len(msgs)) + 1) * 10_000_000
    assert np.all(np.diff(heads) > 0)
    assert np.all(heads <= last_frame) and np.all(last_frame - heads < 50_000), (last_frame - heads).max()
    for m in msgs:                                   # every edge of a batch lies in its 10 frames
        head = time_to_ns(m.header.stamp)
        assert all(head - 10_500_000 < s <= head for s in m.edge_stamps_ns), m
    # the stamped edges are the frames' latest edges, on the ECU timer mapped onto the receive clock
    true = np.asarray(plant.edges[frame])
    idx = np.clip(np.searchsorted(true, stamps), 1, len(true) - 1)
    err_us = np.minimum(np.abs(true[idx - 1] - stamps), np.abs(true[idx] - stamps)) * 1e-3
    late = stamps > 2_000_000_000
    print(f'\n{sensor}: {len(stamps)} stamped edges, stamp error vs the true edge max {err_us.max():.0f} us, '
          f'after 2 s max {err_us[late].max():.1f} us, p50 {np.median(err_us[late]):.1f} us')
    assert err_us[late].max() < (10.0 if missing else 100.0)
    # the teeth carry the angle: one constant whole-pitch offset from the true shaft angle
    err, t = _angle_error(plant, stamps, tooth, teeth, col)
    pitch = TWO_PI / teeth
    dev = np.abs(err - round(float(np.median(err[t > 1.0])) / pitch) * pitch) / pitch
    assert dev[t > 1.0].max() < 0.1
    v = loop['values']
    assert v[f'decoder_resets_{sensor}'] == 0 and v[f'timer_resets_{sensor}'] == 0
    assert v[f'edges_{sensor}'] == len(stamps) and v[f'queue_overflow_{sensor}'] == 0
    # edge_count: every edge the sensor counted (the unstamped ones too) since the first frame (1 ms),
    # across the EdgeCount wrap (the plant starts 1500 / 50 edges before 65536); the frame sent at k ms
    # counts the edges before k ms
    counts = np.array([m.edge_count for m in msgs])
    np.testing.assert_array_equal(counts, [np.sum(true < t) - np.sum(true < 1_000_000) for t in last_frame])


def test_the_two_pulse_streams_have_independent_timers(loop):
    v = loop['values']
    # ECU timers: engine 50 ppm fast from 2^32 - 0.8 s (wraps at 0.8 s), wheel 30 ppm slow from 123.5 s
    # receive clock minus the unwrapped ECU timer: the engine's carried on across its 32-bit wrap
    assert abs(v['timer_offset_ns_engine'] + (2 ** 32 - 800_000) * 1000) < 1_000_000
    assert abs(v['timer_offset_ns_wheel'] + 123_456_789_000) < 1_000_000
    assert abs(v['timer_drift_ppm_engine'] + 50.0) < 10.0
    assert v['timer_samples_engine'] > v['timer_samples_wheel'] > 100


def test_ecs_samples_and_requests_saturated_on_the_bus(loop):
    plant, got, vehicle = loop['plant'], loop['got'], default_vehicle()
    n = STEPS // 10 + 1
    ecs = got['ecs']
    assert [m.counter for m in ecs] == list(range(n))
    # plant-time stamps (the first frame's 1 ns: the fixture)
    assert [time_to_ns(m.header.stamp) for m in ecs] == [1] + [k * 10_000_000 for k in range(1, n)]
    assert all(m.header.frame_id == 'ecs' and math.isnan(m.engine_speed) for m in ecs)
    assert np.allclose([m.engine_torque for m in ecs], [r[3] for r in plant.ecs_log], atol=0.051)
    replies = loop['replies']
    assert len(replies) == n
    want = [min(max(u, vehicle.u_min), vehicle.T_m_max) for u in replies]
    # the request answering sample k is in force at sample k + 1 (the plant applies it at the next period)
    assert np.allclose([m.torque_request for m in ecs[1:]], want[:-1], atol=0.051)
    assert ecs[HIGH_K + 1].torque_request == pytest.approx(vehicle.T_m_max)
    assert ecs[LOW_K + 1].torque_request == pytest.approx(vehicle.u_min)
    # the frames on the bus: checked by a fresh decoder (CRC, AliveCounter +1 each), saturated, mode 1;
    # the sniffer stamps them on the wall clock of this test-paced loop, where a stall of the machine
    # (170 ms seen on CI) is no silence of the bridge: no re-sync on time, the counters alone judge
    dec = FrameDecoder(load_dbc(), resync_cycles=math.inf)
    frames = [dec.decode(m) for m in loop['sent']]
    assert len(frames) == n and all(f is not None and f.name == 'TORQUE_REQUEST' for f in frames)
    assert sum(dec.counters.values()) == 0 and dec.lost_frames['TORQUE_REQUEST'] == 0
    assert [f.alive_counter for f in frames] == [k % 16 for k in range(n)]
    assert np.allclose([f.signals['TorqueRequest'] for f in frames], want, atol=0.051)
    assert all(vehicle.u_min <= f.signals['TorqueRequest'] <= vehicle.T_m_max for f in frames)
    assert {f.signals['ControllerMode'] for f in frames} == {1}
    assert plant.counters['requests_saturated'] == 0 and plant.counters['frames_rejected'] == 0
    assert plant.counters['requests_applied'] == n - 1
    v = loop['values']
    assert v['requests_saturated'] == 2 and v['requests_encoded'] == n and loop['counters']['requests_sent'] == n


def test_pedal_raw_frames_and_clean_health(loop):
    got, v, n = loop['got'], loop['values'], STEPS // 10 + 1
    pedal = got['pedal']
    assert [m.seq for m in pedal] == list(range(n))
    assert [time_to_ns(m.header.stamp) for m in pedal] == [1] + [k * 10_000_000 for k in range(1, n)]
    values = np.array([m.pedal for m in pedal])
    assert np.all((values >= 0) & (values <= 1)) and values[-1] > values[0]
    assert all(math.isnan(m.acceleration_request) for m in pedal)
    # raw frames: every frame received (2 pulse frames per step, ECS and pedal per period) and every one sent
    assert len(got['rx']) == 2 * STEPS + 2 * n
    assert {m.id for m in got['rx']} == {0x100, 0x101, 0x110, 0x130}
    assert len(got['tx']) == n and [bytes(m.data) for m in got['tx']] == [bytes(f.data) for f in loop['sent']]
    assert all(m.dlc == 8 and not m.is_extended for m in got['rx'] + got['tx'])
    assert all(v[k] == 0 for k in v if k.startswith(('rejected_', 'lost_', 'queue_overflow_')))
    assert v['handler_errors'] == v['bus_errors'] == v['restamped_frames'] == 0
    assert v['stamps_clamped_ecs'] == v['stamps_clamped_pedal'] == 0
    assert loop['counters']['bus_failures'] == loop['counters']['drain_errors'] == 0
    assert v['accepted_ENGINE_PULSES'] == v['accepted_WHEEL_PULSES'] == STEPS
    print(f'\ncan_bridge (in process): {loop["counters"]["wakeups"]} wake-ups for '
          f'{sum(loop["published"].values())} messages; drain p99 {v["drain_p99_ms"]:.3f} ms')


# --------------------------------------------------------------------------- the core's additions (ROS-free)
def test_core_batches_wake_up_and_receive_stamp_policies():
    """CanBridgeCore's batch_frames, on_output and receive_stamps, which the node builds on."""
    from backlash_estimator.can_bridge_core import CanBridgeCore, PulseBatch
    db, vehicle = load_dbc(), default_vehicle()
    enc = FrameEncoder(db)
    frames = [_pulse(enc, 'WHEEL_PULSES', k // 3, 1000 * k + 200, timestamp=1.0 + 1e-3 * k) for k in range(95)]
    woken = []
    single = CanBridgeCore(db, vehicle, now_ns=lambda: 0)
    batched = CanBridgeCore(db, vehicle, now_ns=lambda: 0, batch_frames=10, on_output=woken.append)
    for msg in frames:
        single.on_message_received(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                               is_extended_id=False, timestamp=msg.timestamp))
        batched.on_message_received(msg)
    edges = single.take_edges('wheel')
    batches = batched.take_batches('wheel')
    assert len(batches) == 9 and all(isinstance(b, PulseBatch) and b.frames == 10 for b in batches)
    assert [e for b in batches for e in b.edges] == edges[:len([e for b in batches for e in b.edges])]
    # stamps: the send tick of the batch's last frame (on time here: its receive time; an edge every 3
    # frames, the frames between say there was none), at most that receive time, never backwards
    last_rx = [round((1.0 + 1e-3 * (10 * j + 9)) * 1e9) for j in range(9)]
    assert all(0 <= r - b.stamp_ns < 50_000 for b, r in zip(batches, last_rx)), [b.stamp_ns for b in batches]
    assert [b.edge_count for b in batches] == [(10 * j + 9) // 3 for j in range(9)]    # edges since frame 0
    assert woken == ['wheel'] * 9                                  # once per batch, not per frame
    assert len(batched.chains['wheel'].pending) == 2 and batched.chains['wheel'].frames == 5     # counts 30, 31
    with pytest.raises(RuntimeError, match='take_batches'):
        batched.take_edges('wheel')
    with pytest.raises(RuntimeError, match='take_edges'):
        single.take_batches('wheel')
    ecs = {'TorqueRequest': 1.0, 'EngineTorque': 2.0}
    batched.on_message_received(enc.encode('ECS_TORQUE', ecs, timestamp=1.0))
    assert woken[-1] == 'ecs'
    # receive stamps, one frame per core: 'auto' keeps a stamp on the now_ns clock, seconds late included
    # (a bridge behind the bus reads true old stamps), and restamps a foreign one (a USB adapter's time
    # since its power-up) or one in the future; 'arrival' restamps all, 'interface' keeps all
    now = 1_700_000_000_000_000_000
    stamps = (now * 1e-9 - 0.003, now * 1e-9 - 30.0, 12.5, now * 1e-9 + 1.0, now * 1e-9 - 61.0)
    for policy in ('auto', 'arrival', 'interface'):
        got, restamped = [], 0
        for t in stamps:
            core = CanBridgeCore(db, vehicle, now_ns=lambda: now, receive_stamps=policy)
            core.on_message_received(enc.encode('ECS_TORQUE', ecs, timestamp=t))
            got += [s.stamp_ns for s in core.take_ecs()]
            restamped += core.counters['restamped_frames']
        want = {'auto': [round(t * 1e9) for t in stamps[:2]] + [now] * 3, 'arrival': [now] * 5,
                'interface': [round(t * 1e9) for t in stamps]}[policy]
        assert np.allclose(got, want, atol=1000, rtol=0), policy
        assert restamped == (3 if policy == 'auto' else 0), policy
    # the ECS and pedal streams leave strictly increasing: a stamp at or before the previous one (here the
    # interface's; in 'auto' a restamp between true late stamps) goes 1 us after it, counted as trouble
    core = CanBridgeCore(db, vehicle, now_ns=lambda: now, receive_stamps='interface')
    for k, t in enumerate((10.0, 10.01, 10.005, 10.01, 10.03)):
        core.on_message_received(enc.encode('ECS_TORQUE', ecs, timestamp=t, alive_counter=k))
        core.on_message_received(enc.encode('DRIVER_PEDAL', {'PedalPosition': 10.0}, timestamp=t,
                                            alive_counter=k))
    want = [10_000_000_000, 10_010_000_000, 10_010_001_000, 10_010_002_000, 10_030_000_000]
    assert [s.stamp_ns for s in core.take_ecs()] == want and [s.stamp_ns for s in core.take_pedal()] == want
    values, problems = core.health(now)
    assert values['stamps_clamped_ecs'] == values['stamps_clamped_pedal'] == 2
    assert any('stamps_clamped_ecs' in p for p in problems), problems
    with pytest.raises(ValueError, match='receive_stamps'):
        CanBridgeCore(db, vehicle, receive_stamps='kernel')
    with pytest.raises(ValueError, match='batch_frames'):
        CanBridgeCore(db, vehicle, batch_frames=-1)


# --------------------------------------------------------------------------- bad frames
def _pulse(enc, name, count, edge_us, **kw):
    return enc.encode(name, {'EdgeCount': count % 65536, 'LastEdgeTime': edge_us % 2 ** 32}, **kw)


def test_bad_frames_are_counted_on_diagnostics(harness):
    h = harness(autostart=True, stale_after=0.2)
    enc = h.enc
    t_us = 5_000_000
    for k in range(20):                                        # good wheel frames, one edge each
        t_us += 1000
        h.tx.send(_pulse(enc, 'WHEEL_PULSES', 100 + k, t_us - 300, alive_counter=k % 16))
        time.sleep(0.001)
    last = 19 % 16
    bad = _pulse(enc, 'WHEEL_PULSES', 120, t_us + 700, alive_counter=(last + 1) % 16)
    bad.data[7] ^= 0x5A                                        # bad CRC (twice)
    h.tx.send(bad)
    h.tx.send(bad)
    h.tx.send(_pulse(enc, 'WHEEL_PULSES', 118, t_us - 1300, alive_counter=(last - 2) % 16))   # late: step 14
    h.tx.send(_pulse(enc, 'WHEEL_PULSES', 119, t_us - 300, alive_counter=last))                # repeated
    h.tx.send(_pulse(enc, 'WHEEL_PULSES', 1120, t_us + 700, alive_counter=(last + 1) % 16))    # +1001 edges
    h.tx.send(_pulse(enc, 'WHEEL_PULSES', 120, t_us + 1700, alive_counter=(last + 2) % 16))    # good again
    for k in (0, 1, 3):                                        # ECS frame 2 lost
        h.ecs(k, alive_counter=k)
    h.spin_until(lambda: len(h.got['ecs']) == 3)
    assert [m.counter for m in h.got['ecs']] == [0, 1, 3]
    problems = []

    def counted(v, s):
        problems.append(s.message)
        return (v['rejected_bad_crc'], v['rejected_counter_sequence'], v['rejected_duplicate'],
                v['rejected_edge_jump'], v['lost_ECS_TORQUE']) == ('2', '1', '1', '1', '1')
    v = h.diag_until(counted)
    assert v['lost_WHEEL_PULSES'] == '1' and v['accepted_WHEEL_PULSES'] == '21'   # the rejected one, once
    text = ' '.join(problems)
    for key in ('rejected_bad_crc: +2', 'rejected_counter_sequence: +1', 'rejected_duplicate: +1',
                'rejected_edge_jump: +1', 'lost_ECS_TORQUE: +1'):
        assert key in text, (key, problems)
    assert h.got['diag'][-1].status[0].level in (b'\x01', 1)
    # then silence: every stream stale, reported
    v = h.diag_until(lambda v, s: v['stale_ECS_TORQUE'] == 'True' and re.search('stale .*ECS_TORQUE', s.message))
    assert v['stale_WHEEL_PULSES'] == 'True' and v['stale_ENGINE_PULSES'] == 'True'


# --------------------------------------------------------------------------- bus failures
class _StubBus(can.BusABC):
    """A virtual bus that raises on request: ``fail_recv`` (receive error), ``fail_send``."""

    def __init__(self, channel, **kwargs):
        self.inner = _vbus(channel)
        self.fail_recv = False
        self.fail_send = False
        super().__init__(channel=channel)

    def _recv_internal(self, timeout):
        if self.fail_recv:
            raise can.CanOperationError('controller error (test)')
        return self.inner.recv(timeout), False

    def send(self, msg, timeout=None):
        if self.fail_send:
            raise can.CanOperationError('transmit buffer full (test)')
        self.inner.send(msg, timeout)

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


class _Factory:
    """``can.Bus`` stand-in: opens _StubBus objects, refuses the next ``refuse`` opens, records the times."""

    def __init__(self):
        self.buses: list = []
        self.refuse = 0
        self.attempts: list = []

    def __call__(self, **kwargs):
        self.attempts.append(time.monotonic())
        if self.refuse:
            self.refuse -= 1
            raise OSError(19, 'No such device (test)')
        bus = _StubBus(kwargs['channel'])
        self.buses.append(bus)
        return bus


def test_bus_failures_are_reported_and_the_bus_reopened_with_back_off(harness):
    factory = _Factory()
    h = harness(bus_factory=factory, autostart=True, reconnect_min=0.1, reconnect_max=0.4)
    node = h.node
    h.ecs(0)
    h.spin_until(lambda: len(h.got['ecs']) == 1)
    assert len(_notifier_threads()) == 1

    # a receive error: closed, reported, reopened after 0.1, 0.2, 0.4, 0.4 s (three opens refused)
    factory.refuse = 3
    t0 = time.monotonic()
    factory.buses[-1].fail_recv = True
    v = h.diag_until(lambda v, s: v['bus'] == 'down' and s.level in (b'\x02', 2))
    assert v['bus_failures'] == '1' and 'controller error (test)' in v['last_failure']
    assert 'bus down (receive: CanOperationError: controller error (test)' in h.got['diag'][-1].status[0].message
    h.spin_until(lambda: node.bus_state == 'up', 10, 'the bus reopened')
    gaps = np.diff([t0] + factory.attempts[1:])
    assert len(factory.attempts) == 5 and node.counters['open_failures'] == 3
    assert np.all(gaps[1:] >= np.array([0.2, 0.4, 0.4]) - 0.02) and np.all(gaps[1:] < np.array([0.2, 0.4, 0.4]) + 0.3)
    assert factory.buses[0]._is_shutdown and len(_notifier_threads()) == 1
    h.ecs(1)
    h.spin_until(lambda: len(h.got['ecs']) == 2, what='ECS after the reconnect')
    v = h.diag_until(lambda v, s: v['reconnects'] == '1' and v['bus'] == 'up')

    # a send error
    factory.buses[-1].fail_send = True
    h.request(30.0)
    h.spin_until(lambda: node.counters['bus_failures'] == 2 and node.bus_state == 'up', 10, 'send failure handled')
    assert node.counters['send_errors'] == 1 and 'transmit buffer full' in node.last_failure
    # a bus-off error frame
    h.tx.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8, data=bytes(8),
                          is_extended_id=False))
    h.spin_until(lambda: node.counters['bus_failures'] == 3 and node.bus_state == 'up', 10, 'bus-off handled')
    assert 'bus-off' in node.last_failure and node.counters['reconnects'] == 3
    h.ecs(2)
    h.request(31.0)
    h.spin_until(lambda: len(h.got['ecs']) == 3 and node.counters['requests_sent'] == 1)
    assert all(b._is_shutdown for b in factory.buses[:-1]) and len(_notifier_threads()) == 1
    node.close()
    assert factory.buses[-1]._is_shutdown and _notifier_threads() == [] and node.bus is None


def test_a_bus_missing_at_configure_is_retried(harness):
    factory = _Factory()
    factory.refuse = 2
    h = harness(bus_factory=factory, reconnect_min=0.05, reconnect_max=0.1)
    assert h.node.trigger_configure() == TransitionCallbackReturn.SUCCESS        # the bus is not a config error
    assert h.node.trigger_activate() == TransitionCallbackReturn.SUCCESS
    assert h.node.bus_state == 'down'
    h.request(5.0)
    h.spin_until(lambda: h.node.bus_state == 'up', 5)
    assert h.node.counters['requests_bus_down'] == 1 and h.node.counters['open_failures'] == 2
    h.ecs(0)
    h.spin_until(lambda: len(h.got['ecs']) == 1)
    assert h.node.counters['reconnects'] == 0                  # the first open is not a reconnect


# --------------------------------------------------------------------------- filters, parameters, launch
def test_candump_filters_parsed_and_refused_by_name():
    assert parse_filters([]) == []
    assert parse_filters(['100:7F0', '12345678:1FFFFFFF', ' 7ff:7FF ']) == [
        {'can_id': 0x100, 'can_mask': 0x7F0, 'extended': False},
        {'can_id': 0x12345678, 'can_mask': 0x1FFFFFFF, 'extended': True},
        {'can_id': 0x7FF, 'can_mask': 0x7FF, 'extended': False}]
    for bad, why in (('100', 'expected'), ('xyz:7FF', 'not hexadecimal'), ('800:7FF', '<= 0x7FF'),
                     ('100:FFF', '<= 0x7FF'), ('100~7F0', 'inverted'), ('#FF', 'error'), ('123456789:1', 'expected'),
                     ('', 'expected'), ('1:2:3', 'expected')):
        with pytest.raises(ValueError, match=re.escape(f"'filters'[1] {bad!r}") + '.*' + re.escape(why)):
            parse_filters(['110:7FF', bad])


def test_filters_reach_the_bus(harness):
    h = harness(filters=['110:7FF'], autostart=True)
    h.tx.send(_pulse(h.enc, 'WHEEL_PULSES', 1, 100))
    h.ecs(0)
    h.spin_until(lambda: len(h.got['ecs']) == 1)
    h.spin(0.1)
    dec = h.node.core.decoder
    assert dec.accepted['WHEEL_PULSES'] == 0 and dec.accepted['ECS_TORQUE'] == 1
    with pytest.raises(ValueError, match=re.escape("'filters'[1] 'zz:1'")):
        Harness(filters=['110:7FF', 'zz:1'])
    ok = h.node.set_parameters([Parameter('filters', value=['101:7FF', '1000:7FF'])])[0]
    assert not ok.successful and "'filters'[1]" in ok.reason


def test_parameter_file_holds_the_defaults(domain):
    """config/can_bridge.yaml: every key a parameter of the node, at its default."""
    import yaml
    path = REPO / 'config' / 'can_bridge.yaml'
    params = yaml.safe_load(path.read_text())['/**']['ros__parameters']
    node = CanBridgeNode(cli_args=['--ros-args', '--params-file', str(path)], use_global_arguments=False)
    plain = CanBridgeNode()
    try:
        for key, value in params.items():
            assert node.get_parameter(key).value == value == plain.get_parameter(key).value, key
        declared = set(plain.list_parameters([], 0).names) - {'use_sim_time', 'start_type_description_service',
                                                              'filters'}
        assert declared == set(params), declared ^ set(params)
    finally:
        node.destroy_node()
        plain.destroy_node()


class _Rec:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def test_launch_file_configures_then_activates(monkeypatch):
    """The launch file with stand-ins for launch / launch_ros (not installable here)."""
    names = ('launch', 'launch.actions', 'launch.conditions', 'launch.event_handlers', 'launch.events',
             'launch.substitutions', 'launch_ros', 'launch_ros.actions', 'launch_ros.event_handlers',
             'launch_ros.events', 'launch_ros.events.lifecycle', 'launch_ros.substitutions')
    mods = {n: types.ModuleType(n) for n in names}
    mods['launch'].LaunchDescription = lambda actions: list(actions)
    for mod, attrs in (('launch.actions', ('DeclareLaunchArgument', 'EmitEvent', 'RegisterEventHandler')),
                       ('launch.conditions', ('IfCondition',)), ('launch.event_handlers', ('OnProcessStart',)),
                       ('launch.substitutions', ('LaunchConfiguration', 'PathJoinSubstitution')),
                       ('launch_ros.actions', ('LifecycleNode',)),
                       ('launch_ros.event_handlers', ('OnStateTransition',)),
                       ('launch_ros.events.lifecycle', ('ChangeState',)),
                       ('launch_ros.substitutions', ('FindPackageShare',))):
        for attr in attrs:
            setattr(mods[mod], attr, type(attr, (_Rec,), {}))
    mods['launch.events'].matches_action = lambda action: ('matches', action)
    for n, m in mods.items():
        monkeypatch.setitem(sys.modules, n, m)
    path = REPO / 'src' / 'backlash_estimator' / 'launch' / 'can_bridge.launch.py'
    spec = importlib.util.spec_from_file_location('can_bridge_launch', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    actions = module.generate_launch_description()
    node = [a for a in actions if type(a).__name__ == 'LifecycleNode'][0]
    assert (node.kwargs['package'], node.kwargs['executable'], node.kwargs['name']) == \
        ('backlash_estimator', 'can_bridge', 'can_bridge')
    params = node.kwargs['parameters'][0]
    assert params.args[0][0].args == ('backlash_common',) and list(params.args[0][1:]) == ['config', 'can_bridge.yaml']
    handlers = [a.kwargs['event_handler'] for a in actions if type(a).__name__ == 'RegisterEventHandler']
    configure = [h for h in handlers if type(h).__name__ == 'OnProcessStart'][0]
    activate = [h for h in handlers if type(h).__name__ == 'OnStateTransition'][0]
    assert configure.kwargs['target_action'] is node
    assert configure.kwargs['on_start'][0].kwargs['event'].kwargs['transition_id'] == Transition.TRANSITION_CONFIGURE
    assert (activate.kwargs['start_state'], activate.kwargs['goal_state']) == ('configuring', 'inactive')
    assert activate.kwargs['entities'][0].kwargs['event'].kwargs['transition_id'] == Transition.TRANSITION_ACTIVATE
    assert 'can_bridge = backlash_estimator.nodes.can_bridge:main' in (path.parents[1] / 'setup.py').read_text()


# --------------------------------------------------------------------------- separate processes, remote bus
def _call(test_node, executor, srv_type, name, request, timeout=10.0, resend_after=None):
    """Call a service; ``resend_after`` (s): send the request again when no answer came by then
    (only for an idempotent call: a request sent right after the service was discovered can lose
    its answer while the reply reader is not matched yet; seen once in 30 s here)."""
    client = test_node.create_client(srv_type, name)
    end = time.monotonic() + timeout
    while not client.service_is_ready():
        assert time.monotonic() < end, f'service {name} not available'
        executor.spin_once(timeout_sec=0.05)
    future = client.call_async(request)
    sent = time.monotonic()
    while not future.done():
        assert time.monotonic() < end, f'service {name}: no answer'
        if resend_after is not None and time.monotonic() - sent > resend_after:
            future = client.call_async(request)
            sent = time.monotonic()
        executor.spin_once(timeout_sec=0.05)
    return future.result()


def test_bridge_process_on_a_remote_bus(domain, tmp_path):
    from backlash_common.can_remote import RemoteCanServer
    from powertrain_sim.procstat import cpu_seconds
    server = RemoteCanServer(channel=f'rb-{uuid.uuid4().hex[:6]}', log_file=tmp_path / 'server.log').start()
    port = server.port
    log = open(tmp_path / 'can_bridge.log', 'w')
    proc = subprocess.Popen([sys.executable, '-m', 'backlash_estimator.nodes.can_bridge', '--ros-args',
                             '-p', 'interface:=remote', '-p', f'channel:={server.url}', '-p', 'reconnect_min:=0.2',
                             '-p', 'reconnect_max:=1.0'], stdout=log, stderr=subprocess.STDOUT)
    plant = None
    test = rclpy.create_node('can_bridge_remote_test')
    ex = EventsExecutor()
    ex.add_node(test)
    got = {'engine': [], 'wheel': [], 'ecs': [], 'pedal': [], 'diag': []}
    arrival = {'engine': [], 'wheel': [], 'ecs': []}

    def keep(name):
        def cb(msg):
            if name in arrival:
                arrival[name].append(time.time_ns() - time_to_ns(msg.header.stamp))
            got[name].append(msg)
            if name == 'ecs':
                pub.publish(TorqueRequest(torque=15.0 + (msg.counter % 5), counter=msg.counter))
        return cb
    pub = test.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
    test.create_subscription(PulseEvents, 'powertrain/engine/pulses', keep('engine'), SENSOR_QOS)
    test.create_subscription(PulseEvents, 'powertrain/wheel/pulses', keep('wheel'), SENSOR_QOS)
    test.create_subscription(EngineTorque, 'powertrain/engine/torque', keep('ecs'), SENSOR_QOS)
    test.create_subscription(DriverDemand, 'driver/pedal', keep('pedal'), COMMAND_QOS)
    test.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda m: got['diag'].append(_status_values(m)) if m.status and
                             m.status[0].name.endswith('can_bridge') else None, DIAG_QOS)

    def spin_until(done, timeout, what):
        end = time.monotonic() + timeout
        while not done():
            assert proc.poll() is None, f'the bridge exited: {(tmp_path / "can_bridge.log").read_text()[-3000:]}'
            assert time.monotonic() < end, f'timed out: {what}; last diagnostics {got["diag"][-1:]}'
            ex.spin_once(timeout_sec=0.02)

    def frames_seen():
        return 10 * (len(got['engine']) + len(got['wheel'])) + len(got['ecs']) + len(got['pedal'])
    try:
        # lifecycle through its services, as a lifecycle manager (or `ros2 lifecycle set`) drives it
        state = _call(test, ex, GetState, '/can_bridge/get_state', GetState.Request(), 30.0, resend_after=2.0)
        assert state.current_state.label == 'unconfigured'
        for tid in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            assert _call(test, ex, ChangeState, '/can_bridge/change_state',
                         ChangeState.Request(transition=Transition(id=tid))).success
        assert _call(test, ex, GetState, '/can_bridge/get_state', GetState.Request()).current_state.label == 'active'
        spin_until(lambda: test.count_publishers('powertrain/engine/torque') == 1, 10, 'matching')
        spin_until(lambda: pub.get_subscription_count() >= 1, 10, 'the bridge subscribed to the requests')

        # the CAN plant as a third process, in real time: the nominal load (2 pulse frames/ms, ECS and pedal/10 ms)
        seconds = 8.0
        plant = subprocess.Popen([sys.executable, '-m', 'powertrain_sim.can_plant', '--interface', 'remote',
                                  '--channel', server.url, '--seconds', str(seconds), '--scenario', 'tip_in'],
                                 stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        spin_until(lambda: len(got['ecs']) >= 150, 30, 'the plant running')
        cpu0, n0, t0 = cpu_seconds(proc.pid), frames_seen(), time.monotonic()
        spin_until(lambda: time.monotonic() - t0 >= 4.0, 10, '4 s of load')
        cpu1, n1 = cpu_seconds(proc.pid), frames_seen()
        us_per_frame = (cpu1 - cpu0) / (n1 - n0) * 1e6
        spin_until(lambda: plant.poll() is not None, 30, 'the plant to end')
        out = plant.stdout.read()
        assert plant.returncode == 0, out
        applied = int(re.search(r'requests_applied (\d+)', out).group(1))
        received = int(re.search(r'requests_received (\d+)', out).group(1))
        rejected = int(re.search(r'frames_rejected (\d+)', out).group(1))
        ecs_sent = int(re.search(r'sent_ECS_TORQUE (\d+)', out).group(1))
        spin_until(lambda: len(got['ecs']) >= ecs_sent, 10, 'every ECS sample')
        # every reply the test published is put on the bus (the bridge's count, once its diagnostics catch up)
        spin_until(lambda: got['diag'] and int(got['diag'][-1]['requests_encoded']) >= ecs_sent, 10,
                   'every reply encoded')
        v = got['diag'][-1]
        lat = {k: np.array(a[len(a) // 4:]) * 1e-6 for k, a in arrival.items()}
        print(f'\ncan_bridge process (remote bus, nominal load): {us_per_frame:.1f} us CPU per frame '
              f'({(cpu1 - cpu0) / 4.0:.3f} core, {(n1 - n0) / 4.0:.0f} frames/s); frame -> subscriber latency '
              + ', '.join(f'{k} p50 {np.percentile(a, 50):.2f} ms p99 {np.percentile(a, 99):.2f} ms'
                          for k, a in lat.items())
              + f'; in the node (receive stamp -> publish) pulses p50 {float(v["pulses_latency_ms_p50"]):.2f} p99 '
              f'{float(v["pulses_latency_ms_p99"]):.2f} ms, ECS p50 {float(v["ecs_latency_ms_p50"]):.2f} p99 '
              f'{float(v["ecs_latency_ms_p99"]):.2f} ms; process CPU per frame since activation '
              f'{float(v["cpu_us_per_frame"]):.1f} us; {v["wakeups"]} wake-ups for {v["frames_received"]} frames; '
              f'drain p99 {float(v["drain_p99_ms"]):.2f} ms; requests received {received}, applied in the next '
              f'ECS period {applied}, of {ecs_sent}')
        assert ecs_sent == int(seconds * 100) + 1 and len(got['ecs']) == ecs_sent
        assert [m.counter for m in got['ecs']] == list(range(ecs_sent))
        # the closed loop across three processes: every reply goes through DDS and the bridge onto the bus, and
        # reaches the plant as a valid frame (but those still in flight when it stopped: on a machine that
        # leaves the loop seconds behind, seconds of them). How many come, and how many within the next ECS
        # period, are timing figures, the HIL benchmark's (BENCHMARKS.md); on the 2-core VM the latter was
        # 67 % and 74 % in two CI runs of this test (which asserted 75 % then)
        assert int(v['requests_encoded']) == ecs_sent and v['requests_refused'] == '0'
        assert rejected == 0 and 0 < applied <= received <= ecs_sent
        assert len(got['engine']) >= seconds * 100 - 1 and len(got['pedal']) == ecs_sent
        assert v['rejected_bad_crc'] == '0' and v['restamped_frames'] == '0' and v['bus'] == 'up'
        assert np.percentile(lat['ecs'], 50) < 20.0
        assert us_per_frame < 500.0

        # the server vanishes: reported; it comes back on the same port: the bridge reconnects
        server.stop()
        spin_until(lambda: got['diag'] and got['diag'][-1]['bus'] == 'down', 15, 'the failure reported')
        assert int(got['diag'][-1]['bus_failures']) >= 1
        time.sleep(1.0)
        server = RemoteCanServer(channel=server.channel, port=port, log_file=tmp_path / 'server2.log').start()
        spin_until(lambda: got['diag'][-1]['bus'] == 'up' and int(got['diag'][-1]['reconnects']) >= 1, 20,
                   'the reconnect')
        n_ecs = len(got['ecs'])
        bus = can.Bus(interface='remote', channel=server.url)
        try:
            enc = FrameEncoder(load_dbc())
            for k in range(5):
                bus.send(enc.encode('ECS_TORQUE', {'TorqueRequest': 7.0, 'EngineTorque': 6.0}))
                time.sleep(0.01)
            spin_until(lambda: len(got['ecs']) == n_ecs + 5, 10, 'ECS after the reconnect')
        finally:
            bus.shutdown()

        # SIGINT: a clean exit
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=15) == 0
        text = (tmp_path / 'can_bridge.log').read_text()
        assert 'Traceback' not in text and 'shutdown watchdog' not in text, text[-3000:]
        assert 'reopened (reconnect 1)' in text
    finally:
        for p in (proc, plant):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(timeout=10)
        log.close()
        server.stop()
        ex.shutdown()
        test.destroy_node()
