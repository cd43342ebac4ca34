"""Integration: the in-vehicle nodes on real time, real stamps and untrusted inputs (issue 9).

- a stamp far in the future on ``driver/pedal`` must not make the arbiter
  drop every later pedal;
- absurd torque requests (NaN, +-1e300) must never reach the estimators'
  models;
- the real-time closed loop (``sim_closed_loop_realtime.yaml``) with the size
  estimator, the state estimator and a prefilter killed in turn: the arbiter
  falls back within one control period, names the input that is gone on
  ``/diagnostics``, stays on the fallback until it is back, and every request
  stays within the vehicle's limits; the plant keeps its clock;
- the same loop composed (the in-vehicle nodes in one process).

The real-time tests check behaviour, not speed (the figures are in
``make bench``): they hold on a loaded machine too.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

rclpy = pytest.importorskip('rclpy')
from backlash_msgs.msg import (AngleEstimates, BacklashSize, ControllerStatus, DriverDemand,  # noqa: E402
                               EngineTorque, PowertrainStates, TorqueRequest)
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS, ns_to_time, time_to_ns  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402
from powertrain_sim.graph import GraphSpec, NodeSpec, load_graph  # noqa: E402
from powertrain_sim.run_graph import GraphRunner, node_command  # noqa: E402

from graph_util import domain_fixture, log_tails, use_domain  # noqa: E402

domain = domain_fixture('realtime_graph')
PERIOD_NS = 10_000_000
STALE_AFTER_NS = 15_000_000  # config/arbiter.yaml stale_after


def _diag_of(diag: list, name: str) -> list:
    """(level, message, values) of every /diagnostics status of node ``name``, in order."""
    out = []
    for arr in diag:
        for st in arr.status:
            if st.name.split('/')[-1] == name:
                out.append((st.level[0] if isinstance(st.level, bytes) else int(st.level), st.message,
                            {kv.key: kv.value for kv in st.values}))
    return out


def _spin_for(executor, seconds: float, until=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=0.01)
        if until is not None and until():
            return


def _events_executor(node):
    from backlash_common.ros import make_executor
    ex = make_executor('events')
    ex.add_node(node)
    return ex


def _one_node(name: str, package: str, executable: str, params: list, parameters: dict) -> GraphSpec:
    return GraphSpec(name, '', [NodeSpec(name, package, executable, params, parameters)], None)


# ------------------------------------------------------------------ pedal stamps
def test_future_stamped_pedal_does_not_block_later_pedals(domain, tmp_path):
    """Full pedal, one pedal stamped an hour ahead, then released: a_ref follows the release."""
    arbiter_params = load_graph('sim_closed_loop_realtime.yaml').nodes[-1].params
    spec = _one_node('arbiter', 'backlash_controller', 'arbiter', arbiter_params, {'controller': 'industrial'})
    node = rclpy.create_node('test_driver')
    status, diag = [], []
    node.create_subscription(ControllerStatus, 'control/status', status.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    pub_tick = node.create_publisher(EngineTorque, 'powertrain/engine/torque', SENSOR_QOS)
    pub_pedal = node.create_publisher(DriverDemand, 'driver/pedal', COMMAND_QOS)
    state = {'k': 0, 'pedal': 1.0, 'future': False}

    def tick():
        now = time.time_ns()
        k = state['k']
        pedal = DriverDemand(pedal=state['pedal'], acceleration_request=math.nan, seq=k)
        pedal.header.stamp = ns_to_time(now + 3600 * 10**9 if state['future'] else now)
        state['future'] = False
        pub_pedal.publish(pedal)
        msg = EngineTorque(counter=k, torque_request=0.0, engine_torque=0.0, engine_speed=math.nan)
        msg.header.stamp = ns_to_time(now)
        pub_tick.publish(msg)
        state['k'] = k + 1

    ex = _events_executor(node)
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        _spin_for(ex, 20.0, until=lambda: node.count_subscribers('driver/pedal') > 0
                  and node.count_publishers('control/status') > 0)
        _spin_for(ex, 1.5)
        timer = node.create_timer(0.01, tick)
        _spin_for(ex, 2.0)
        n_full = len(status)
        state['future'] = True          # one pedal from the far future (still full pedal)
        _spin_for(ex, 0.5)
        state['pedal'] = 0.0            # the driver releases
        _spin_for(ex, 2.0)
        timer.cancel()
        _spin_for(ex, 1.5)
        assert runner.poll() is None, log_tails(tmp_path, {'arbiter': 1})
        runner.stop()
    a_ref = np.array([s.a_ref for s in status])
    assert n_full > 50 and np.all(np.isclose(a_ref[n_full // 2:n_full], 3.0)), 'full pedal: a_ref 3.0'
    assert np.isclose(a_ref[-1], -1.0), 'the release is followed (not stuck at full pedal)'
    last = _diag_of(diag, 'arbiter')[-1]
    assert last[2]['pedal_stamp_future'] == '1'
    assert last[0] == 1 and 'stamps rejected' in last[1]
    node.destroy_node()


# ------------------------------------------------------------------ torque requests into the models
def _angle_batches(k: int, omega_l: float, i_gear: float):
    """The k-th 10 ms batch of both angle streams, 1 kHz samples, steady motion at omega_l."""
    t = (np.arange(1, 11) + 10 * k) * 1_000_000 + 10**9    # from t = 1 s on
    ts = t * 1e-9
    out = []
    for name, w in (('engine', omega_l * i_gear), ('wheel', omega_l)):
        m = AngleEstimates(seq=k, stamps_ns=t, theta=w * ts, omega=np.full(10, w), accel=np.zeros(10),
                           stale=[False] * 10, edges_used=100 + k, time_since_edge=0.0)
        m.header.stamp = ns_to_time(int(t[-1]))
        m.header.frame_id = name
        out.append((name, m))
    return out


def test_estimators_never_feed_absurd_torque_requests_to_their_models(domain, tmp_path):
    """NaN and +-1e300 requests are rejected and counted; theta_d and alpha_hat stay physical."""
    v = default_vehicle()
    est = load_graph('sim_estimation.yaml').nodes[-1].params
    spec = GraphSpec('estimators', '', [
        NodeSpec('size_estimator', 'backlash_estimator', 'size_estimator', est, {'use_sim_time': False}),
        NodeSpec('state_estimator', 'backlash_estimator', 'state_estimator', est,
                 {'use_sim_time': False, 'wait_for_size': False})], None)
    node = rclpy.create_node('test_feeder')
    states, sizes, diag = [], [], []
    node.create_subscription(PowertrainStates, 'estimation/powertrain/state', states.append, SENSOR_QOS)
    node.create_subscription(BacklashSize, 'estimation/backlash/size', sizes.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    pubs = {s: node.create_publisher(AngleEstimates, f'estimation/{s}/angle', SENSOR_QOS)
            for s in ('engine', 'wheel')}
    pub_u = node.create_publisher(TorqueRequest, 'powertrain/torque_request', COMMAND_QOS)
    bad = {30: math.nan, 40: 1e300, 50: -1e300, 60: v.T_m_max + 10.0}
    ex = _events_executor(node)
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        _spin_for(ex, 20.0, until=lambda: node.count_subscribers('estimation/engine/angle') >= 2
                  and node.count_subscribers('powertrain/torque_request') >= 2
                  and node.count_publishers('estimation/powertrain/state') >= 1)
        _spin_for(ex, 1.5)
        # feed 1.5 s as fast as the nodes take it (stamps from t = 1 s: the node clock is far ahead)
        for k in range(150):
            u = TorqueRequest(torque=bad.get(k, 20.0), counter=k)
            u.header.stamp = ns_to_time(10**9 + k * PERIOD_NS)
            pub_u.publish(u)
            for name, m in _angle_batches(k, 15.0, v.i):
                pubs[name].publish(m)
            _spin_for(ex, 0.005)
        _spin_for(ex, 3.0)
        runner.stop()
        assert runner.exit_code() == 0, log_tails(tmp_path, runner.codes)
    td = np.concatenate([np.asarray(m.theta_d) for m in states])
    xs = np.concatenate([np.asarray(m.x) for m in states])
    assert len(td) > 1000 and np.all(np.isfinite(xs))
    assert np.max(np.abs(td)) < 0.5, 'theta_d stays a physical twist (1e300 would drive it to 1e280)'
    assert all(math.isfinite(m.alpha_hat) and 0 < m.alpha_hat < 0.5 for m in sizes)
    for name in ('size_estimator', 'state_estimator'):
        level, message, values = _diag_of(diag, name)[-1]
        assert values['requests_rejected_nonfinite'] == '1', name
        assert values['requests_rejected_out_of_range'] == '2', name
        assert values['requests_clamped'] == '1', name
        assert level == 1 and 'requests_rejected' in message, name
    node.destroy_node()


# ------------------------------------------------------------------ the real-time loop, losing nodes
class LoopWatch:
    """Status, requests, ticks (with arrival wall time), size and state stamps, diagnostics."""

    def __init__(self, node):
        self.status, self.requests, self.ticks, self.size, self.state, self.diag = [], [], [], [], [], []
        node.create_subscription(ControllerStatus, 'control/status', self.status.append, SENSOR_QOS)
        node.create_subscription(TorqueRequest, 'powertrain/torque_request', self.requests.append, SENSOR_QOS)
        node.create_subscription(EngineTorque, 'powertrain/engine/torque',
                                 lambda m: self.ticks.append((m.counter, time_to_ns(m.header.stamp),
                                                              time.monotonic())), SENSOR_QOS)
        node.create_subscription(BacklashSize, 'estimation/backlash/size',
                                 lambda m: self.size.append(time_to_ns(m.header.stamp)), SENSOR_QOS)
        node.create_subscription(PowertrainStates, 'estimation/powertrain/state',
                                 lambda m: self.state.append(int(m.stamps_ns[-1])), SENSOR_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self.diag.append, DIAG_QOS)

    def sim_t(self) -> float:
        """Simulated time of the latest tick seen (s): late when this process is (see wall_t)."""
        if not self.ticks:
            return 0.0
        c, s, _ = self.ticks[-1]
        return c * 0.01

    def wall_t(self) -> float:
        """The plant's simulated time now by the wall clock (s), 0 before the first tick.

        The real-time plant stamps sample k at its epoch + k periods
        (``stamps: wall``), so the wall clock tells where it is even when this
        process, below the graph's real-time nodes on a saturated machine,
        reads the ticks seconds late (measured: 6 s on the VM of 2026-12-24).
        """
        if not self.ticks:
            return 0.0
        c, s, _ = self.ticks[0]
        return (time.time_ns() - (s - c * PERIOD_NS)) * 1e-9

    def rows(self):
        return [(time_to_ns(m.header.stamp), m.controller, m.fallback, m.decision) for m in self.status]


def _start_again(runner: GraphRunner, spec: GraphSpec, name: str, tmp_path) -> None:
    """Start node ``name`` of the graph again in a new process (as the runner did)."""
    node = next(n for n in spec.nodes if n.name == name)
    inline = None
    if node.parameters:
        inline = tmp_path / f'{name}_again.yaml'
        inline.write_text(yaml.safe_dump({'/**': {'ros__parameters': node.parameters}}))
    runner._spawn(name, node_command(node, spec.namespace, inline), restart=True)  # log appended


def _first_fallback_after(rows, t_ns: int):
    return next((r for r in rows if r[0] > t_ns and r[2]), None)


class LoopNeverStarted(AssertionError):
    """The plant published no tick: the graph's DDS discovery did not complete."""


