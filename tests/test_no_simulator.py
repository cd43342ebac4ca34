"""The in-vehicle nodes, the container and the offline replay run without the simulator.

``backlash_estimator`` and ``backlash_controller`` must install and run
without ``powertrain_sim`` (what they share with it lives in
``backlash_common``). Every check here runs the code under test in a child
process in which ``powertrain_sim`` cannot be imported: its entry in
``sys.modules`` is ``None`` (``import powertrain_sim...`` then raises
ImportError) and its folders are taken off PYTHONPATH and
AMENT_PREFIX_PATH. The child reports at exit which ``powertrain_sim``
modules it loaded (none allowed). This test process itself may use the
simulator (to generate a drive for the replay).

- package.xml: no run-time dependency on powertrain_sim, one on backlash_common;
- imports: each node module, the container and the replay import without
  powertrain_sim, and no module they load has an ``import powertrain_sim``
  anywhere in its source (also not inside a function);
- nodes: each node runs as its own process until it publishes /diagnostics,
  stops on SIGINT with exit code 0 and no traceback;
- container: all in-vehicle nodes in one ``backlash_common.container``
  process, the same;
- replay: a recorded drive (with and without truth.csv) is replayed.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
SRC = ROOT / 'src'
NODE_MODULES = ('backlash_estimator.nodes.pulse_prefilter', 'backlash_estimator.nodes.size_estimator',
                'backlash_estimator.nodes.state_estimator', 'backlash_controller.nodes.arbiter',
                'backlash_estimator.nodes.can_bridge')
IMPORT_MODULES = NODE_MODULES + ('backlash_common.container', 'backlash_estimator.replay',
                                 'backlash_estimator.can_replay', 'backlash_estimator.can_log')
MARK = 'POWERTRAIN_SIM_MODULES='
# Prelude of every child: powertrain_sim blocked, the powertrain_sim modules
# actually loaded printed at exit (the None placeholder itself does not count).
BLOCK = ("import sys, atexit; sys.modules['powertrain_sim'] = None; "
         "atexit.register(lambda: print(" + repr(MARK) + " + repr(sorted(m for m, v in "
         "list(sys.modules.items()) if m.split('.')[0] == 'powertrain_sim' and v is not None)), "
         "flush=True)); ")
BAD_STDERR = ('Traceback', 'ImportError', 'ModuleNotFoundError')
BASE_DOMAIN = 73


def child_env(domain: int = BASE_DOMAIN) -> dict:
    """The environment of a child: powertrain_sim off the paths, own domain, localhost only."""
    env = dict(os.environ)
    for var in ('PYTHONPATH', 'AMENT_PREFIX_PATH'):
        if var in env:
            env[var] = os.pathsep.join(p for p in env[var].split(os.pathsep) if 'powertrain_sim' not in p)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               PYTHONUNBUFFERED='1', OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
    return env


def run_module_cmd(module: str, *args: str) -> list:
    """``python -c <block; runpy module as __main__> args...``."""
    code = BLOCK + f"import runpy; runpy.run_module({module!r}, run_name='__main__', alter_sys=True)"
    return [sys.executable, '-c', code, *args]


def sim_modules(stdout: str) -> list:
    """The powertrain_sim modules the child reported at exit (AssertionError if it did not)."""
    lines = [ln for ln in stdout.splitlines() if ln.startswith(MARK)]
    assert lines, f'the child did not report its modules at exit; stdout:\n{stdout[-2000:]}'
    return eval(lines[-1][len(MARK):])  # noqa: S307 - our own repr of a list of str


def config_file(name: str) -> str:
    return str(SRC / 'backlash_common' / 'config' / name)


# ------------------------------------------------------------ package.xml
@pytest.mark.parametrize('package', ['backlash_estimator', 'backlash_controller'])
def test_package_xml_no_runtime_dependency_on_simulator(package):
    root = ET.parse(SRC / package / 'package.xml').getroot()
    deps = {tag: {e.text.strip() for e in root.iter(tag)}
            for tag in ('depend', 'exec_depend', 'build_depend', 'build_export_depend', 'test_depend')}
    for tag in ('depend', 'exec_depend', 'build_depend', 'build_export_depend'):
        assert 'powertrain_sim' not in deps[tag], f'{package}: <{tag}>powertrain_sim'
    assert 'backlash_common' in deps['exec_depend'] | deps['depend']


def test_block_makes_simulator_unimportable():
    """The prelude works: every form of importing powertrain_sim raises ImportError."""
    code = BLOCK + (
        "import importlib\n"
        "for m in ('powertrain_sim', 'powertrain_sim.graph', 'powertrain_sim.run_graph'):\n"
        "    try:\n"
        "        importlib.import_module(m)\n"
        "    except ImportError:\n"
        "        pass\n"
        "    else:\n"
        "        raise SystemExit('imported ' + m)\n"
        "try:\n"
        "    from powertrain_sim.run_graph import graph_env\n"
        "except ImportError:\n"
        "    pass\n"
        "else:\n"
        "    raise SystemExit('imported graph_env')\n")
    p = subprocess.run([sys.executable, '-c', code], env=child_env(), capture_output=True, text=True,
                       timeout=30)
    assert p.returncode == 0, p.stdout + p.stderr
    assert sim_modules(p.stdout) == []


# ---------------------------------------------------------------- imports
_IMPORT_PROBE = BLOCK + r'''
import importlib, json, re
PAT = re.compile(r'^\s*(from\s+powertrain_sim[\s.]|import\s+(.*,\s*)?powertrain_sim\b)', re.M)
report = {}
for name in %r:
    try:
        importlib.import_module(name)
        report[name] = 'ok'
    except Exception as exc:
        report[name] = f'{type(exc).__name__}: {exc}'
loaded = {}
for m, mod in sorted(sys.modules.items()):
    f = getattr(mod, '__file__', None)
    if m.split('.')[0] in ('backlash_common', 'backlash_estimator', 'backlash_controller') and f:
        try:
            hits = [h.group(0).strip() for h in PAT.finditer(open(f).read())]
        except OSError:
            hits = ['<unreadable>']
        loaded[m] = hits
print('IMPORTS=' + json.dumps({'report': report, 'loaded': loaded}), flush=True)
'''


def test_node_modules_import_without_simulator():
    pytest.importorskip('rclpy')
    p = subprocess.run([sys.executable, '-c', _IMPORT_PROBE % (IMPORT_MODULES,)], env=child_env(),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    line = [ln for ln in p.stdout.splitlines() if ln.startswith('IMPORTS=')][-1]
    result = json.loads(line[len('IMPORTS='):])
    print('imports with powertrain_sim blocked:', json.dumps(result['report'], indent=1))
    failed = {m: r for m, r in result['report'].items() if r != 'ok'}
    assert not failed, f'modules that need powertrain_sim: {failed}'
    assert sim_modules(p.stdout) == []
    # the node cores were really loaded, and none of them imports the
    # simulator anywhere (a lazy import inside a function included)
    loaded = result['loaded']
    for core in ('backlash_estimator.channel', 'backlash_estimator.size_estimator',
                 'backlash_estimator.state_estimator', 'backlash_controller.arbiter',
                 'backlash_estimator.chain', 'backlash_common.ros', 'backlash_common.vehicle'):
        assert core in loaded, core
    offenders = {m: hits for m, hits in loaded.items() if hits}
    assert not offenders, f'modules importing powertrain_sim: {offenders}'


# ------------------------------------------------------------- ROS nodes
class DiagWatcher:
    """Subscribes /diagnostics on its own context and domain."""

    def __init__(self, rclpy, domain: int):
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('no_sim_probe', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.names = set()
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                         reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, qos)

    def _on_diag(self, msg) -> None:
        self.names.update(st.name for st in msg.status)

    def seen(self, name: str) -> bool:
        return any(n.rsplit('/', 1)[-1] == name for n in self.names)

    def wait_for(self, names, proc, timeout: float = 25.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end and proc.poll() is None:
            if all(self.seen(n) for n in names):
                return
            self.executor.spin_once(timeout_sec=0.1)
        missing = [n for n in names if not self.seen(n)]
        assert not missing, (f'no /diagnostics from {missing} (exit code {proc.poll()}); '
                             f'got {sorted(self.names)}')

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    return pytest.importorskip('rclpy')


def run_until_diagnostics(rclpy, cmd, names, domain, tmp_path):
    """Start ``cmd``, wait for /diagnostics of every name, SIGINT; (stdout, stderr)."""
    out_path, err_path = tmp_path / 'stdout.txt', tmp_path / 'stderr.txt'
    watcher = DiagWatcher(rclpy, domain)
    with open(out_path, 'w') as out, open(err_path, 'w') as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=err, env=child_env(domain), cwd=tmp_path)
    try:
        try:
            watcher.wait_for(names, proc)
        except AssertionError as exc:
            raise AssertionError(f'{exc}\nstderr:\n{err_path.read_text()[-3000:]}') from None
        proc.send_signal(signal.SIGINT)
        try:
            code = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            pytest.fail(f'{names}: no exit within 10 s of SIGINT\n{err_path.read_text()[-3000:]}')
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        watcher.close()
    stdout, stderr = out_path.read_text(), err_path.read_text()
    assert code == 0, f'exit code {code}\nstderr:\n{stderr[-3000:]}'
    for bad in BAD_STDERR:
        assert bad not in stderr, f'{bad} on stderr:\n{stderr[-3000:]}'
    assert sim_modules(stdout) == []
    return stdout, stderr


#: (module, node name, extra ros args) of the single-node runs
SINGLE = [
    ('backlash_estimator.nodes.pulse_prefilter', 'wheel_prefilter',
     ['--params-file', config_file('estimator.yaml'), '-p', 'sensor:=wheel']),
    ('backlash_estimator.nodes.size_estimator', 'size_estimator',
     ['--params-file', config_file('estimator.yaml')]),
    ('backlash_estimator.nodes.state_estimator', 'state_estimator',
     ['--params-file', config_file('estimator.yaml')]),
    ('backlash_controller.nodes.arbiter', 'arbiter', ['--params-file', config_file('arbiter.yaml')]),
    ('backlash_estimator.nodes.can_bridge', 'can_bridge',
     ['--params-file', config_file('can_bridge.yaml'), '-p', 'autostart:=true']),
]


@pytest.mark.parametrize('offset', range(len(SINGLE)), ids=[s[1] for s in SINGLE])
def test_node_runs_without_simulator(ros, tmp_path, offset):
    module, name, extra = SINGLE[offset]
    cmd = run_module_cmd(module, '--ros-args', '-r', f'__node:={name}', *extra)
    stdout, stderr = run_until_diagnostics(ros, cmd, [name], BASE_DOMAIN + 1 + offset, tmp_path)
    assert 'INFO' in stdout + stderr
    if module.endswith('pulse_prefilter'):
        assert 'wheel prefilter' in stdout + stderr  # -p sensor:=wheel was honoured


CONTAINER_NODES = [
    ('engine_prefilter', 'backlash_estimator.nodes.pulse_prefilter', 'estimator.yaml', 'engine'),
    ('wheel_prefilter', 'backlash_estimator.nodes.pulse_prefilter', 'estimator.yaml', 'wheel'),
    ('size_estimator', 'backlash_estimator.nodes.size_estimator', 'estimator.yaml', None),
    ('state_estimator', 'backlash_estimator.nodes.state_estimator', 'estimator.yaml', None),
    ('arbiter', 'backlash_controller.nodes.arbiter', 'arbiter.yaml', None),
    ('can_bridge', 'backlash_estimator.nodes.can_bridge', 'can_bridge.yaml', None),
]


def test_container_runs_without_simulator(ros, tmp_path):
    nodes = []
    for name, module, params, sensor in CONTAINER_NODES:
        ros_args = ['--ros-args', '-r', f'__node:={name}', '--params-file', config_file(params)]
        if sensor:
            # -p in a node's own cli_args is honoured by rclpy (checked below via the log)
            ros_args += ['-p', f'sensor:={sensor}']
        nodes.append({'name': name, 'module': module, 'ros_args': ros_args})
    spec = tmp_path / 'container.json'
    spec.write_text(json.dumps({'executor': 'events', 'nodes': nodes}))
    assert {n['module'] for n in nodes} == set(NODE_MODULES)
    cmd = run_module_cmd('backlash_common.container', str(spec))
    stdout, stderr = run_until_diagnostics(ros, cmd, [n[0] for n in CONTAINER_NODES],
                                           BASE_DOMAIN + 1 + len(SINGLE), tmp_path)
    log = stdout + stderr
    assert 'engine prefilter' in log and 'wheel prefilter' in log


# ----------------------------------------------------------------- replay
@pytest.fixture(scope='module')
def recorded_drive(tmp_path_factory):
    """A 3 s drive, generated here with the simulator (this process may import it)."""
    generate = pytest.importorskip('powertrain_sim.generate')
    out = tmp_path_factory.mktemp('no_sim') / 'drive'
    assert generate.main([str(out), '--seconds', '3', '--seed', '1', '--quiet']) == 0
    return out


@pytest.mark.parametrize('with_truth', [False, True], ids=['recorded', 'with_truth'])
def test_replay_runs_without_simulator(recorded_drive, tmp_path, with_truth):
    drive = tmp_path / 'drive'
    drive.mkdir()
    for f in recorded_drive.iterdir():
        # a recording from a car has pulses, ECS and the vehicle file only
        if with_truth or f.name in ('engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv', 'vehicle.yaml'):
            (drive / f.name).write_bytes(f.read_bytes())
    out = tmp_path / 'out'
    p = subprocess.run(run_module_cmd('backlash_estimator.replay', str(drive), '--out', str(out), '--quiet'),
                       env=child_env(), capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert p.returncode == 0, p.stdout + p.stderr
    for bad in BAD_STDERR:
        assert bad not in p.stderr, p.stderr
    assert sim_modules(p.stdout) == []
    rows = (out / 'estimates.csv').read_text().splitlines()
    assert rows[0].startswith('t,alpha_hat') and len(rows) > 1000  # 1 kHz estimates of the drive
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['quality'] in ('ok', 'degraded') and summary['alpha_is_estimate']
    assert summary['alpha_hat'] > 0
    assert ('alpha_error' in summary) == with_truth  # the metrics need truth.csv
    assert list(out.glob('*.png'))  # the plots (imported lazily) were drawn too
