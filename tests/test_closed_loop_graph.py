"""Integration: the whole closed loop (thesis Fig. 5.1) as separate processes.

config/graphs/sim_closed_loop.yaml: plant (lockstep), scenario (pedal),
two pulse_prefilter processes, size_estimator, state_estimator and the
arbiter running lq (the shipped law) on estimated states -- 7 processes --
for 16 simulated seconds of tip-ins and tip-outs. The size estimator starts
from a wrong alpha (half the plant's) and the arbiter needs
``min_traverses`` traverses of the size estimator before it runs lq: so the
test covers learning alpha across processes and leaving the fallback. It
listens and checks that alpha_hat on the topic converges to the plant's,
that the arbiter started on its fallback (industrial) and left it for lq
once alpha was learnt (and not again), that every ECS tick got its torque
request, the requests stay within the limits, lq changed mode in the
manoeuvres, and that the car did what the pedal asked. (With switching_mod,
which creeps onto the contact on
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
from backlash_msgs.msg import BacklashSize, ControllerStatus, EngineTorque, PlantTruth, TorqueRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402

from powertrain_sim.graph import load_graph  # noqa: E402
from backlash_common.ros import COMMAND_QOS, DIAG_QOS, SENSOR_QOS, drain, time_to_ns  # noqa: E402
from powertrain_sim.run_graph import GraphRunner  # noqa: E402

from graph_util import domain_fixture, log_tails  # noqa: E402
from powertrain_sim.scenarios import make_profile  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402

SECONDS = 16.0
#: the plant's half gap (graph file) and the size estimator's wrong initial guess
ALPHA = 0.029
GUESS = ALPHA / 2
#: traverses the size estimator must report before the arbiter runs lq (config/arbiter.yaml's)
MIN_TRAVERSES = 3


domain = domain_fixture('closed_loop_graph')


def _run_graph(node, tmp_path, seconds: float, overrides: dict, count) -> None:
    """Run sim_closed_loop.yaml for ``seconds`` with ``overrides`` (the plant waits for this collector's
    subscriptions too), spinning ``node`` until the plant ends the run and ``count()`` stops growing."""
    wait = load_graph('sim_closed_loop.yaml').nodes[0].parameters['wait_topics']
    spec = load_graph('sim_closed_loop.yaml', {
        'plant': {'duration': seconds, 'start_delay': 2.0,
                  # this collector's subscriptions too (the requests': plant, estimators and it; a run under
                  # make test's load once matched the collector to the arbiter only 3.7 s in without it)
                  'wait_topics': wait + ['control/status', 'sim/truth', 'powertrain/engine/torque:3',
                                         'powertrain/torque_request:4']},
        'scenario': {'seconds': seconds}, **overrides})
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        end = time.monotonic() + 300
        exited = None
        while exited is None and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
            exited = runner.poll()
        assert exited == 'plant', f'the plant should end the run, got {exited!r} ({runner.codes})' + \
            log_tails(tmp_path, runner.codes)
        drain(node, count, quiet=2.0, limit=30.0)
        runner.stop()
        assert runner.exit_code() == 0, log_tails(tmp_path, runner.codes)
    node.destroy_node()


def _pedal_errors(truth, seconds: float) -> list:
    """|mean acceleration - a_ref| over the last 0.2 s of each segment of 1 s or more (m/s^2)."""
    tt = np.concatenate([m.t for m in truth])
    acc = np.concatenate([m.accel for m in truth])
    prof = make_profile('estimation_drive', seconds, seed=0)
    errs = []
    for k, t_start in enumerate(prof.times[1:], 1):
        t_stop = prof.times[k + 1] if k + 1 < len(prof.times) else seconds
        if t_stop - t_start < 1.0 or t_stop > tt[-1]:
            continue
        sel = (tt > t_stop - 0.2) & (tt < t_stop)
        errs.append(abs(np.mean(acc[sel]) - prof.accels[k]))
    return errs


def _every_tick_answered_within_limits(ticks, requests, seconds: float) -> None:
    """Lockstep: a torque request for every ECS tick (from the first request this collector saw: it
    may miss the very first messages while it matches the publishers), each within the limits."""
    v = default_vehicle()
    req_counters = {m.counter for m in requests}
    assert len(ticks) >= 0.95 * seconds * 100
    first = min(req_counters)
    assert first < 50
    missing = [m.counter for m in ticks[:-1] if m.counter >= first and m.counter not in req_counters]
    assert not missing, f'{len(missing)} ticks without a request'
    u = np.array([m.torque for m in requests])
    assert np.all((u >= v.u_min) & (u <= v.T_m_max))


def test_closed_loop_graph(domain, tmp_path):
    node = rclpy.create_node('test_closed_loop_collector')
    status, requests, ticks, truth, diag, size = [], [], [], [], [], []
    node.create_subscription(ControllerStatus, 'control/status', status.append, COMMAND_QOS)
    node.create_subscription(TorqueRequest, 'powertrain/torque_request', requests.append, COMMAND_QOS)
    node.create_subscription(EngineTorque, 'powertrain/engine/torque', ticks.append, SENSOR_QOS)
    node.create_subscription(PlantTruth, 'sim/truth', truth.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    node.create_subscription(BacklashSize, 'estimation/backlash/size', size.append, SENSOR_QOS)
    assert load_graph('sim_closed_loop.yaml').nodes[0].parameters['true_alpha'] == ALPHA
    _run_graph(node, tmp_path, SECONDS, {
        'size_estimator': {'initial_alpha': GUESS},
        'arbiter': {'controller': 'lq', 'min_traverses': MIN_TRAVERSES, 'input_timeout': 10.0}},
        lambda: len(status) + len(truth) + len(size))
    _every_tick_answered_within_limits(ticks, requests, SECONDS)

    # alpha learnt across the processes: from the wrong guess to the plant's
    sz_t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in size])
    a_raw = np.array([m.alpha_hat for m in size])
    a_filt = np.array([m.alpha_hat_filtered for m in size])
    trav = np.array([m.traverses for m in size])
    assert sz_t[0] < 1.0 and a_raw[0] == pytest.approx(GUESS, rel=0.05), 'starts from the wrong guess'
    # measured (4 runs): alpha_hat 0.02876-0.02892 at 16 s, at most 0.8 % off (filtered the same).
    # 5 %: a size estimator stuck near its guess (50 % off) or one that learns a wrong gap misses it.
    assert abs(a_raw[-1] - ALPHA) / ALPHA < 0.05, f'alpha_hat {a_raw[-1]:.5f} vs {ALPHA}'
    assert abs(a_filt[-1] - ALPHA) / ALPHA < 0.05, f'alpha_hat_filtered {a_filt[-1]:.5f} vs {ALPHA}'
    # 8 tip-ins/outs after the start, 7 traverses counted (measured; the first contact is no
    # traverse, the last tip-out at 15.54 s settles too late); one may be lost
    assert trav[-1] >= 6 and np.all(np.diff(trav) >= 0), trav[-1]
    t_learnt = sz_t[np.argmax(trav >= MIN_TRAVERSES)]    # the size estimator's third traverse
    assert trav.max() >= MIN_TRAVERSES

    # the arbiter: fallback (industrial) at the start, lq once alpha is learnt, then for good
    st_t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in status])
    laws = np.array([m.controller for m in status])
    fb = np.array([m.fallback for m in status])
    decisions = [(t, m.decision) for t, m in zip(st_t, status) if m.decision]
    assert st_t[0] < 0.1 and fb[0] and laws[0] == 'industrial', decisions[:3]
    assert not np.any(fb[st_t > 10.0]), 'the fallback was left'
    t_lq = st_t[np.argmax(~fb)]
    # the estimates flow from the start (with min_traverses 0 this test saw lq, no fallback,
    # from 1 s on): what keeps the fallback until the third traverse is alpha not learnt yet;
    # it is left within recover_time (0.2 s) and a contact after it (measured: 0.20-0.21 s)
    assert np.all(fb[st_t < t_learnt]) and np.all(laws[st_t < t_learnt] == 'industrial')
    assert t_learnt <= t_lq <= t_learnt + 0.5, (t_learnt, t_lq)
    assert any(d == 'industrial -> lq' for t, d in decisions if t == t_lq), decisions
    # then lq for good (no fallback to the end), alpha learnt when it took over: measured
    # 1.3-1.5 % off at the switch (the filtered value the state estimator uses: 10-13 %)
    assert np.all(laws[st_t >= t_lq] == 'lq') and not np.any(fb[st_t >= t_lq])
    j = np.searchsorted(sz_t, t_lq)
    assert abs(a_raw[j] - ALPHA) / ALPHA < 0.10, (t_lq, a_raw[j])
    assert {m.mode for m in status if m.controller == 'lq'} == {'contact', 'backlash'}
    assert any('tip_in' in d for t, d in decisions if t > t_lq) and \
        any('tip_out' in d for t, d in decisions if t > t_lq)
    # the car followed the pedal: acceleration near a_ref at the end of each segment
    errs = _pedal_errors(truth, SECONDS)
    # measured (7 runs): at most 0.046 m/s^2 (the first tip-in's segment, under industrial); the
    # failure of the docstring's note (a tip-out left in the gap mode) was 0.2-0.3 m/s^2 off
    assert len(errs) == 7 and max(errs) < 0.1, errs
    names = {st.name.split('/')[-1] for arr in diag for st in arr.status}
    assert 'arbiter' in names


def _last_values(diag, name: str) -> dict:
    """The key/values of the last /diagnostics status of node ``name``."""
    last = [st for arr in diag for st in arr.status if st.name.split('/')[-1] == name]
    assert last, f'no /diagnostics from {name}'
    return {kv.key: kv.value for kv in last[-1].values}


MPC_SECONDS = 10.0


def test_mpc_c_plans_its_traverses_through_the_graph(domain, tmp_path):
    """The MPC law (``mpc_c``, Paper III approach C) as the arbiter process's law in the 7-process graph,
    on estimated states (alpha known from the start, the size estimator's guess the plant's): every
    tick answered within the limits, mpc_c in charge after the first second with no fallback, its
    LPs solved in both phases of the traverses (the arbiter's ``periods_mpc_c_phase1/2`` on
    /diagnostics: not only its lq back-up), and the car following the pedal."""
    node = rclpy.create_node('test_mpc_graph_collector')
    status, requests, ticks, truth, diag = [], [], [], [], []
    node.create_subscription(ControllerStatus, 'control/status', status.append, COMMAND_QOS)
    node.create_subscription(TorqueRequest, 'powertrain/torque_request', requests.append, COMMAND_QOS)
    node.create_subscription(EngineTorque, 'powertrain/engine/torque', ticks.append, SENSOR_QOS)
    node.create_subscription(PlantTruth, 'sim/truth', truth.append, SENSOR_QOS)
    node.create_subscription(DiagnosticArray, '/diagnostics', diag.append, DIAG_QOS)
    _run_graph(node, tmp_path, MPC_SECONDS, {
        'size_estimator': {'initial_alpha': ALPHA},
        'arbiter': {'controller': 'mpc_c', 'min_traverses': 0, 'input_timeout': 10.0}},
        lambda: len(status) + len(truth) + len(diag))
    _every_tick_answered_within_limits(ticks, requests, MPC_SECONDS)
    st_t = np.array([time_to_ns(m.header.stamp) * 1e-9 for m in status])
    laws = np.array([m.controller for m in status])
    fb = np.array([m.fallback for m in status])
    late = st_t > 1.0
    assert np.all(laws[late] == 'mpc_c') and not np.any(fb[late]), sorted(set(zip(laws[late], fb[late])))
    values = _last_values(diag, 'arbiter')
    phase1, phase2 = (int(values.get(f'periods_mpc_c_phase{k}', 0)) for k in (1, 2))
    # tip-ins and tip-outs in 10 s, each planned over several periods in each phase (measured, 2 runs:
    # phase1 81 / 92, phase2 51 / 63, lq 810 / 787, backup 33 / 31 periods; not deterministic, the
    # arbiter's input deadline runs on the wall clock)
    assert phase1 >= 10 and phase2 >= 10, {k: x for k, x in values.items() if k.startswith('periods_')}
    assert int(values['arbiter_law_failures']) == 0
    errs = _pedal_errors(truth, MPC_SECONDS)
    assert len(errs) >= 3 and max(errs) < 0.1, errs      # measured: at most 0.028 m/s^2 (2 runs)