def _lq_back(rows, t_ns: int) -> bool:
    return any(r[1] == 'lq' and not r[2] for r in rows if r[0] > t_ns)


def _run_losing_estimators(spec: GraphSpec, log_dir):
    """One run of the lossy schedule: (watch, kills, ticks in the last 2 wall s).

    The schedule follows the loop, not fixed times, where a slow machine
    needs longer: the size estimator is killed at 10 s if the configured law
    has run by then, else 1 s after it first does (at 30 s at the latest); the
    state estimator 1 s after the law came back on the restarted size
    estimator (at 40 s at the latest);
    the engine prefilter 4 s later; the run ends 4 s after that.
    """
    node = rclpy.create_node('test_loop_watch')
    w = LoopWatch(node)
    ex = _events_executor(node)
    kills = {}
    try:
        with GraphRunner(spec, echo=False, log_dir=log_dir) as runner:
            def at(t, until=None):
                """Spin until the plant is at ``t`` s by the wall clock (or ``until()`` holds)."""
                end = time.monotonic() + 120
                while (w.wall_t() < t and time.monotonic() < end
                       and runner.poll() in (None, 'size_estimator', 'state_estimator', 'engine_prefilter')):
                    ex.spin_once(timeout_sec=0.01)
                    if until is not None and until():
                        return
                if not w.ticks:
                    raise LoopNeverStarted('no tick from the plant in 120 s' + log_tails(log_dir, runner.codes))
                assert w.wall_t() >= t, f'the loop did not reach {t} s' + log_tails(log_dir, runner.codes)

            # kill times on the wall clock the plant stamps with, not the last tick seen (read late here)
            def kill(name):
                kills[name] = (time.time_ns(), time.monotonic())
                runner.procs[name].send_signal(signal.SIGKILL)
                runner.procs[name].wait(timeout=10)
                runner.codes.pop(name, None)

            seen = {'n': 0}

            def lq_since(key=None) -> bool:
                """The configured law ran (after the kill ``key``; the status messages read since the last call)."""
                new, seen['n'] = w.status[seen['n']:], len(w.status)
                t0 = kills[key][0] if key else 0
                return any(m.controller == 'lq' and not m.fallback and time_to_ns(m.header.stamp) > t0 for m in new)

            # the size estimator is killed at 10 s once the law has run on the estimates, else 1 s after it
            # first does (under a 1-core CPU quota it had not by 10 s: nothing to fall back from)
            at(10.0)
            if not lq_since():
                at(30.0, until=lq_since)
                at(w.wall_t() + 1.0)
            kill('size_estimator')
            at(14.0)
            _start_again(runner, spec, 'size_estimator', tmp_path=log_dir)
            kills['size_again'] = (time.time_ns(), time.monotonic())
            # a process start took 5-10 s on a slow, loaded machine; the law needs recover_time of good inputs
            at(40.0, until=lambda: lq_since('size_again'))
            at(w.wall_t() + 1.0)
            kill('state_estimator')
            at(w.wall_t() + 4.0)
            kill('engine_prefilter')
            at(w.wall_t() + 4.0)
            # read what is still queued here before the graph stops (at most 60 s)
            _spin_for(ex, 60.0, until=lambda: w.sim_t() >= w.wall_t() - 0.1)
            runner.stop()
            _spin_for(ex, 1.0)
    finally:
        node.destroy_node()
    return w, kills


