"""Integration: plant, prefilters and estimators as separate processes.

The graph of config/graphs/sim_estimation.yaml (plant in lockstep with the
open-loop scenario on the estimation drive, two pulse_prefilter processes,
size_estimator, state_estimator) runs for 20 simulated seconds with the
size estimator started at half the true alpha; the test subscribes to the
estimation topics and checks that alpha_hat on the topic converges and that
the state estimate tracks the truth.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
from backlash_msgs.msg import BacklashSize, PlantTruth, PowertrainStates  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from powertrain_sim.graph import load_graph  # noqa: E402
from backlash_common.ros import DIAG_QOS, SENSOR_QOS, drain, time_to_ns  # noqa: E402
from powertrain_sim.run_graph import GraphRunner  # noqa: E402

from backlash_estimator.est_metrics import theta_b_rms_error  # noqa: E402
from graph_util import domain_fixture, log_tails, use_domain  # noqa: E402

ALPHA = 0.029
SECONDS = 20.0


domain = domain_fixture('estimation_graph')


def _run_estimation(tmp_path, plant_extra=None):
    """The estimation graph for SECONDS, on a fresh domain; the size, state, truth and diagnostics messages."""
    use_domain('estimation_graph')
    node = rclpy.create_node('test_estimation_collector')
    size, state, truth, diag = [], [], [], []
    node.create_subscription(BacklashSize, 'estimation/backlash/size', size.append, SENSOR_QOS)
    node.create_subscription(PowertrainStates, 'estimation/powertrain/state', state.append, SENSOR_QOS)
    node.create_subscription(PlantTruth, 'sim/truth', truth.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    # (start_delay: the nodes finish matching each other; the plant runs at ~10x real time,
    # so a request the size estimator misses while matching costs simulated seconds)
    plant = {'duration': SECONDS, 'true_alpha': ALPHA, 'start_delay': 3.0,
             'wait_topics': ['powertrain/engine/torque', 'powertrain/engine/pulses',
                             'powertrain/wheel/pulses', 'sim/truth',
                             'estimation/engine/angle:2', 'estimation/wheel/angle:2',
                             'estimation/backlash/size:2', 'estimation/powertrain/state',
                             'powertrain/torque_request:3']}
    plant.update(plant_extra or {})
    spec = load_graph('sim_estimation.yaml', {
        'plant': plant, 'scenario': {'seconds': SECONDS}, 'size_estimator': {'initial_alpha': ALPHA / 2}})
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        end = time.monotonic() + 240
        exited = None
        while exited is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            exited = runner.poll()
        assert exited == 'plant', f'the plant should end the run, got {exited!r} ({runner.codes})'
        # the estimators lag behind the plant: let them finish the queued data
        drain(node, lambda: len(size) + len(state), quiet=5.0, limit=120.0)
        runner.stop()
        assert runner.exit_code() == 0, log_tails(tmp_path, runner.codes)
    node.destroy_node()
    return size, state, truth, diag


def _figures(size, state, truth):
    """Final alpha_hat and the theta_b RMS error / alpha over the second half's gap episodes."""
    tt = np.concatenate([m.t for m in truth])
    tb = np.concatenate([m.theta_b for m in truth])
    st_t = np.concatenate([np.asarray(m.stamps_ns) for m in state]) * 1e-9
    st_tb = np.concatenate([np.asarray(m.x)[6::7] for m in state])
    half = tt >= SECONDS / 2
    rms = theta_b_rms_error(tt[half], tb[half], st_t, st_tb, ALPHA)
    return size[-1].alpha_hat, rms


