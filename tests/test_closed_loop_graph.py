"""Integration: the whole closed loop (thesis Fig. 5.1) as separate processes.

config/graphs/sim_closed_loop.yaml: plant (lockstep), scenario (pedal),
two pulse_prefilter processes, size_estimator, state_estimator and the
arbiter running lq (the shipped law) on estimated states -- 7 processes --
for 8 simulated seconds of tip-ins and tip-outs. The test listens and checks that
every ECS tick got its torque request, the requests stay within the
limits, the arbiter ran the configured law on the estimates (after the
start-up fallback), changed mode in the manoeuvres, and that the car did
what the pedal asked. (With switching_mod, which creeps onto the contact on
the drive's first tip-out -- 0.44 s in the gap mode on the core -- the graph's
timing sometimes left that tip-out in the gap mode: once for good, before
the arbiter's gap-mode timeout; since then up to 0.6 s, and the car was then
0.2-0.3 m/s^2 off a_ref at the ends of the next segments.)
"""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from backlash_msgs.msg import ControllerStatus, EngineTorque, PlantTruth, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from powertrain_sim.graph import load_graph  # noqa: E402
from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS, drain, time_to_ns  # noqa: E402
from powertrain_sim.run_graph import GraphRunner  # noqa: E402

from graph_util import domain_fixture, log_tails  # noqa: E402
from powertrain_sim.scenarios import make_profile  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402

SECONDS = 8.0


domain = domain_fixture('closed_loop_graph')


def test_closed_loop_graph(domain, tmp_path):
    node = rclpy.create_node('test_closed_loop_collector')
    status, requests, ticks, truth, diag = [], [], [], [], []
    node.create_subscription(ControllerStatus, 'control/status', status.append, COMMAND_QOS)
    node.create_subscription(TorqueRequest, 'powertrain/torque_request', requests.append, COMMAND_QOS)
    node.create_subscription(EngineTorque, 'powertrain/engine/torque', ticks.append, SENSOR_QOS)
    node.create_subscription(PlantTruth, 'sim/truth', truth.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    wait = load_graph('sim_closed_loop.yaml').nodes[0].parameters['wait_topics']
    spec = load_graph('sim_closed_loop.yaml', {
        # the plant starts once this collector is subscribed too
        'plant': {'duration': SECONDS, 'start_delay': 2.0,
                  'wait_topics': wait + ['control/status', 'sim/truth', 'powertrain/engine/torque:3']},
        'scenario': {'seconds': SECONDS},
        'arbiter': {'controller': 'lq', 'min_traverses': 0, 'input_timeout': 10.0}})
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        end = time.monotonic() + 240
        exited = None
        while exited is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            exited = runner.poll()
        assert exited == 'plant', f'the plant should end the run, got {exited!r} ({runner.codes})' + \
            log_tails(tmp_path, runner.codes)
        drain(node, lambda: len(status) + len(truth), quiet=2.0, limit=30.0)
        runner.stop()
        assert runner.exit_code() == 0, log_tails(tmp_path, runner.codes)
    node.destroy_node()
    v = default_vehicle()
    # every tick answered (lockstep), in order
    tick_counters = [m.counter for m in ticks]
    req_counters = {m.counter for m in requests}
    assert len(ticks) >= 0.95 * SECONDS * 100
    # (this collector may miss the very first messages while it matches the
    # publishers: count from the first request it saw)
    first = min(req_counters)
    assert first < 50
    missing = [c for c in tick_counters[:-1] if c >= first and c not in req_counters]
    assert not missing, f'{len(missing)} ticks without a request'
    u = np.array([m.torque for m in requests])
    assert np.all((u >= v.u_min) & (u <= v.T_m_max))
    # the arbiter ran lq on the estimates; the fallback only at start-up
    st_t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in status])
    laws = [m.controller for m in status]
    assert laws.count('lq') > 0.8 * len(laws)
    fb = np.array([m.fallback for m in status])
    assert not np.any(fb[st_t > 1.0]), 'no fallback once the estimates flow'
    assert {m.mode for m in status if m.controller == 'lq'} == {'contact', 'backlash'}
    assert any('tip_in' in m.decision for m in status) and any('tip_out' in m.decision for m in status)
    # the car followed the pedal: acceleration near a_ref at the end of each segment
    tt = np.concatenate([m.t for m in truth])
    acc = np.concatenate([m.accel for m in truth])
    prof = make_profile('estimation_drive', SECONDS, seed=0)
    errs = []
    for k, t_start in enumerate(prof.times[1:], 1):
        t_stop = prof.times[k + 1] if k + 1 < len(prof.times) else SECONDS
        if t_stop - t_start < 1.0 or t_stop > tt[-1]:
            continue
        sel = (tt > t_stop - 0.2) & (tt < t_stop)
        errs.append(abs(np.mean(acc[sel]) - prof.accels[k]))
    assert errs and max(errs) < 0.25, errs
    names = {st.name.split('/')[-1] for arr in diag for st in arr.status}
    assert 'arbiter' in names