def _why_no_lq(w: LoopWatch, t0: int, t1: int, log_dir) -> str:
    """What the arbiter decided between t0 and t1 (ns), for a failure message."""
    rows = [r for r in w.rows() if t0 < r[0] < t1]
    decisions = [(round((r[0] - t0) * 1e-9, 3), r[1], r[3]) for r in rows if r[3]]
    sizes = [s for s in w.size if t0 < s < t1]
    log = log_dir / 'size_estimator.log'
    tail = log.read_text().splitlines()[-15:] if log.exists() else []
    return (f'\n{len(rows)} periods, {sum(1 for r in rows if r[2])} on the fallback; '
            f'{len(sizes)} size estimates, the first {round((sizes[0] - t0) * 1e-9, 3) if sizes else None} s '
            f'after the restart; decisions (s after the restart, law, decision), the last 12: {decisions[-12:]}'
            + ('\nthe restarted size estimator\'s log:\n' + '\n'.join(tail) if tail else ''))


def _assert_switch_names(rows, fb, last_ns: int, topic: str) -> None:
    """The switch that put the arbiter on the fallback ``fb`` names the lost input ``topic``.

    Unless the arbiter was on the fallback already when the input's last message came (a loaded CI
    machine can stall the loop past input_timeout just before the kill: measured once for the state
    estimator, once for the size estimator in a full CI run on 2026-12-24, where the first fallback
    period after the last size estimate carried no decision); the decision is written at switches
    only, so then /diagnostics names it (the caller asserts that). The switch may also come from
    another input, late at that same moment on a loaded machine (measured once in CI: 'input gone:
    estimation/backlash/size (20 ms old)' 10 ms after the last state estimate, before the state was
    stale_after old).
    """
    began = next((r for r in reversed(rows) if r[0] <= fb[0] and '-> industrial' in r[3]), None)
    assert began is not None, ('no switch to the fallback before', fb)
    overdue = began[0] - last_ns > STALE_AFTER_NS
    if began[0] > last_ns and (overdue or 'input gone' not in began[3]):
        assert topic in began[3], began
    elif began[0] > last_ns:
        print('another input went first, before', topic, 'was overdue:', began)
    else:
        recent = [r for r in rows if r[3] and last_ns - 10**9 < r[0] <= fb[0]]
        print('already on the fallback when', topic, 'stopped:', began, recent)


