"""Pip-only runner: start a node graph, one process per node.

``python -m powertrain_sim.run_graph --config sim_open_loop.yaml`` reads the
same graph file as ``ros2 launch powertrain_sim graph.launch.py``, starts
every node as its own process (``python -m PACKAGE.nodes.EXECUTABLE
--ros-args ...``) with the same parameter files, forwards their logs with a
``[name]`` prefix (and to ``--log-dir``), and stops all of them cleanly --
SIGINT, then SIGTERM, then SIGKILL -- on Ctrl-C, when one of them exits, or
after ``--timeout``. The exit code is 0 only if every node exited cleanly.

A node with ``respawn: true`` in the graph file (or named by ``--respawn``)
that exits -- a crash, a kill -- is started again after its
``respawn_delay`` (s) instead, counted and logged (``run_graph: restarted
'size_estimator' (exit code -9), restart 1``); Ctrl-C still stops everything.

Every process gets ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` unless the
caller set it, so DDS traffic stays on this machine.
"""
from __future__ import annotations

import argparse
import functools
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Optional, Sequence

import yaml

from backlash_common.cli import run_main
from .graph import GraphSpec, NodeSpec, chrt_prefix, load_graph, set_respawn
from backlash_common.yamlio import safe_load

#: in a graph's log folder: the machine's busy threads when nodes had to be killed (GraphRunner.stop)
BUSY_THREADS = 'busy_threads.txt'

__all__ = ['GraphRunner', 'realtime_permitted', 'node_command', 'node_ros_args', 'parse_set', 'parse_names',
           'build_parser', 'main']


@functools.cache
def realtime_permitted() -> bool:
    """Whether ``chrt -r`` (SCHED_RR) may be used here (checked once per process, with ``chrt -r 1 true``)."""
    try:
        return subprocess.run(chrt_prefix(1) + ['true'], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.SubprocessError):
        return False


def node_command(node: NodeSpec, namespace: str, inline_file: Optional[Path]) -> list:
    """Command line that starts one node."""
    return [sys.executable, '-m', node.module] + node_ros_args(node, namespace, inline_file)


def node_ros_args(node: NodeSpec, namespace: str, inline_file: Optional[Path]) -> list:
    """``--ros-args ...`` of one node: name, namespace, parameter files, remappings."""
    cmd = ['--ros-args', '-r', f'__node:={node.name}']
    if namespace:
        cmd += ['-r', f'__ns:=/{namespace.strip("/")}']
    for f in node.params:
        cmd += ['--params-file', str(f)]
    if inline_file is not None:
        cmd += ['--params-file', str(inline_file)]
    for src, dst in node.remap.items():
        cmd += ['-r', f'{src}:={dst}']
    return cmd


def inline_params(node: NodeSpec, folder: Path) -> Optional[Path]:
    """The node's graph-file parameters as a ROS parameter file ``folder/NAME.yaml`` (None: it has none)."""
    if not node.parameters:
        return None
    path = Path(folder) / f'{node.name}.yaml'
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': node.parameters}}))
    return path


def graph_env(extra: Optional[dict] = None) -> dict:
    """Environment of the node processes."""
    env = dict(os.environ)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    env.setdefault('PYTHONUNBUFFERED', '1')
    env.setdefault('OPENBLAS_NUM_THREADS', '1')
    env.setdefault('RCUTILS_LOGGING_BUFFERED_STREAM', '0')
    env.update(extra or {})
    return env


