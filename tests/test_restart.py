"""Kill and restart a node of the live graph (issue 12, section 6).

- the estimator state file (backlash_common.state_file): written atomically,
  read back as untrusted input -- every kind of damage makes it ignored,
  with a message naming the file and the key;
- a SizeEstimator restored from a state file continues like the one that
  wrote it (ROS-free, simulated drive);
- the size_estimator node restores from a valid file, ignores a corrupt one
  and persists on shutdown (in-process);
- the runner restarts a node with ``respawn`` (and the launch file passes it on);
- the real-time closed loop with the size estimator killed by SIGKILL: the
  arbiter falls back to ``industrial``, the runner restarts the node, its
  first alpha_hat is the persisted one, and the configured law takes over
  again.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import pytest

from backlash_common.state_file import (EstimatorState, StateFileError, StateWriter, load_state, read_state,
                                        vehicle_id, write_state)
from backlash_common.vehicle import default_vehicle
from backlash_estimator.size_estimator import SizeEstimator
from powertrain_sim.graph import GraphError, GraphSpec, NodeSpec, load_graph, set_respawn
from powertrain_sim.run_graph import GraphRunner, parse_names

import graph_util
from test_launch_file import LAUNCH, _load, fake_modules  # noqa: F401 - fake_modules: a fixture used here

REPO = Path(__file__).resolve().parents[1]

# domain IDs of this module (not yet in graph_util.BLOCKS: 61-66 are free there)
graph_util.BLOCKS.setdefault('restart', (61, 6))
domain = graph_util.domain_fixture('restart')

NODE = 'size_estimator'
LP = 1.0 - math.exp(-0.01 / 2.0)   # the alpha low-pass gain per step at 100 Hz, tau 2 s (config/estimator.yaml)


# ------------------------------------------------------------------ the state file
def _state(**kw) -> EstimatorState:
    v = default_vehicle()
    values = dict(node=NODE, vehicle=vehicle_id(v), alpha_hat=0.0291, alpha_hat_filtered=0.0297, traverses=4,
                  stamp_ns=1_700_000_000_123_456_789, last_est_side=-1, P=[[2.0, 0.5], [0.5, 1.0]])
    values.update(kw)
    return EstimatorState(**values)


def test_state_file_round_trip(tmp_path):
    path = tmp_path / 'sub' / 'size.json'
    write_state(path, _state())
    data = json.loads(path.read_text())
    assert data['format'] == 'backlash-estimator-state' and data['version'] == 1
    assert set(data) == {'format', 'version', 'node', 'vehicle', 'alpha_hat', 'alpha_hat_filtered', 'traverses',
                         'last_est_side', 'P', 'stamp_ns', 'wall_time_utc'}
    assert data['wall_time_utc'].endswith('+00:00')
    st = load_state(path, NODE, vehicle_id(default_vehicle()))
    assert (st.alpha_hat, st.alpha_hat_filtered, st.traverses, st.last_est_side, st.stamp_ns) == (
        0.0291, 0.0297, 4, -1, 1_700_000_000_123_456_789)        # JSON floats round-trip exactly
    assert st.P == [[2.0, 0.5], [0.5, 1.0]]
    assert [p.name for p in path.parent.iterdir()] == ['size.json'], 'no temporary file left behind'


def test_vehicle_id_ignores_alpha_only():
    v = default_vehicle()
    assert vehicle_id(v) == vehicle_id(v.replace(alpha=0.04)), 'alpha is the estimate, not the model'
    assert vehicle_id(v) != vehicle_id(v.replace(k=12000.0))
    assert vehicle_id(v).startswith('reference_car:')


def _bad(tmp_path, text: str) -> tuple:
    path = tmp_path / 'state.json'
    path.write_text(text)
    return path, read_state(path, NODE, vehicle_id(default_vehicle()))


@pytest.mark.parametrize('key, raw, words', [
    ('format', '"something-else"', "key 'format'"),
    ('version', '2', "key 'version'"),
    ('version', 'true', "key 'version'"),
    ('alpha_hat', '0.7', "key 'alpha_hat': 0.7 outside the allowed [0, 0.5] rad"),
    ('alpha_hat', '-0.01', "key 'alpha_hat'"),
    ('alpha_hat_filtered', 'NaN', "key 'alpha_hat_filtered': expected a finite number"),
    ('alpha_hat', 'Infinity', "key 'alpha_hat': expected a finite number"),
    ('alpha_hat', '"0.03"', "key 'alpha_hat': expected a finite number"),
    ('alpha_hat', 'null', "key 'alpha_hat': expected a finite number"),
    ('traverses', '-1', "key 'traverses': -1 outside"),
    ('traverses', '2.5', "key 'traverses': expected a whole number"),
    ('vehicle', '"reference_car:0000000000000000"', "key 'vehicle': written for vehicle model"),
    ('node', '"state_estimator"', "key 'node': written by 'state_estimator'"),
    ('last_est_side', '2', "key 'last_est_side'"),
    ('P', '[[1.0, 2.0], [0.0, 1.0]]', "key 'P': not symmetric"),
    ('P', '[[-1.0]]', "key 'P': negative variance"),
    ('P', '[[1.0, NaN], [NaN, 1.0]]', "key 'P': element [0][1] is not a finite number"),
    ('P', '[[1.0, 0.0]]', "key 'P': expected null or a square matrix"),
    ('stamp_ns', '-5', "key 'stamp_ns'"),
])
def test_damaged_state_file_is_ignored_naming_the_key(tmp_path, key, raw, words):
    """Every key damaged in turn (raw JSON text as a writer might leave it): ignored, file and key named."""
    data = _state().to_json()
    data[key] = '@@VALUE@@'
    path, (state, why) = _bad(tmp_path, json.dumps(data).replace('"@@VALUE@@"', raw))
    assert state is None
    assert str(path) in why and words in why, why
    assert why.endswith('file ignored, starting from the initial guess')
    with pytest.raises(StateFileError):
        load_state(path, NODE, vehicle_id(default_vehicle()))


@pytest.mark.parametrize('text, words', [
    ('', 'not valid JSON'),
    ('{"format": "backlash-estimator-state", "vers', 'not valid JSON'),       # a truncated write
    ('[1, 2]', 'expected a JSON object'),
    ('\xff\xfe', 'not valid JSON'),
])
def test_unreadable_state_file_is_ignored(tmp_path, text, words):
    path, (state, why) = _bad(tmp_path, text)
    assert state is None and str(path) in why and words in why, why


def test_state_file_missing_key_and_oversized(tmp_path):
    data = _state().to_json()
    del data['traverses']
    path, (state, why) = _bad(tmp_path, json.dumps(data))
    assert state is None and "key 'traverses' is missing" in why
    path, (state, why) = _bad(tmp_path, json.dumps(_state().to_json()) + ' ' * 70000)
    assert state is None and 'larger than' in why
    state, why = read_state(tmp_path / 'none.json', NODE, 'x')
    assert state is None and 'not there' in why


def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch):
    path = tmp_path / 'size.json'
    write_state(path, _state(alpha_hat=0.031))

    def broken(*args):
        raise OSError(28, 'No space left on device')
    monkeypatch.setattr(os, 'replace', broken)
    with pytest.raises(OSError):
        write_state(path, _state(alpha_hat=0.045))
    monkeypatch.undo()
    assert load_state(path, NODE, vehicle_id(default_vehicle())).alpha_hat == 0.031
    assert [p.name for p in tmp_path.iterdir()] == ['size.json'], 'the temporary file is removed'


def test_state_writer_writes_the_newest_in_the_background(tmp_path):
    path = tmp_path / 'size.json'
    w = StateWriter(path)
    for k in range(5):
        w.submit(_state(traverses=k))
    assert w.close(timeout=10.0)
    assert load_state(path, NODE, vehicle_id(default_vehicle())).traverses == 4
    assert 1 <= w.writes <= 5 and w.errors == 0 and 0 < w.last_ms <= w.max_ms
    bad = StateWriter(tmp_path / 'size.json' / 'not_a_dir.json')   # its folder is a file
    bad.submit(_state())
    assert bad.close(timeout=10.0)
    assert bad.errors == 1 and 'write failed' in bad.last_error


# ------------------------------------------------------------------ the core: restored continues
def _feed(est, rec, t_from: float, snap_at: float = math.inf):
    """Steps at 100 Hz on the perfect angles from t_from; requests from 1 s before it. Rows + a snapshot."""
    tr, ecs = rec.truth, rec.ecs
    iu, rows, snap = 0, [], None
    for j in range(9, len(tr['t']), 10):
        t = float(tr['t'][j])
        while iu < len(ecs['t']) and ecs['t'][iu] <= t + 1e-12:
            if ecs['t'][iu] >= t_from - 1.0:
                est.push_request(float(ecs['t'][iu]), float(ecs['torque_request'][iu]))
            iu += 1
        if t < t_from - 1e-9:
            continue
        est.step(t, float(tr['theta_m'][j]), float(tr['theta_l'][j]), float(tr['omega_m'][j]),
                 float(tr['omega_l'][j]))
        rows.append((round(t, 3), est.alpha_hat, est.alpha_filtered, est.traverses, est.mode))
        if snap is None and t >= snap_at - 1e-9:
            snap = _state(alpha_hat=est.alpha_hat, alpha_hat_filtered=est.alpha_filtered,
                          traverses=est.traverses, last_est_side=est.last_est_side, stamp_ns=int(t * 1e9),
                          P=est.P.tolist())
    return rows, snap


def test_restored_size_estimator_continues_like_the_writer(tmp_path):
    """A runs the whole drive and persists at 9.5 s; B restarts from the file at 9.51 s; C from the guess."""
    from powertrain_sim.scenarios import DriverProfile, OpenLoopTorque
    from powertrain_sim.simulate import simulate
    from backlash_common.road import RoadParams
    v = default_vehicle()                                 # true alpha 0.029
    guess = v.replace(alpha=0.040)                        # the estimators' initial guess
    profile = DriverProfile('restart', (0.0, 2.0, 5.0, 8.0, 11.0, 14.0), (-0.5, 1.0, -0.5, 1.0, -0.5, 1.0),
                            6.0, 17.0)
    driver = OpenLoopTorque(v, RoadParams(), profile)
    rec = simulate(v, lambda t, s: driver(t), 17.0, v0=6.0, a0=-0.5)
    rows_a, snap = _feed(SizeEstimator(guess), rec, 0.0, snap_at=9.5)
    path = tmp_path / 'size.json'
    write_state(path, snap)
    st = load_state(path, NODE, vehicle_id(guess))
    assert st.traverses == 3 and st.last_est_side == 1    # tip-ins/outs at 2, 5, 8 s; in est+ at 9.5 s
    assert abs(st.alpha_hat - 0.029) < 1e-3 and abs(st.alpha_hat - 0.040) > 5e-3
    b = SizeEstimator(guess)
    b.restore(st.alpha_hat, st.alpha_hat_filtered, st.traverses)
    rows_b, _ = _feed(b, rec, 9.51)
    rows_c, _ = _feed(SizeEstimator(guess), rec, 9.51)
    a = {r[0]: r for r in rows_a}
    # B's first output: the persisted alpha_hat (the offsets start 2 alpha_hat apart, K0 keeps them),
    # the persisted filtered alpha after one low-pass step
    t0, alpha0, af0, trav0, mode0 = rows_b[0]
    assert mode0 == 'wait+'
    assert alpha0 == pytest.approx(st.alpha_hat, abs=1e-12)
    assert af0 == pytest.approx(st.alpha_hat_filtered + LP * (st.alpha_hat - st.alpha_hat_filtered), abs=1e-12)
    assert trav0 == 3
    # until B estimates the other side, alpha_hat is held: only the frame (the offsets' centre) is learnt
    first_neg = next(k for k, r in enumerate(rows_b) if r[4] == 'est-')
    assert any(r[4] == 'est+' for r in rows_b[:first_neg])
    assert all(r[1] == pytest.approx(st.alpha_hat, abs=1e-12) for r in rows_b[:first_neg])
    # the traverses go on counting from the persisted 3: the tip-out at 11 s and the tip-in at 14 s
    assert rows_b[-1][3] == a[rows_b[-1][0]][3] == 5
    assert rows_c[-1][3] == 2, 'a fresh estimator starts counting again'
    # D restarts from the same file at 11.2 s, after the tip-out: its first side (est-) is not the side
    # the file's estimate ended on (est+), and measures no size: alpha_hat held, the count too, until
    # the tip-in at 14 s lets D estimate the other side (A meanwhile counted the tip-out's traverse)
    d = SizeEstimator(guess)
    d.restore(st.alpha_hat, st.alpha_hat_filtered, st.traverses)
    rows_d, _ = _feed(d, rec, 11.2)
    first_pos = next(k for k, r in enumerate(rows_d) if r[4] == 'est+')
    assert any(r[4] == 'est-' for r in rows_d[:first_pos])
    assert all(r[1] == pytest.approx(st.alpha_hat, abs=1e-12) and r[3] == 3 for r in rows_d[:first_pos])
    assert rows_d[first_pos][3] == 4 and a[rows_d[first_pos][0]][3] == 5
    assert rows_d[first_pos + 1][1] != pytest.approx(st.alpha_hat, abs=1e-12)
    # the filtered alpha follows A's closely; the fresh one (from the guess) is far off
    d_b = max(abs(r[2] - a[r[0]][2]) for r in rows_b)
    d_c = max(abs(r[2] - a[r[0]][2]) for r in rows_c)
    print(f'max |alpha_f - writer|: restored {d_b * 1e3:.3f} mrad, fresh {d_c * 1e3:.3f} mrad')
    assert d_b < 2.5e-3 and d_b < 0.25 * d_c
    assert abs(rows_b[-1][1] - 0.029) < 1e-3
    with pytest.raises(RuntimeError):
        b.restore(0.03, 0.03, 1)


# ------------------------------------------------------------------ the node: restore, ignore, persist
@pytest.fixture
def size_node_factory(domain):
    pytest.importorskip('rclpy')
    from rclpy.parameter import Parameter

    from backlash_estimator.nodes.size_estimator import SizeEstimatorNode
    made = []

    def make(**params):
        node = SizeEstimatorNode(parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
        made.append(node)
        return node
    yield make
    for node in made:
        if node.writer is not None:
            node.writer.close(timeout=5.0)
        node.destroy_node()


def test_size_node_restores_ignores_and_persists(size_node_factory, tmp_path):
    path = tmp_path / 'size.json'
    vid = vehicle_id(default_vehicle())
    write_state(path, _state(vehicle=vid, alpha_hat=0.0312, alpha_hat_filtered=0.0305, traverses=7,
                             last_est_side=1, P=None))
    node = size_node_factory(state_file=str(path), initial_alpha=0.035)
    assert node.state_restored and node.restored_alpha == 0.0312
    assert node.est.alpha_hat == 0.0312 and node.est.alpha_filtered == 0.0305 and node.est.traverses == 7
    diag = node._diag_values()
    assert diag['state_restored'] is True and diag['state_file'] == str(path)
    assert diag['restored_alpha_hat'] == 0.0312 and diag['state_file_problem'] == 'none'
    # one sample: the filter starts at the restored alpha; close() persists it with its stamp
    node.origin_ns = 0
    node.est.push_request(0.0, 20.0)
    node._on_pairs([(20_000_000, 100.0, 0.0, 8.0, 0.0)])
    assert node.steps == 1 and node.est.alpha_hat == pytest.approx(0.0312, abs=1e-12)
    node.close()
    st = load_state(path, NODE, vid)
    assert st.stamp_ns == 20_000_000 and st.traverses == 7 and st.alpha_hat == pytest.approx(0.0312, abs=1e-12)
    assert st.P is not None and len(st.P) == 8, "the size filter's covariance is written"
    # a corrupt file: ignored, named, the node starts from its initial guess
    path.write_text(path.read_text().replace('"alpha_hat":0.0312', '"alpha_hat":7.5'))
    node = size_node_factory(state_file=str(path), initial_alpha=0.035)
    assert not node.state_restored and node.est.alpha_hat == 0.035 and node.est.traverses == 0
    assert str(path) in node.state_problem and "'alpha_hat'" in node.state_problem
    assert node._diag_values()['state_restored'] is False
    # no state file: nothing restored, nothing written while nothing was learnt
    node = size_node_factory(initial_alpha=0.035)
    assert node.writer is None and node._diag_values()['state_restored'] is False


# ------------------------------------------------------------------ the runner: respawn
def test_graph_file_respawn_keys(tmp_path):
    g = tmp_path / 'g.yaml'
    g.write_text('nodes:\n  - {name: a, package: powertrain_sim, executable: plant, respawn: true, '
                 'respawn_delay: 0.25}\n  - {name: b, package: powertrain_sim, executable: plant}\n')
    spec = load_graph(g)
    assert [(n.respawn, n.respawn_delay) for n in spec.nodes] == [(True, 0.25), (False, 1.0)]
    set_respawn(spec, parse_names(['b,', ' a']))
    assert all(n.respawn for n in spec.nodes)
    with pytest.raises(GraphError, match="--respawn 'c'"):
        set_respawn(spec, ['c'])
    for bad, key in (('respawn: yes please', 'respawn'), ('respawn_delay: -1', 'respawn_delay'),
                     ('respawn_delay: true', 'respawn_delay')):
        g.write_text(f'nodes:\n  - {{name: a, package: powertrain_sim, executable: plant, {bad}}}\n')
        with pytest.raises(GraphError, match=f"key '{key}'"):
            load_graph(g)


def test_runner_restarts_a_respawning_node_and_stops_the_rest(tmp_path, capsys):
    """A node that dies at once (no such module: exit 1) is restarted every respawn_delay; stop() ends it."""
    crash = NodeSpec('crasher', 'powertrain_sim', 'no_such_node_for_the_test', respawn=True, respawn_delay=0.3)
    spec = GraphSpec('t', '', [crash], None)
    with GraphRunner(spec, echo=False, log_dir=tmp_path) as runner:
        end = time.monotonic() + 60
        while runner.restarts.get('crasher', 0) < 2 and time.monotonic() < end:
            assert runner.poll() is None, 'a respawning node is not reported as exited'
            time.sleep(0.05)
        assert runner.restarts['crasher'] == 2
        runner.stop()
        pid = runner.procs['crasher'].pid
        time.sleep(0.5)
        assert runner.poll() is None and runner.restarts['crasher'] == 2, 'nothing restarts after stop()'
        assert runner.procs['crasher'].pid == pid
    out = capsys.readouterr().out
    assert "run_graph: restarted 'crasher' (exit code 1), restart 1" in out
    assert "run_graph: restarted 'crasher' (exit code 1), restart 2" in out
    log = (tmp_path / 'crasher.log').read_text()
    assert log.count('No module named') >= 2, 'the log keeps every run (appended on restart)'


def test_runner_without_respawn_still_ends_the_graph(tmp_path):
    crash = NodeSpec('crasher', 'powertrain_sim', 'no_such_node_for_the_test')
    with GraphRunner(GraphSpec('t', '', [crash], None), echo=False, log_dir=tmp_path) as runner:
        t0 = time.monotonic()
        assert runner.wait(timeout=60) == 1
        assert time.monotonic() - t0 < 60 and runner.codes['crasher'] == 1 and not runner.restarts


def test_launch_file_passes_respawn(fake_launch_module, tmp_path):
    g = tmp_path / 'g.yaml'
    g.write_text('nodes:\n  - {name: size_estimator, package: backlash_estimator, executable: size_estimator, '
                 'respawn: true, respawn_delay: 2.5}\n'
                 '  - {name: plant, package: powertrain_sim, executable: plant}\n')
    actions = fake_launch_module.generate_launch_description()
    opaque = [a for a in actions if 'function' in a.kwargs][0]
    size, plant = opaque.kwargs['function']({'graph': str(g), 'namespace': ''})
    assert size.kwargs['respawn'] is True and size.kwargs['respawn_delay'] == 2.5
    assert 'on_exit' not in size.kwargs, 'a Shutdown on_exit would end the launch at every restart'
    assert 'respawn' not in plant.kwargs and plant.kwargs['on_exit'].kwargs['reason'] == "node 'plant' exited"


@pytest.fixture
def fake_launch_module(fake_modules):  # noqa: F811 - the fixture imported from test_launch_file
    """graph.launch.py loaded on test_launch_file's stand-ins for launch and launch_ros."""
    return _load(LAUNCH, 'graph_launch_restart')