def test_realtime_loop_falls_back_when_an_estimator_is_lost(domain, tmp_path):
    """Kill the size estimator (and start it again), then the state estimator, then a prefilter."""
    v = default_vehicle()
    seconds = 56.0
    spec = load_graph('sim_closed_loop_realtime.yaml', {
        'plant': {'duration': seconds, 'start_delay': 2.0},
        'scenario': {'seconds': seconds},
        'arbiter': {'min_traverses': 0},
        # the restarted estimator continues from its persisted alpha_hat (as in the car): on a slow
        # machine a restart from the initial guess had not learnt a plausible one within 10 s
        'size_estimator': {'state_file': str(tmp_path / 'size_state.json'), 'state_period': 0.5}})
    try:
        w, kills = _run_losing_estimators(spec, tmp_path)
    except LoopNeverStarted as e:
        # seen once in a full CI run (2026-12-24): the plant logged 'plant ready' and never saw its
        # subscribers matched in 120 s; never in a run on its own. Once more on the block's next domain
        print(f'the loop never started ({e}); once more on another DDS domain')
        use_domain('realtime_graph')
        (tmp_path / 'again').mkdir()
        spec = load_graph('sim_closed_loop_realtime.yaml', {
            'plant': {'duration': seconds, 'start_delay': 2.0}, 'scenario': {'seconds': seconds},
            'arbiter': {'min_traverses': 0},
            'size_estimator': {'state_file': str(tmp_path / 'again' / 'size_state.json'), 'state_period': 0.5}})
        tmp_path = tmp_path / 'again'
        w, kills = _run_losing_estimators(spec, tmp_path)
    rows = w.rows()
    assert rows, log_tails(tmp_path, {'arbiter': 1})
    u = np.array([m.torque for m in w.requests])
    assert np.all((u >= v.u_min) & (u <= v.T_m_max)), 'every request within [u_min, T_m_max]'
    # before the first kill the configured law ran on the estimates
    t_kill = kills['size_estimator'][0]
    assert any(r[1] == 'lq' and not r[2] for r in rows if r[0] < t_kill)
    # size estimator gone: fallback within one period of the first missing estimate
    last_size = max(s for s in w.size if s <= t_kill + PERIOD_NS)
    fb = _first_fallback_after(rows, last_size)
    assert fb is not None and fb[0] - last_size <= 2 * PERIOD_NS, (fb, last_size)
    _assert_switch_names(rows, fb, last_size, 'estimation/backlash/size')
    # ... and stays there until it is back
    t_again = kills['size_again'][0]
    assert all(r[2] for r in rows if fb[0] <= r[0] <= t_again), 'no return to lq while alpha_hat is gone'
    # /diagnostics named the lost input while it was gone
    arb = _diag_of(w.diag, 'arbiter')
    assert any('estimation/backlash/size' in msg and level >= 1 for level, msg, _ in arb)
    # back: lq again (after recover_time and its traverses)
    t_state = kills['state_estimator'][0]
    assert any(r[1] == 'lq' and not r[2] for r in rows if t_again < r[0] < t_state), \
        'the configured law returns once the size estimate is back' + _why_no_lq(w, t_again, t_state, tmp_path)
    # state estimator gone: fallback within one period, named
    last_state = max(s for s in w.state if s <= t_state + PERIOD_NS)
    fb = _first_fallback_after(rows, last_state)
    assert fb is not None and fb[0] - last_state <= 2 * PERIOD_NS, (fb, last_state)
    _assert_switch_names(rows, fb, last_state, 'estimation/powertrain/state')
    assert any('estimation/powertrain/state' in msg for _, msg, _ in arb)
    assert all(r[2] for r in rows if r[0] > fb[0]), 'on the fallback for the rest of the run'
    # the real-time plant kept its clock with its inputs gone (a plant that waited for the requests of a
    # dead arbiter input would fall behind for the rest of the run): simulated / wall time and its largest
    # lag behind the wall clock, from its /diagnostics. Measured on the VM of 2026-12-24: factor 0.9997
    # in every run; lag p99 5.7-20 ms, max 15-335 ms in runs here, p99 401 ms, max 660 ms in one full CI
    # run (machine stalls: how long the plant lags is a real-time figure, the benchmark's)
    plant = _diag_of(w.diag, 'plant')[-1][2]
    print('plant:', {k: plant[k] for k in ('realtime_factor', 'lag_ms_p50', 'lag_ms_p99', 'lag_ms_max', 'sim_time')})
    assert float(plant['sim_time']) > 20.0 and abs(float(plant['realtime_factor']) - 1.0) < 0.05, plant
    assert float(plant['lag_ms_max']) < 5000.0, plant
    # the engine prefilter gone too: the size estimator (restarted) stops, named
    t_pf = kills['engine_prefilter'][0]
    later = [msg for level, msg, vals in arb if 'estimation/backlash/size' in msg]
    assert later, 'the size estimate stopped with its engine angle input'
    assert max(s for s in w.size) < t_pf + 3 * PERIOD_NS


