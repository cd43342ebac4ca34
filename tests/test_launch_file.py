"""The launch file starts the same nodes with the same parameters as the runner.

``launch``/``launch_ros`` are not installable here (no PyPI wheels), so the
test puts minimal stand-ins for the few classes the launch file uses into
sys.modules, runs ``generate_launch_description()`` and checks the Node
actions it creates against the graph file -- the same file the pip-only
runner reads.
"""
from __future__ import annotations

import importlib.util
import re
import sys
import types
from pathlib import Path

import pytest

from powertrain_sim.graph import load_graph
from powertrain_sim.run_graph import node_command

REPO = Path(__file__).resolve().parents[1]
LAUNCH = REPO / 'src' / 'powertrain_sim' / 'launch' / 'graph.launch.py'
GRAPHS = REPO / 'config' / 'graphs'
REALTIME = REPO / 'src' / 'backlash_controller' / 'launch' / 'closed_loop_realtime.launch.py'


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


class _Shutdown(_Recorder):
    """Stand-in for launch.actions.Shutdown (keyword-only ``reason``)."""


class _Include(_Recorder):
    """Stand-in for launch.actions.IncludeLaunchDescription."""


class _PythonSource(_Recorder):
    """Stand-in for launch.launch_description_sources.PythonLaunchDescriptionSource."""


class _PathJoin(_Recorder):
    """Stand-in for launch.substitutions.PathJoinSubstitution."""


class _FindPackageShare(_Recorder):
    """Stand-in for launch_ros.substitutions.FindPackageShare."""


@pytest.fixture
def fake_modules(monkeypatch):
    """Install the stand-in launch/launch_ros modules into sys.modules."""
    mods = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch.launch_description_sources': types.ModuleType('launch.launch_description_sources'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
        'launch_ros.substitutions': types.ModuleType('launch_ros.substitutions'),
    }
    mods['launch'].LaunchDescription = lambda actions: list(actions)
    mods['launch.actions'].DeclareLaunchArgument = _Recorder
    mods['launch.actions'].OpaqueFunction = _Recorder
    mods['launch.actions'].Shutdown = _Shutdown
    mods['launch.actions'].IncludeLaunchDescription = _Include
    mods['launch.substitutions'].LaunchConfiguration = _LaunchConfiguration
    mods['launch.substitutions'].PathJoinSubstitution = _PathJoin
    mods['launch.launch_description_sources'].PythonLaunchDescriptionSource = _PythonSource
    mods['launch_ros.actions'].Node = _Recorder
    mods['launch_ros.substitutions'].FindPackageShare = _FindPackageShare
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    return mods


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture
def fake_launch(fake_modules):
    return _load(LAUNCH, 'graph_launch')


def _graph_nodes(module, graph: str):
    """The Node actions graph.launch.py builds for ``graph``."""
    actions = module.generate_launch_description()
    opaque = [a for a in actions if 'function' in a.kwargs][0]
    return opaque.kwargs['function']({'graph': graph, 'namespace': ''})


def _included_graph(path: Path) -> str:
    """The graph file a launch file passes to powertrain_sim's graph.launch.py."""
    actions = _load(path, 'launch_' + path.name.split('.')[0]).generate_launch_description()
    includes = [a for a in actions if isinstance(a, _Include)]
    assert len(includes) == 1, f'{path}: expected one IncludeLaunchDescription'
    include = includes[0]
    source = include.args[0]
    assert isinstance(source, _PythonSource)
    join = source.args[0]
    assert isinstance(join, _PathJoin)
    parts = join.args[0]
    assert isinstance(parts[0], _FindPackageShare) and parts[0].args == ('powertrain_sim',)
    assert list(parts[1:]) == ['launch', 'graph.launch.py']
    return dict(include.kwargs['launch_arguments'])['graph']


def test_launch_file_matches_the_runner(fake_launch):
    actions = fake_launch.generate_launch_description()
    args = {a.args[0]: a.kwargs['default_value'] for a in actions if 'default_value' in a.kwargs}
    assert args['graph'] == 'sim_open_loop.yaml'
    opaque = [a for a in actions if 'function' in a.kwargs][0]
    nodes = opaque.kwargs['function']({'graph': 'sim_open_loop.yaml', 'namespace': ''})
    spec = load_graph('sim_open_loop.yaml')
    assert [n.kwargs['name'] for n in nodes] == [n.name for n in spec.nodes]
    for action, node in zip(nodes, spec.nodes):
        kw = action.kwargs
        assert (kw['package'], kw['executable']) == (node.package, node.executable)
        files = [p for p in kw['parameters'] if isinstance(p, str)]
        inline = [p for p in kw['parameters'] if isinstance(p, dict)]
        assert files == [str(p) for p in node.params]
        assert all(Path(f).is_file() for f in files)
        assert inline == ([node.parameters] if node.parameters else [])
        # the runner passes the very same files and values
        cmd = node_command(node, '', None)
        assert [cmd[k + 1] for k, c in enumerate(cmd) if c == '--params-file'] == files


def test_console_scripts_match_runner_modules():
    """setup.py's console scripts are the PACKAGE.nodes.EXECUTABLE mains the runner starts."""
    text = (LAUNCH.parents[1] / 'setup.py').read_text()
    for node in load_graph('sim_open_loop.yaml').nodes:
        assert f"'{node.executable} = {node.module}:main'" in text
        importlib.import_module(node.module.replace('.nodes.', '.nodes.'))


