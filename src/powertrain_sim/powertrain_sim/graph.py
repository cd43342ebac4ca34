"""Graph description files: which nodes to start with which parameters.

One YAML file describes a node graph; both the launch file (real ROS
installs, ``ros2 launch powertrain_sim graph.launch.py graph:=FILE``) and
the pip-only runner (``python -m powertrain_sim.run_graph --config FILE``)
read it, so the two start the same processes with the same parameters::

    graph: sim_open_loop            # a name, for logs
    namespace: ''                   # optional, applied to every node
    nodes:
      - name: plant                 # node name (must be unique)
        package: powertrain_sim
        executable: plant           # console script = module PACKAGE.nodes.EXECUTABLE
        params: [plant.yaml]        # ROS parameter files, relative to config/
        parameters: {duration: 4.0} # inline overrides (applied last)
        remap: {}                   # topic remappings, from: to
        priority: 0                 # optional: real-time priority (SCHED_RR 1-99; 0 normal)
        respawn: false              # optional: restart the node when it exits (crash or kill)
        respawn_delay: 1.0          # optional: wait this long before the restart (s)

``respawn``/``respawn_delay`` are the names of ros2 launch's ``Node``
arguments. A node without ``respawn`` that exits ends the whole graph.

Parameter files are standard ROS 2 YAML (``/**: ros__parameters: ...``).
"""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any, Optional, Sequence

from backlash_common.yamlio import YamlError, load_yaml_file

from backlash_common.vehicle import config_dir

__all__ = ['NodeSpec', 'GraphSpec', 'load_graph', 'GraphError', 'resolve_config_path', 'set_respawn',
           'chrt_prefix']


def chrt_prefix(priority: int) -> list:
    """The command prefix of a process at real-time ``priority`` (1-99; 0: none): ``chrt -r PRIORITY``.

    SCHED_RR, not SCHED_FIFO: the graph's processes share one priority, and under FIFO a thread that
    spins starves every peer of that priority on its core for as long as it spins. Measured on the
    2-core project VM: a FIFO-50 thread woken every 10 ms was 1.9 s late beside two FIFO-50 spinners
    living 2 s, 134 ms late under RR (the kernel's 100 ms slice); and a graph test hung for 120 s with
    two Fast DDS writer threads (``dds.asyn``) spinning at FIFO 50 in the plant and the scenario and 60
    more of the graph's threads runnable at 0 % of a core (the readers they write to among them).
    Threads that block within their slice -- every node's, normally -- run exactly as under FIFO.
    """
    return ['chrt', '-r', str(int(priority))] if priority > 0 else []

_NAME = re.compile(r'^[A-Za-z][A-Za-z0-9_]*$')


class GraphError(ValueError):
    """A graph file is invalid; the message names the file and entry."""


@dataclasses.dataclass
class NodeSpec:
    """One node of a graph."""

    name: str
    package: str
    executable: str
    params: list = dataclasses.field(default_factory=list)  # absolute paths
    parameters: dict = dataclasses.field(default_factory=dict)
    remap: dict = dataclasses.field(default_factory=dict)
    priority: int = 0  # real-time (SCHED_RR) priority of the process (1-99), 0: normal scheduling
    respawn: bool = False      # restart the process when it exits
    respawn_delay: float = 1.0  # wait before a restart (s)

    @property
    def module(self) -> str:
        """Python module whose ``main()`` is the node's console script."""
        return f'{self.package}.nodes.{self.executable}'


@dataclasses.dataclass
class GraphSpec:
    """A graph: its name, namespace and nodes."""

    name: str
    namespace: str
    nodes: list
    source: Path


def resolve_config_path(name: str | Path, base: Optional[Path] = None) -> Path:
    """Resolve a parameter or graph file name against config/ (or ``base``)."""
    p = Path(name)
    if p.is_absolute() and p.exists():
        return p
    for root in ([base] if base else []) + [config_dir(), config_dir() / 'graphs', Path.cwd()]:
        cand = root / p
        if cand.exists():
            return cand.resolve()
    raise FileNotFoundError(f'{name}: no such file (looked in config/ and the current folder)')


def _check_param_value(src: str, key: str, value: Any) -> None:
    ok = isinstance(value, (bool, int, float, str)) or (
        isinstance(value, list) and all(isinstance(v, (bool, int, float, str)) for v in value))
    if not ok:
        raise GraphError(f'{src}: parameter {key!r}: unsupported value {value!r}')