def test_composed_realtime_loop(domain, tmp_path):
    """The in-vehicle nodes in one process: the loop runs, lq takes over, every tick is answered."""
    seconds = 12.0
    spec = load_graph('sim_closed_loop_realtime.yaml', {
        'plant': {'duration': seconds, 'start_delay': 2.0},
        'scenario': {'seconds': seconds}, 'arbiter': {'min_traverses': 0}})
    node = rclpy.create_node('test_composed_watch')
    w = LoopWatch(node)
    ex = _events_executor(node)
    with GraphRunner(spec, echo=False, log_dir=tmp_path, composed=True) as runner:
        assert sorted(runner.procs) == ['plant', 'scenario', 'vehicle']
        end = time.monotonic() + 120
        exited = None
        while exited is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.01)
            exited = runner.poll()
        _spin_for(ex, 1.0)
        assert exited == 'plant', log_tails(tmp_path, runner.codes)
        runner.stop()
        assert runner.exit_code() == 0, log_tails(tmp_path, runner.codes)
    answered = {m.counter for m in w.requests}
    first = min(answered)
    missing = [c for c, _, _ in w.ticks[:-1] if c >= first and c not in answered]
    assert not missing, f'{len(missing)} ticks without a request'
    rows = w.rows()
    # lq took over (a graph whose estimates never reach the arbiter gives none). How long it held is a
    # real-time share (stale inputs send the arbiter to the fallback within a period): > 50 % of the
    # periods on the quick VM, 21 % (256 of 1 200) in a full test run on the VM of 2026-12-23, 3x slower
    n_lq = sum(1 for r in rows if r[1] == 'lq')
    print(f'\nlq in {n_lq} of {len(rows)} control periods')
    assert n_lq >= 50
    names = {n for arr in w.diag for n in (st.name.split('/')[-1] for st in arr.status)}
    assert {'engine_prefilter', 'wheel_prefilter', 'size_estimator', 'state_estimator', 'arbiter'} <= names
    node.destroy_node()