@pytest.mark.parametrize('graph', ['sim_closed_loop.yaml', 'sim_closed_loop_realtime.yaml'])
def test_every_node_shuts_the_launch_down_on_exit(fake_launch, graph):
    """As run_graph does, one node exiting (the plant, at its duration) ends the graph."""
    nodes = _graph_nodes(fake_launch, graph)
    spec = load_graph(graph)
    assert [n.kwargs['name'] for n in nodes] == [n.name for n in spec.nodes]
    for action in nodes:
        name = action.kwargs['name']
        on_exit = action.kwargs.get('on_exit')
        entries = on_exit if isinstance(on_exit, (list, tuple)) else [on_exit]
        shutdowns = [e for e in entries if isinstance(e, _Shutdown)]
        assert shutdowns, f'{name}: on_exit is not a Shutdown: {on_exit!r}'
        for sd in shutdowns:
            assert not sd.args  # Shutdown's reason is keyword-only
            reason = str(sd.kwargs.get('reason', ''))
            assert re.search(rf'\b{re.escape(name)}\b', reason), (name, reason)
            others = [n.name for n in spec.nodes if n.name != name]
            assert not any(re.search(rf'\b{re.escape(o)}\b', reason) for o in others), reason


def test_node_arguments_unchanged_besides_on_exit(fake_launch):
    """Adding on_exit keeps the other Node arguments as they were."""
    for action in _graph_nodes(fake_launch, 'sim_closed_loop.yaml'):
        assert set(action.kwargs) == {
            'package', 'executable', 'name', 'namespace', 'parameters', 'remappings',
            'output', 'emulate_tty', 'on_exit'}
        assert action.kwargs['output'] == 'screen' and action.kwargs['emulate_tty'] is True


def test_closed_loop_realtime_launch_includes_the_realtime_graph(fake_modules):
    assert _included_graph(REALTIME) == 'sim_closed_loop_realtime.yaml'
    doc = _load(REALTIME, 'closed_loop_realtime_launch').__doc__
    assert 'python -m powertrain_sim.run_graph --config sim_closed_loop_realtime.yaml' in doc


def _including_launch_files():
    return sorted(p for p in REPO.glob('src/*/launch/*.launch.py')
                  if p != LAUNCH and 'graph.launch.py' in p.read_text())


def test_launch_files_name_existing_graph_files(fake_modules):
    """Every launch file that includes graph.launch.py names a graph in config/graphs/."""
    files = _including_launch_files()
    assert REALTIME in files and len(files) >= 3
    for path in files:
        graph = _included_graph(path)
        assert (GRAPHS / graph).is_file(), f'{path.relative_to(REPO)}: no config/graphs/{graph}'
        assert load_graph(graph).nodes


def test_realtime_priority_runs_the_node_under_chrt(fake_launch):
    """A graph node with ``priority`` gets ``prefix='chrt -r N'`` in the launch, like the runner's command."""
    from powertrain_sim.run_graph import GraphRunner
    spec = load_graph('sim_closed_loop_realtime.yaml')
    assert all(n.priority > 0 for n in spec.nodes), 'the real-time graph asks for a real-time priority'
    for action, node in zip(_graph_nodes(fake_launch, 'sim_closed_loop_realtime.yaml'), spec.nodes):
        assert action.kwargs['prefix'] == f'chrt -r {node.priority}'
    runner = GraphRunner(spec, echo=False)
    runner._rt_ok = True            # as where chrt is permitted
    assert runner._prefix(50) == ['chrt', '-r', '50'] and runner._prefix(0) == []
    runner._rt_ok = False           # not permitted: normal priority, never a failing command
    assert runner._prefix(50) == []


def test_a_process_with_a_priority_runs_round_robin_where_permitted(tmp_path):
    """The runner's real-time processes run SCHED_RR at their priority, every thread (policy and priority from
    /proc): equal-priority peers take turns, a spinning thread cannot starve them (powertrain_sim.graph.chrt_prefix)."""
    import time
    from powertrain_sim.graph import GraphSpec
    from powertrain_sim.run_graph import GraphRunner, realtime_permitted
    if not realtime_permitted():
        pytest.skip('chrt -r is not permitted here (needs root or CAP_SYS_NICE)')
    runner = GraphRunner(GraphSpec(name='t', namespace='', nodes=[], source=Path('test')), echo=False,
                         log_dir=tmp_path)
    code = 'import threading, time; threading.Thread(target=time.sleep, args=(30,)).start(); time.sleep(30)'
    runner.spawn('rt', [sys.executable, '-c', code], priority=50)
    pid = runner.procs['rt'].pid
    try:
        end = time.monotonic() + 10
        tasks = []
        while len(tasks) < 2 and time.monotonic() < end:
            time.sleep(0.05)
            tasks = sorted(Path(f'/proc/{pid}/task').iterdir())
        stats = [t.joinpath('stat').read_text().rpartition(')')[2].split() for t in tasks]
        assert len(stats) >= 2 and all((f[38], f[37]) == ('2', '50') for f in stats), stats   # SCHED_RR = 2
    finally:
        runner.procs['rt'].kill()
        runner.stop()


def test_graph_file_refuses_a_bad_priority(tmp_path):
    from powertrain_sim.graph import GraphError
    bad = tmp_path / 'g.yaml'
    bad.write_text('nodes:\n  - {name: plant, package: powertrain_sim, executable: plant, priority: 120}\n')
    with pytest.raises(GraphError, match="priority"):
        load_graph(bad)
