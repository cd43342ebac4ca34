"""The launch file starts the same nodes with the same parameters as the runner.

``launch``/``launch_ros`` are not installable here (no PyPI wheels), so the
test puts minimal stand-ins for the few classes the launch file uses into
sys.modules, runs ``generate_launch_description()`` and checks the Node
actions it creates against the graph file -- the same file the pip-only
runner reads.
"""
from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest

from powertrain_sim.graph import load_graph
from powertrain_sim.run_graph import node_command

LAUNCH = Path(__file__).resolve().parents[1] / 'src' / 'powertrain_sim' / 'launch' / 'graph.launch.py'


class _Recorder:
    def __init__(self, *args, **kwargs):
        self.args = args
        self.kwargs = kwargs


class _LaunchConfiguration:
    def __init__(self, name):
        self.name = name

    def perform(self, context):
        return context[self.name]


@pytest.fixture
def fake_launch(monkeypatch):
    mods = {
        'launch': types.ModuleType('launch'),
        'launch.actions': types.ModuleType('launch.actions'),
        'launch.substitutions': types.ModuleType('launch.substitutions'),
        'launch_ros': types.ModuleType('launch_ros'),
        'launch_ros.actions': types.ModuleType('launch_ros.actions'),
    }
    mods['launch'].LaunchDescription = lambda actions: list(actions)
    mods['launch.actions'].DeclareLaunchArgument = _Recorder
    mods['launch.actions'].OpaqueFunction = _Recorder
    mods['launch.substitutions'].LaunchConfiguration = _LaunchConfiguration
    mods['launch_ros.actions'].Node = _Recorder
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location('graph_launch', LAUNCH)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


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