def test_demo_realtime_prints_the_realtime_figures(domain, tmp_path):
    """``demo --realtime``: the manoeuvre table, then the real-time figures, also in summary.json."""
    from powertrain_sim.run_graph import graph_env
    out = tmp_path / 'demo'
    env = graph_env({'ROS_DOMAIN_ID': os.environ['ROS_DOMAIN_ID']})
    res = subprocess.run([sys.executable, '-m', 'backlash_controller.demo', '--realtime', '--seconds', '10',
                          '--out', str(out)], capture_output=True, text=True, timeout=240, env=env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-8000:]    # the nodes' log tails on a failure
    assert 'Per manoeuvre' in res.stdout and 'Real time' in res.stdout
    assert 'ECS sample -> torque request: p50' in res.stdout
    summary = json.loads((out / 'summary.json').read_text())
    rt = summary['realtime']
    assert summary['mode'] == 'realtime'
    assert set(rt['cpu_cores']) >= {'plant', 'engine_prefilter', 'wheel_prefilter', 'size_estimator',
                                    'state_estimator', 'arbiter'}
    assert rt['cpu_cores_vehicle'] == pytest.approx(sum(
        rt['cpu_cores'][n] for n in ('engine_prefilter', 'wheel_prefilter', 'size_estimator',
                                     'state_estimator', 'arbiter')))
    # the figures add up; how many samples the loop answered is a real-time share (an arbiter behind
    # its ticks answers the latest), for the benchmark, not this test
    assert rt['ecs_samples'] > 300 and rt['requests_answered'] > 0
    assert rt['requests_answered'] + rt['requests_missing'] == rt['ecs_samples']
    assert 0 < rt['request_latency_p50_ms'] <= rt['request_latency_p99_ms']
    # the truth was recorded on simulated time (the stamps' epoch taken off)
    assert summary['truth_samples'] >= 9000 and summary['manoeuvres'][0]['t0'] == pytest.approx(1.0)