class GraphRunner:
    """Run the nodes of a graph as separate processes.

    Parameters
    ----------
    spec : GraphSpec
        The graph.
    log_dir : path, optional
        Folder for one log file per node.
    echo : bool
        Forward the node logs to stdout with a ``[name]`` prefix.
    env : dict, optional
        Extra environment variables (for example ``ROS_DOMAIN_ID``).
    composed : bool
        Run every node that is not the simulator's (package other than
        ``powertrain_sim``: the in-vehicle nodes) in one process named
        ``vehicle``, all on one executor, as a ROS 2 component container
        would (:mod:`backlash_common.container`); the simulator's nodes keep
        a process each.

    A node with ``priority`` in the graph file runs under ``chrt -r
    PRIORITY`` (SCHED_RR, :func:`~powertrain_sim.graph.chrt_prefix`: every
    thread of the process, DDS's included),
    where that is permitted; otherwise at normal priority, with a warning.

    A node with ``respawn`` is started again ``respawn_delay`` s after it
    exits (by :meth:`poll`, so while :meth:`wait` runs), until
    :meth:`stop`; ``restarts`` counts the restarts per node. Composed, the
    ``vehicle`` process respawns if any of its nodes asks for it.
    """

    def __init__(self, spec: GraphSpec, log_dir: Optional[Path] = None, echo: bool = True,
                 env: Optional[dict] = None, composed: bool = False):
        self.spec = spec
        self.log_dir = Path(log_dir) if log_dir else None
        self.echo = echo
        self.env = graph_env(env)
        self.procs: dict = {}
        self.codes: dict = {}
        self.cmds: dict = {}           # name -> command line (for a restart)
        self.respawn: dict = {}        # name -> respawn_delay (s), for the nodes that respawn
        self.restarts: dict = {}       # name -> restarts so far
        self._due: dict = {}           # name -> (monotonic s of the restart, exit code)
        self._stopping = False
        self.stopped_by_us: set = set()
        self.killed: set = set()          # nodes that needed SIGUSR1/SIGKILL to stop
        self.first_exit = None            # (name, exit code) of the first node that exited on its own
        self._threads: list = []
        self._tmp = tempfile.TemporaryDirectory(prefix='backlash_graph_')
        self._lock = threading.Lock()
        self.composed = composed
        self._rt_ok = None     # chrt works here (checked once, when a node asks for a priority)
        self.width = max([len(n.name) for n in spec.nodes] + [len('vehicle')])

    def start(self) -> 'GraphRunner':
        """Start every node."""
        if self.log_dir:
            self.log_dir.mkdir(parents=True, exist_ok=True)
        composed = []
        priority = 0
        lock = False
        for node in self.spec.nodes:
            inline = inline_params(node, Path(self._tmp.name))
            if self.composed and node.package != 'powertrain_sim':
                composed.append({'name': node.name, 'module': node.module,
                                 'ros_args': node_ros_args(node, self.spec.namespace, inline)})
                priority = max(priority, node.priority)
                lock = lock or bool(node.parameters.get('lock_memory', False))
                if node.respawn:
                    self.respawn['vehicle'] = max(self.respawn.get('vehicle', 0.0), node.respawn_delay)
                continue
            if node.respawn:
                self.respawn[node.name] = node.respawn_delay
            self._spawn(node.name, self._prefix(node.priority)
                        + node_command(node, self.spec.namespace, inline))
        if composed:
            spec_file = Path(self._tmp.name) / 'vehicle.json'
            spec_file.write_text(json.dumps({'nodes': composed, 'lock_memory': lock}))
            self._spawn('vehicle', self._prefix(priority)
                        + [sys.executable, '-m', 'backlash_common.container', str(spec_file)])
        return self

    def _prefix(self, priority: int) -> list:
        """``chrt -r PRIORITY`` where real-time scheduling is permitted, else nothing (with a warning)."""
        if priority <= 0:
            return []
        if self._rt_ok is None:
            self._rt_ok = realtime_permitted()
            if not self._rt_ok:
                print(f'run_graph: real-time priority (SCHED_RR {priority}) is not permitted here '
                      '(chrt failed): the nodes run at normal priority', flush=True)
        return chrt_prefix(priority) if self._rt_ok else []

    def spawn(self, name: str, cmd: list, priority: int = 0) -> None:
        """Start one more process beside the graph's nodes (a vehicle side on CAN, a server):
        logged, polled and stopped like a node; ``priority`` > 0: under ``chrt -r`` where permitted."""
        self._spawn(name, self._prefix(priority) + list(cmd))

    def _spawn(self, name: str, cmd: list, restart: bool = False) -> None:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
        self.procs[name] = proc
        self.cmds[name] = list(cmd)
        th = threading.Thread(target=self._pump, args=(name, proc, 'a' if restart else 'w'), daemon=True)
        th.start()
        self._threads.append(th)

    def _pump(self, name: str, proc: subprocess.Popen, mode: str = 'w') -> None:
        log = open(self.log_dir / f'{name}.log', mode) if self.log_dir else None
        try:
            for raw in iter(proc.stdout.readline, b''):
                line = raw.decode(errors='replace').rstrip('\n')
                if log:
                    log.write(line + '\n')
                    log.flush()
                if self.echo:
                    with self._lock:
                        print(f'[{name:<{self.width}}] {line}', flush=True)
        finally:
            if log:
                log.close()

    def poll(self) -> Optional[str]:
        """Name of a node that has exited, or None; restarts the respawning nodes that are due.

        A respawning node that exits is not reported: it is scheduled for a
        restart ``respawn_delay`` s later (a later call starts it).
        """
        now = time.monotonic()
        for name, (due, code) in list(self._due.items()):
            if now >= due and not self._stopping:
                del self._due[name]
                self.restarts[name] = self.restarts.get(name, 0) + 1
                self._spawn(name, self.cmds[name], restart=True)
                self._say(f'run_graph: restarted {name!r} (exit code {code}), restart {self.restarts[name]}')
        for name, proc in list(self.procs.items()):
            code = proc.poll()
            if code is None or name in self.codes or name in self._due:
                continue
            if name in self.respawn and not self._stopping:
                delay = self.respawn[name]
                self._due[name] = (now + delay, code)
                self._say(f'run_graph: node {name!r} exited (exit code {code}): restarting it in {delay:g} s')
                continue
            self.codes[name] = code
            if not self._stopping and self.first_exit is None:
                self.first_exit = (name, code)
            return name
        return None

    def _say(self, text: str) -> None:
        with self._lock:
            print(text, flush=True)

    def wait(self, timeout: Optional[float] = None) -> int:
        """Wait until a node exits (or the timeout), stop the rest; exit code."""
        end = None if timeout is None else time.monotonic() + timeout
        first = None
        while first is None:
            first = self.poll()
            if first is None and end is not None and time.monotonic() > end:
                print(f'run_graph: timeout after {timeout} s, stopping the graph', flush=True)
                break
            time.sleep(0.05)
        if first is not None:
            code = self.codes[first]
            state = 'finished' if code == 0 else f'FAILED with exit code {code}'
            print(f'run_graph: node {first!r} {state}; stopping the others', flush=True)
        self.stop()
        for name, n in self.restarts.items():
            print(f'run_graph: node {name!r} was restarted {n} time(s)', flush=True)
        return self.exit_code(timed_out=first is None)

    def exit_code(self, timed_out: bool = False) -> int:
        """0 when every node exited cleanly (and no timeout)."""
        bad = {n: c for n, c in self.codes.items()
               if c != 0 and not (n in self.stopped_by_us and c in (-signal.SIGINT, 130))}
        for name in sorted(self.killed & set(bad)):
            # hung in its shutdown after the drive had ended (rclpy 7.1.6, rare: its stack is in its log):
            # what it made is complete, except a recorder's bag (then left without its metadata)
            if self.first_exit is not None and self.first_exit[1] == 0 and name != 'bag_recorder':
                print(f'run_graph: warning: node {name!r} did not stop on SIGINT or SIGTERM after the run '
                      'ended and was killed; its threads\' stacks are at the end of its log', flush=True)
                del bad[name]
        for name, code in bad.items():
            print(f'run_graph: node {name!r} exit code {code}', flush=True)
        return 1 if bad or timed_out else 0

    def stop(self, grace: float = 5.0) -> None:
        """Stop every running node: SIGINT, then SIGTERM, then SIGKILL (and restart none)."""
        self._stopping = True
        self._due.clear()
        for sig, wait in ((signal.SIGINT, grace), (signal.SIGTERM, 2.0), (signal.SIGUSR1, 0.5),
                          (signal.SIGKILL, 2.0)):
            # SIGUSR1: a node that ignored SIGINT and SIGTERM dumps its threads' stacks into its log
            # (faulthandler, backlash_common.ros.run_node) before the SIGKILL
            alive = [n for n, p in self.procs.items() if p.poll() is None]
            if not alive:
                break
            if sig in (signal.SIGUSR1, signal.SIGKILL):
                self.killed.update(alive)
            if sig == signal.SIGUSR1:
                self._note_busy_threads(alive)
            for name in alive:
                self.stopped_by_us.add(name)
                try:
                    self.procs[name].send_signal(sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            while time.monotonic() < end and any(self.procs[n].poll() is None for n in alive):
                time.sleep(0.05)
        for name, proc in self.procs.items():
            if name not in self.codes:
                self.codes[name] = proc.wait()
        for th in self._threads:
            th.join(timeout=2.0)

    def _note_busy_threads(self, alive: list) -> None:
        """Nodes deaf to SIGINT and SIGTERM: the machine's busy threads now (procstat.busy_threads), printed
        and kept in LOG_DIR/busy_threads.txt (a real-time thread spinning starves its peers: which one)."""
        from .procstat import busy_threads
        pids = ', '.join(f'{n} {self.procs[n].pid}' for n in alive)
        text = f'nodes that ignored SIGINT and SIGTERM: {pids}\n' + busy_threads()
        print(f'run_graph: {text}', flush=True)
        if self.log_dir:
            try:
                (self.log_dir / BUSY_THREADS).write_text(text + '\n')
            except OSError:
                pass

    def __enter__(self) -> 'GraphRunner':
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self._tmp.cleanup()


def parse_set(items: Sequence[str]) -> dict:
    """``['node.param=value', ...]`` -> ``{node: {param: value}}`` (values parsed as YAML)."""
    out: dict = {}
    for item in items:
        key, sep, value = item.partition('=')
        node, dot, param = key.partition('.')
        if not sep or not dot or not node or not param:
            raise ValueError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        out.setdefault(node, {})[param] = safe_load(value, f'--set {item!r}')  # YamlError: a ValueError
    return out


def parse_names(items: Sequence[str]) -> list:
    """``['a,b', 'c']`` -> ``['a', 'b', 'c']`` (a repeatable option of comma-separated node names)."""
    return [n.strip() for item in items for n in item.split(',') if n.strip()]


def build_parser() -> argparse.ArgumentParser:
    """The command line of :func:`main`."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.run_graph', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--config', required=True, help='graph file (config/graphs/*.yaml)')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='override a node parameter (repeatable)')
    p.add_argument('--log-dir', type=Path, default=None, help='write one log file per node here')
    p.add_argument('--timeout', type=float, default=None, help='stop the graph after this many wall s')
    p.add_argument('--quiet', action='store_true', help='do not echo the node logs')
    p.add_argument('--composed', action='store_true',
                   help='run the in-vehicle nodes (every node not of powertrain_sim) in one process '
                        '(one executor, as a component container)')
    p.add_argument('--respawn', action='append', default=[], metavar='NODE[,NODE]',
                   help="restart these nodes when they exit, as 'respawn: true' in the graph file does "
                        '(after its respawn_delay, default 1 s; repeatable)')
    p.add_argument('--record', type=Path, default=None, metavar='DIR',
                   help='record the graph topics into the rosbag2 bag DIR (must not exist) with a bag_recorder '
                        'node (on simulated time in lockstep; the plant waits for it)')
    p.add_argument('--topics', nargs='+', default=[], metavar='TOPIC',
                   help='with --record: only these topics (default: every graph topic)')
    p.add_argument('--storage', choices=['mcap', 'sqlite3'], default='mcap', help='with --record: the bag format')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    spec = set_respawn(load_graph(args.config, parse_set(args.set)), parse_names(args.respawn))
    if args.topics and args.record is None:
        raise ValueError('--topics: only with --record DIR')
    if args.record is not None:
        from .graph_record import add_recorder
        spec = add_recorder(spec, args.record, args.topics, args.storage)
    print(f'run_graph: starting {spec.name!r}: ' + ', '.join(n.name for n in spec.nodes), flush=True)
    runner = GraphRunner(spec, args.log_dir, echo=not args.quiet, composed=args.composed)
    with runner:
        try:
            return runner.wait(args.timeout)
        except KeyboardInterrupt:
            print('run_graph: Ctrl-C, stopping the graph', flush=True)
            runner.stop()
            runner.exit_code()
            return 130


if __name__ == '__main__':
    sys.exit(run_main(main))