# ------------------------------------------------------------------ the live loop, SIGKILL
GUESS = 0.035          # the size estimator's initial guess (true alpha 0.029): told apart from a restored one
PERIOD_NS = 10_000_000


class Watch:
    """Size estimates (with arrival), controller status, size-estimator diagnostics, the newest tick."""

    def __init__(self, node):
        from backlash_msgs.msg import BacklashSize, ControllerStatus, EngineTorque, PowertrainStates
        from diagnostic_msgs.msg import DiagnosticArray

        from backlash_common.ros import DIAG_QOS, SENSOR_QOS, time_to_ns
        self.size, self.status, self.diag, self.state = [], [], [], []
        self.state_seq = {}             # stamp (ns) of a state message -> its seq
        self.tick_ns = 0
        node.create_subscription(BacklashSize, 'estimation/backlash/size', lambda m: self.size.append(
            (time_to_ns(m.header.stamp), m.alpha_hat, m.alpha_hat_filtered, m.traverses, m.seq)), SENSOR_QOS)
        node.create_subscription(ControllerStatus, 'control/status', lambda m: self.status.append(
            (time_to_ns(m.header.stamp), m.controller, m.fallback, m.decision)), SENSOR_QOS)
        node.create_subscription(EngineTorque, 'powertrain/engine/torque',
                                 lambda m: setattr(self, 'tick_ns', time_to_ns(m.header.stamp)), SENSOR_QOS)
        node.create_subscription(PowertrainStates, 'estimation/powertrain/state',
                                 self._on_state, SENSOR_QOS)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, DIAG_QOS)

    def _on_diag(self, arr) -> None:
        for st in arr.status:
            if st.name.split('/')[-1] == NODE:
                self.diag.append({kv.key: kv.value for kv in st.values})

    def _on_state(self, m) -> None:
        self.state.append(int(m.stamps_ns[-1]))
        self.state_seq[self.state[-1]] = int(m.seq)

    def law_running(self, law: str = 'lq', after_ns: int = 0) -> bool:
        return bool(self.status) and self.status[-1][0] > after_ns and self.status[-1][1] == law \
            and not self.status[-1][2]


