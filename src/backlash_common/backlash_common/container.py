"""Composed mode: several nodes in one process, on one executor (as a component container).

``python -m backlash_common.container SPEC.json`` starts the nodes that
``SPEC.json`` lists::

    {"executor": "events", "lock_memory": true,
     "nodes": [{"name": "engine_prefilter",
                "module": "backlash_estimator.nodes.pulse_prefilter",
                "ros_args": ["--ros-args", "-r", "__node:=engine_prefilter",
                             "--params-file", "config/estimator.yaml", ...]}, ...]}

Each node module names its node class ``NODE_CLASS``; the class is built
with the node's own ``--ros-args`` (name, namespace, parameter files,
remappings), exactly what its own process would get, and all of them spin
on one executor. ``python -m powertrain_sim.run_graph --composed`` writes
such a file for the in-vehicle nodes of a graph. Messages between the nodes
still go through DDS (rclpy has no intra-process transport); what the
container saves is the per-process overhead (interpreter, executor
wake-ups, DDS participants). Exit code 2 with a one-line error naming the
node when one of them cannot start.
"""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

from .cli import single_threaded_blas

single_threaded_blas()

__all__ = ['main', 'load_spec', 'build_node']


def load_spec(path: str) -> dict:
    """The container file, checked (a clear error names the file and entry)."""
    try:
        spec = json.loads(Path(path).read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f'{path}: cannot read the container file ({exc})') from exc
    nodes = spec.get('nodes') if isinstance(spec, dict) else None
    if not isinstance(nodes, list) or not nodes:
        raise ValueError(f"{path}: expected a mapping with a non-empty list under 'nodes'")
    for k, entry in enumerate(nodes):
        if not (isinstance(entry, dict) and isinstance(entry.get('module'), str)
                and isinstance(entry.get('ros_args'), list)):
            raise ValueError(f"{path}: nodes[{k}]: expected keys 'module' (str) and 'ros_args' (list)")
    return spec


def build_node(module: str, ros_args: Sequence[str]):
    """The ``NODE_CLASS`` of ``module`` built with the node's own ``--ros-args`` (rclpy initialised)."""
    cls = getattr(importlib.import_module(module), 'NODE_CLASS')
    return cls(cli_args=list(ros_args), use_global_arguments=False)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    from .ros import ParameterError, close_node, spin_nodes, start_shutdown_watchdog
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 1:
        print('usage: python -m backlash_common.container SPEC.json', file=sys.stderr)
        return 2
    try:
        spec = load_spec(argv[0])
    except ValueError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return 2
    rclpy.init()
    start_shutdown_watchdog()
    nodes = []
    code = 0
    name = '?'
    try:
        for entry in spec['nodes']:
            name = entry.get('name', entry['module'])
            nodes.append(build_node(entry['module'], entry['ros_args']))
        spin_nodes(nodes, spec.get('executor', 'events'), lock=bool(spec.get('lock_memory', False)))
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ParameterError, ValueError, FileNotFoundError) as exc:
        if rclpy.ok():
            print(f'error: node {name}: {exc}', file=sys.stderr, flush=True)
            code = 2
    except Exception:  # noqa: BLE001 - see backlash_common.ros.run_node
        if rclpy.ok():
            raise
    finally:
        for node in nodes:
            close_node(node)
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