def load_graph(path: str | Path, overrides: Optional[dict] = None) -> GraphSpec:
    """Load and validate a graph file.

    Parameters
    ----------
    path : path-like
        Graph YAML (absolute, or relative to config/graphs or config/).
    overrides : dict, optional
        ``{node_name: {param: value}}`` applied on top of the file's.
    """
    src = resolve_config_path(path)
    try:
        data = load_yaml_file(src)
    except YamlError as exc:  # names the file, line and column
        raise GraphError(str(exc)) from None
    if not isinstance(data, dict) or not isinstance(data.get('nodes'), list) or not data['nodes']:
        raise GraphError(f'{src}: expected a mapping with a non-empty list under key \'nodes\'')
    unknown = set(data) - {'graph', 'namespace', 'nodes', 'description'}
    if unknown:
        raise GraphError(f'{src}: unknown key {sorted(unknown)[0]!r}')
    nodes = []
    seen = set()
    for k, entry in enumerate(data['nodes']):
        where = f'{src}: nodes[{k}]'
        if not isinstance(entry, dict):
            raise GraphError(f'{where}: expected a mapping')
        bad = set(entry) - {'name', 'package', 'executable', 'params', 'parameters', 'remap', 'priority',
                            'respawn', 'respawn_delay'}
        if bad:
            raise GraphError(f'{where}: unknown key {sorted(bad)[0]!r}')
        for key in ('name', 'package', 'executable'):
            if not isinstance(entry.get(key), str) or not _NAME.match(entry[key]):
                raise GraphError(f'{where}: key {key!r} must be a ROS name, got {entry.get(key)!r}')
        if entry['name'] in seen:
            raise GraphError(f'{where}: duplicate node name {entry["name"]!r}')
        seen.add(entry['name'])
        params = entry.get('params') or []
        if not isinstance(params, list):
            raise GraphError(f'{where}: key \'params\' must be a list of files')
        files = [resolve_config_path(p, src.parent) for p in params]
        for f in files:  # a malformed parameter file: named here, not by rcl at node start
            try:
                load_yaml_file(f)
            except YamlError as exc:
                raise GraphError(f'{where}: parameter file {exc}') from None
        inline = dict(entry.get('parameters') or {})
        inline.update((overrides or {}).get(entry['name'], {}))
        for key, value in inline.items():
            _check_param_value(where, key, value)
        remap = entry.get('remap') or {}
        if not isinstance(remap, dict):
            raise GraphError(f'{where}: key \'remap\' must be a mapping')
        priority = entry.get('priority', 0)
        if isinstance(priority, bool) or not isinstance(priority, int) or not 0 <= priority <= 99:
            raise GraphError(f'{where}: key \'priority\' must be a whole number in [0, 99] (SCHED_RR), '
                             f'got {priority!r}')
        respawn = entry.get('respawn', False)
        if not isinstance(respawn, bool):
            raise GraphError(f'{where}: key \'respawn\' must be true or false, got {respawn!r}')
        delay = entry.get('respawn_delay', 1.0)
        if isinstance(delay, bool) or not isinstance(delay, (int, float)) or not 0 <= delay <= 3600:
            raise GraphError(f'{where}: key \'respawn_delay\' must be a number of seconds in [0, 3600], '
                             f'got {delay!r}')
        nodes.append(NodeSpec(entry['name'], entry['package'], entry['executable'], files, inline,
                              {str(a): str(b) for a, b in remap.items()}, priority, respawn, float(delay)))
    unknown_nodes = set(overrides or {}) - seen
    if unknown_nodes:
        raise GraphError(f'{src}: override for unknown node {sorted(unknown_nodes)[0]!r}')
    return GraphSpec(str(data.get('graph', src.stem)), str(data.get('namespace', '') or ''), nodes, src)


def set_respawn(spec: GraphSpec, names: Sequence[str]) -> GraphSpec:
    """Turn ``respawn`` on for the nodes ``names`` (the runner's ``--respawn``); GraphError names an unknown one."""
    known = {n.name: n for n in spec.nodes}
    for name in names:
        if name not in known:
            raise GraphError(f'{spec.source}: --respawn {name!r}: no such node (nodes: {", ".join(known)})')
        known[name].respawn = True
    return spec