def test_independent_sensor_streams_estimate_as_well_as_aligned_ones(domain, tmp_path):
    """Wheel batches stamped 0.37 ms off the engine's, +-0.2 ms jitter, 0.5 % lost: within 10 % of aligned."""
    aligned = _figures(*_run_estimation(tmp_path / 'aligned')[:3])
    size, state, truth, diag = _run_estimation(tmp_path / 'ecu', {
        'wheel_stamp_offset': 0.00037, 'pulse_stamp_jitter': 0.0002, 'pulse_drop_rate': 0.005, 'seed': 3})
    ecu = _figures(size, state, truth)
    assert abs(ecu[0] - aligned[0]) <= 0.10 * aligned[0], (ecu, aligned)
    assert abs(ecu[1] - aligned[1]) <= 0.10 * aligned[1], (ecu, aligned)
    assert abs(ecu[0] - ALPHA) / ALPHA < 0.05
    # the streams really were independent and lossy: the prefilters saw lost batches,
    # the estimators interpolated (stamps off the grid) and counted what they lost
    pf = {st.name.split('/')[-1]: {kv.key: kv.value for kv in st.values}
          for arr in diag for st in arr.status if 'prefilter' in st.name}
    lost = sum(int(pf[n]['batches_lost']) for n in ('engine_prefilter', 'wheel_prefilter'))
    assert 2 <= lost <= 40, lost          # 0.5 % of 2 x 2000 batches: ~20
    stamps = [time_to_ns(m.header.stamp) for m in size]
    assert all(s % 10_000_000 == 0 for s in stamps), 'the size estimates keep the ECS grid'


def test_alpha_on_the_topic_converges(domain, tmp_path):
    size, state, truth, diag = _run_estimation(tmp_path)
    t_end_ns = int(SECONDS * 1e9)
    # the size estimates of the drive arrived at 100 Hz, in order and without
    # holes (this collector, started last, may miss the first and last few)
    stamps = np.array([time_to_ns(m.header.stamp) for m in size])
    # (the estimator starts at its first torque request: within the first 2 s)
    assert stamps[0] <= 2_000_000_000
    assert len(size) >= 0.85 * (t_end_ns - stamps[0]) * 1e-7
    assert stamps[-1] >= 0.9 * t_end_ns
    assert np.all(np.diff(stamps) == 10_000_000), 'one estimate every 10 ms, none lost'

    a = np.array([m.alpha_hat for m in size])
    assert a[0] == pytest.approx(ALPHA / 2, rel=0.05), 'starts from the initial guess'
    assert abs(a[-1] - ALPHA) / ALPHA < 0.05, f'alpha_hat {a[-1]:.5f} vs {ALPHA}'
    # 10 sign changes of the request after the start, the first contact no traverse: 9
    # (measured 9); at most one lost to the end of the run
    assert size[-1].traverses >= 8, size[-1].traverses
    assert {m.mode for m in size} >= {0, 1, 2, 3}, 'all four modes were used'
    # the state estimate tracks the true shaft displacement at 1 kHz
    tt = np.concatenate([m.t for m in truth])
    td = np.concatenate([m.theta_d for m in truth])
    st_t = np.concatenate([np.asarray(m.stamps_ns) for m in state]) * 1e-9
    st_td = np.concatenate([np.asarray(m.theta_d) for m in state])
    assert len(st_t) >= 0.85 * SECONDS * 1000
    assert np.all(np.diff(st_t) > 0), 'samples in time order across the batches'
    assert np.allclose(np.diff(st_t)[np.diff(st_t) < 0.0015], 1e-3), 'on the 1 kHz grid'
    seqs = [m.seq for m in state]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), 'no state message lost'
    assert all(time_to_ns(m.header.stamp) == m.stamps_ns[-1] for m in state)
    # compare where there is truth: after the plant stops, the prefilters publish
    # stale predictions for as long as the shutdown takes (wall-clock dependent)
    late = (st_t > SECONDS / 2) & (st_t <= tt[-1])
    err = st_td[late] - np.interp(st_t[late], tt, td)
    assert np.sqrt(np.mean(err ** 2)) < 0.1 * ALPHA
    modes = {int(v) for m in state for v in m.mode}
    assert modes == {PowertrainStates.MODE_CONTACT, PowertrainStates.MODE_BACKLASH}
    assert all(abs(m.x[7 * j + 6]) <= m.alpha[j] + 1e-12 for m in state for j in range(len(m.stamps_ns)))
    # diagnostics of the estimator nodes arrived
    names = {st.name.split('/')[-1] for arr in diag for st in arr.status}
    assert {'engine_prefilter', 'wheel_prefilter', 'size_estimator', 'state_estimator'} <= names
    # the wheel prefilter learnt its tooth pattern (1.5 mrad flank errors in this graph)
    wheel = [{kv.key: kv.value for kv in st.values} for arr in diag for st in arr.status
             if st.name.endswith('wheel_prefilter')]
    last = wheel[-1]
    assert int(last['pattern_learnt_teeth']) == 48
    assert 0.5e-3 < float(last['pattern_rms']) < 2e-3