#: batches (10 ms) of a respawned node this test's subscription may miss before it matches the new
#: publisher: Fast DDS announces a new participant 5 times in its first 0.5 s and then every 3 s (its
#: defaults), so one lost initial burst costs 3 s; a fresh-clone CI run saw 339 state messages unseen.
#: Two announcement periods: beyond them the respawned node is not being discovered, a failure.
UNSEEN_MAX = 600


def test_killed_size_estimator_restarts_from_its_state_file(domain, tmp_path):
    rclpy = pytest.importorskip('rclpy')
    from backlash_common.ros import make_executor
    seconds = 26.0
    state = tmp_path / 'size_state.json'
    spec = load_graph('sim_closed_loop_realtime.yaml', {
        'plant': {'duration': seconds, 'start_delay': 2.0},
        'scenario': {'seconds': seconds},
        NODE: {'state_file': str(state), 'state_period': 0.5, 'initial_alpha': GUESS}})
    set_respawn(spec, [NODE, 'state_estimator'])
    vid = vehicle_id(default_vehicle())          # the estimator's model: the reference car
    logs = tmp_path / 'logs'
    node = rclpy.create_node('test_restart_watch')
    w = Watch(node)
    ex = make_executor('events')
    ex.add_node(node)
    with GraphRunner(spec, echo=False, log_dir=logs) as runner:
        def spin_until(cond, limit: float) -> bool:
            end = time.monotonic() + limit
            while time.monotonic() < end:
                ex.spin_once(timeout_sec=0.01)
                exited = runner.poll()
                assert exited is None, f'{exited} exited' + graph_util.log_tails(logs, runner.codes)
                if cond():
                    return True
            return False

        def learnt() -> bool:
            try:
                return load_state(state, NODE, vid).traverses >= 3     # min_traverses (config/arbiter.yaml)
            except (FileNotFoundError, StateFileError):
                return False
        # lq has taken over on the estimates (3 traverses learnt) and the state is persisted
        assert spin_until(lambda: w.law_running() and learnt(), 120), \
            'lq never took over' + graph_util.log_tails(logs, {NODE: 1, 'arbiter': 1})
        spin_until(lambda: False, 1.0)
        assert w.law_running(), 'lq runs before the kill'
        old = runner.procs[NODE]
        kill_ns = time.time_ns()
        os.kill(old.pid, signal.SIGKILL)
        assert old.wait(timeout=10) == -signal.SIGKILL
        persisted = load_state(state, NODE, vid)    # the last one it persisted: nothing writes it now
        assert spin_until(lambda: runner.restarts.get(NODE) == 1 and any(s[0] > kill_ns + 5 * 10**8
                                                                         for s in w.size), 60), \
            'the size estimator did not come back' + graph_util.log_tails(logs, {NODE: 1})
        first_new = min(s for s in w.size if s[0] > kill_ns + 5 * 10**8)
        assert spin_until(lambda: w.law_running(after_ns=first_new[0]), 30), 'lq did not take over again'
        spin_until(lambda: False, 2.5)           # a diagnostics period of the new process or two
        assert runner.procs[NODE].pid != old.pid and runner.procs[NODE].poll() is None
        # the state estimator (nothing persisted: it starts again from the next messages)
        kill_state_ns = time.time_ns()
        os.kill(runner.procs['state_estimator'].pid, signal.SIGKILL)
        assert runner.procs['state_estimator'].wait(timeout=10) == -signal.SIGKILL
        assert spin_until(lambda: runner.restarts.get('state_estimator') == 1
                          and any(s > kill_state_ns + 5 * 10**8 for s in w.state), 60), \
            'the state estimator did not come back' + graph_util.log_tails(logs, {'state_estimator': 1})
        # the first state message seen may be the new process's n-th (this test's subscription matches its
        # publisher late on a loaded machine): its first one came n batches (10 ms each) earlier
        seen_state = min(s for s in w.state if s > kill_state_ns + 5 * 10**8)
        assert w.state_seq[seen_state] < UNSEEN_MAX, \
            f'the first {w.state_seq[seen_state]} state messages were not seen'
        first_state = seen_state - w.state_seq[seen_state] * PERIOD_NS
        assert spin_until(lambda: w.law_running(after_ns=first_state), 30), \
            'lq did not take over after the state estimator restart'
        runner.stop()
        assert runner.codes[NODE] == 0, graph_util.log_tails(logs, runner.codes)
    at_shutdown = load_state(state, NODE, vid)
    ex.shutdown()
    node.destroy_node()
    # ---- the estimate before the kill had moved away from the initial guess
    assert abs(persisted.alpha_hat_filtered - GUESS) > 1e-3, persisted
    assert persisted.traverses >= 3
    # ---- while it was gone: industrial, from about one period after the last estimate
    old_sizes = [s for s in w.size if s[0] <= kill_ns + 5 * 10**8]
    last_old = max(s[0] for s in old_sizes)
    rows = w.status
    fb = next(r for r in rows if r[0] > last_old and r[2])
    assert fb[1] == 'industrial' and fb[0] - last_old <= 3 * PERIOD_NS, (fb, last_old)
    # the new process's first estimate (seq 0; the grid is 10 ms): see below
    new0 = first_new[0] - first_new[4] * PERIOD_NS
    gone = [r for r in rows if fb[0] <= r[0] < new0]
    assert len(gone) > 100, len(gone)
    assert all(r[1] == 'industrial' and r[2] for r in gone), [r for r in gone if not r[2]][:3]
    assert any('estimation/backlash/size' in r[3] for r in rows if last_old < r[0] <= fb[0])
    # ---- the first estimate after the restart is the persisted one, not the initial guess. Its
    # seq counts the new process's estimates from 0; the first ones can be published before this
    # test's subscription has matched the new publisher (measured: 0 to 95 unseen; 339 state messages
    # once, see UNSEEN_MAX), then the first seen is the n-th. Until the restored filter estimates the
    # other side, alpha_hat is held (the wait mode, then the estimation on the first side moves both
    # offsets together):
    # the filtered alpha after n + 1 low-pass steps is a + (af - a)(1 - LP)^(n + 1).
    assert first_new[0] - last_old > 10**9, 'respawn_delay 1 s'
    n = first_new[4]
    assert n < UNSEEN_MAX, f'the first {n} estimates of the new process were not seen'
    a, af = persisted.alpha_hat, persisted.alpha_hat_filtered
    assert first_new[1] == pytest.approx(a, abs=1e-10)
    assert first_new[2] == pytest.approx(a + (af - a) * (1 - LP) ** (n + 1), abs=1e-10)
    assert first_new[3] == persisted.traverses, 'the count moves on with the first traverse the new process measures'
    # ---- the loop recovers: lq again, on the restored traverse count
    back = next(r for r in rows if r[0] > first_new[0] and r[1] == 'lq' and not r[2])
    assert all(s[3] >= 3 for s in w.size if first_new[0] <= s[0] <= back[0])
    print(f'restart: fallback {(fb[0] - last_old) * 1e-6:.0f} ms after the last estimate; estimates back '
          f'{(first_new[0] - kill_ns) * 1e-9:.2f} s after the kill; lq back {(back[0] - first_new[0]) * 1e-9:.2f} s '
          f'later; alpha_hat {persisted.alpha_hat:.6f} rad restored ({persisted.traverses} traverses); first seen: '
          f'estimate {n}')
    # ---- /diagnostics of the new process said it restored, from which file, which alpha
    restored = [d for d in w.diag if d.get('state_restored') == 'True']
    assert restored, w.diag[-1:]
    d = restored[-1]
    assert d['state_file'] == str(state) and float(d['restored_alpha_hat']) == pytest.approx(
        persisted.alpha_hat, rel=1e-5)
    print('state file write cost (ms, last / max):', d['state_write_ms'], '/', d['state_write_ms_max'],
          'writes', d['state_writes'])
    assert int(d['state_writes']) >= 1 and d['state_write_errors'] == '0'
    # ---- the state estimator: fallback while gone, lq again once it is back
    last_state = max(s for s in w.state if s <= kill_state_ns + 5 * 10**8)
    fb2 = next(r for r in rows if r[0] > last_state and r[2])
    assert fb2[1] == 'industrial' and fb2[0] - last_state <= 3 * PERIOD_NS, (fb2, last_state)
    assert all(r[2] for r in rows if fb2[0] <= r[0] < first_state)
    print('decisions after the state estimator kill:',
          [(round((r[0] - kill_state_ns) * 1e-9, 2), r[3]) for r in rows if r[0] > kill_state_ns and r[3]])
    back2 = next(r for r in rows if r[0] > first_state and r[1] == 'lq' and not r[2])
    print(f'state estimator restart: fallback {(fb2[0] - last_state) * 1e-6:.0f} ms after its last estimate, '
          f'estimates back {(first_state - kill_state_ns) * 1e-9:.2f} s after the kill, lq back '
          f'{(back2[0] - first_state) * 1e-9:.2f} s later')
    # ---- the clean shutdown persisted the newest estimate
    assert at_shutdown.stamp_ns >= max(s[0] for s in w.size) and at_shutdown.traverses >= persisted.traverses
