"""Demo: an open-loop tip-in through the ROS 2 graph (thesis Fig. 3.1).

``python -m powertrain_sim.demo --out results/demo`` (what ``make demo``
runs) starts the ``plant`` and ``scenario`` nodes as separate processes in
lockstep, records ``sim/truth`` and the torque requests in this process,
prints the SPEC section 5 metrics of the tip-in, and writes

- ``OUT/summary.json`` -- the metrics (keys as in SPEC section 5), the
  run's settings and a cross-check against the ROS-free core;
- ``OUT/tip_in.png`` -- acceleration with reference, requested and
  delivered torque, jerk (the three panels of Fig. 3.1);
- ``OUT/truth.csv``, ``OUT/ecs.csv`` and ``OUT/logs/`` (node logs).

``OUT`` is written whole or not at all: the run writes into a temporary
folder beside it (node logs included), renamed onto ``OUT`` at the end; an
interrupted run (Ctrl-C, SIGTERM) leaves a previous ``OUT`` untouched, a
finished one replaces it as a whole. A folder no backlash command wrote is
refused unless ``--force``. When the graph fails, ``OUT`` is left as it was
and the node logs go to ``OUT.failed-logs/``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Iterable, Optional, Sequence

from backlash_common.cli import bounded_float, run_main, single_threaded_blas
from backlash_common.outdir import ResultDir, add_out_options, check_target

single_threaded_blas()
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402

from .graph import load_graph  # noqa: E402
from .metrics import METRIC_KEYS, manoeuvre_metrics  # noqa: E402
from .plant import PlantConfig  # noqa: E402
from .plots import plot_manoeuvre  # noqa: E402
from .run_graph import BUSY_THREADS, GraphRunner  # noqa: E402
from .scenarios import OpenLoopTorque, check_drivable, tip_in  # noqa: E402
from .simulate import simulate  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402

__all__ = ['record_graph', 'format_metrics', 'GraphFailed', 'keep_failed_logs', 'main']

#: option ranges (argparse types; ``.text`` is the range for the help)
T0 = bounded_float('--t0', 0.1, 60, 's')
SECONDS = bounded_float('--seconds', 1, 600, 's')            # a tip-in; a few wall s per simulated s
TIMEOUT = bounded_float('--timeout', 0, 86400, 's', lo_open=True)

UNITS = {'t0': 's', 't_enter': 's', 't_contact': 's', 'traverse_time': 's', 'time_to_contact': 's',
         'impact_speed': 'rad/s', 'contact_jerk': 'm/s^3', 'rise_time': 's', 'settling_time': 's',
         'max_jerk': 'm/s^3'}


def record_graph(config: str, overrides: dict, timeout: float, log_dir: Path,
                 echo: bool = True, recorder_factory=None, progress_every: float = 0.0,
                 on_sample=None, composed: bool = False, extra_nodes=(), transform=None):
    """Run a graph until the plant finishes, recording in this process.

    Parameters
    ----------
    recorder_factory : callable, optional
        Makes the recording node (default
        :class:`~powertrain_sim.nodes.recorder.Recorder`); its ``count()``,
        if it has one, tells how many messages it holds (for the final drain).
    progress_every : float
        Wall seconds between "simulated N s" lines on stderr (0: none).
    on_sample : callable, optional
        ``on_sample(runner, recorder)`` about every 0.5 wall s while the graph
        runs (e.g. a CPU meter reading the processes).
    composed : bool
        Run the in-vehicle nodes in one process (see :class:`~.run_graph.GraphRunner`).
    extra_nodes : sequence of callables
        Factories of more nodes to spin beside the recorder (an observer;
        the caller keeps what its factory made).
    transform : callable, optional
        ``transform(spec) -> spec`` after the overrides (e.g.
        :func:`~.graph_record.add_recorder`: a bag recorder in the graph).

    Returns the recorder (already shut down, its stamps on simulated time) and
    the runner's exit code.
    """
    import rclpy

    from backlash_common.ros import drain, make_executor
    from .nodes.recorder import Recorder
    spec = load_graph(config, overrides)
    if transform is not None:
        spec = transform(spec)
    rclpy.init()
    rec = recorder_factory() if recorder_factory else Recorder('demo_recorder')
    count = getattr(rec, 'count', lambda: rec.truth_msgs + len(rec.requests) + len(rec.ecs))
    executor = make_executor('events')
    extra = [f() for f in extra_nodes]
    for node in [rec] + extra:
        executor.add_node(node)
    try:
        with GraphRunner(spec, log_dir=log_dir, echo=echo, composed=composed) as runner:
            end = time.monotonic() + timeout
            first = None
            last = sampled = time.monotonic()
            while first is None and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
                first = runner.poll()
                now = time.monotonic()
                if on_sample is not None and now - sampled >= 0.5:
                    sampled = now
                    on_sample(runner, rec)
                sim_t = _sim_time(rec)
                if progress_every and now - last > progress_every and sim_t:
                    last = now
                    print(f'demo: simulated {sim_t:.1f} s', file=sys.stderr, flush=True)
            # messages still queued for us
            drain(rec, count, executor=executor)
            getattr(rec, 'finish', lambda: None)()
            if first is None:
                print(f'demo: the graph did not finish within {timeout} s', file=sys.stderr)
            runner.stop()
            code = runner.exit_code(timed_out=first is None)
    finally:
        executor.shutdown()
        for node in [rec] + extra:
            node.destroy_node()
        rclpy.try_shutdown()
    return rec, code


def _sim_time(rec) -> float:
    """Simulated time a recorder has seen (s), 0 before any."""
    truth = getattr(rec, 'truth', None)
    if truth is not None:
        return truth['t'][-1] if truth['t'] else 0.0
    return float(getattr(rec, 'sim_t', 0.0))


class GraphFailed(Exception):
    """A demo's graph failed: the result folder is not written (exit code ``code``)."""

    def __init__(self, message: str, code: int = 1):
        super().__init__(message)
        self.code = code


def node_log_tails(log_dir: Path, lines: int = 12, names: Optional[Iterable[str]] = None) -> str:
    """The last ``lines`` lines of the node logs in ``log_dir`` (``NAME.log``), for a failure message.

    ``names``: these nodes' (a missing log says so), default every log there. A node the runner had
    to kill ends its log with its threads' stacks (SIGUSR1, faulthandler): the tail shows where it
    hung. '' when there are no logs."""
    log_dir = Path(log_dir)
    if names is None:
        names = sorted(f.stem for f in log_dir.glob('*.log')) if log_dir.is_dir() else []
    out = []
    for name in names:
        try:
            tail = (log_dir / f'{name}.log').read_text(errors='replace').splitlines()[-lines:] or ['(empty)']
        except FileNotFoundError:
            tail = ['(no log)']
        except OSError as exc:
            tail = [f'(unreadable: {exc})']
        out.append(f'--- {name}:\n' + '\n'.join(tail))
    busy = log_dir / BUSY_THREADS          # the runner had to kill nodes: the machine's busy threads then
    if busy.is_file():
        out.append(f'--- {BUSY_THREADS}:\n' + busy.read_text(errors='replace').rstrip())
    return '\n'.join(out)


def failed_logs(log_dir: Path, out: Path) -> str:
    """The end of a failure message: ``OUT`` kept, where the node logs went and how they end
    (:func:`keep_failed_logs`, :func:`node_log_tails`)."""
    tails = node_log_tails(log_dir)
    logs = keep_failed_logs(log_dir, out)
    return (f'{out} left as it was' + (f'; node logs in {logs}' if logs else '')
            + (f'; they end:\n{tails}' if tails else ''))


def keep_failed_logs(log_dir: Path, out: Path) -> Optional[Path]:
    """Move the node logs of a failed run out of the temporary result folder.

    They go to ``OUT.failed-logs/`` (replaced as a whole), so that ``OUT``
    keeps the previous result and the logs of the failure can still be read.

    Returns
    -------
    Path or None
        The folder of the logs (None when there were none or it cannot be written).
    """
    if not log_dir.is_dir():
        return None
    dest = out.with_name(out.name + '.failed-logs')
    try:
        with ResultDir(dest, command='demo (node logs of a failed run)') as tmp:
            for f in log_dir.iterdir():
                shutil.move(str(f), str(tmp / f.name))
    except (OSError, ValueError) as exc:
        print(f'demo: could not keep the node logs in {dest} ({exc})', file=sys.stderr)
        return None
    return dest


def format_metrics(m: dict) -> str:
    """The metrics as an aligned two-column table."""
    lines = []
    for key in METRIC_KEYS:
        value = m.get(key)
        text = 'n/a (event not reached)' if value is None else f'{value:.4g} {UNITS[key]}'
        lines.append(f'  {key:<16} {text}')
    return '\n'.join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_out_options(p, 'results/demo')
    p.add_argument('--t0', type=T0, default=1.0, help=f'instant of the tip-in ({T0.text}, < --seconds)')
    p.add_argument('--seconds', type=SECONDS, default=4.0, help=f'simulated time ({SECONDS.text})')
    p.add_argument('--timeout', type=TIMEOUT, default=120.0, help=f'wall-time limit ({TIMEOUT.text})')
    p.add_argument('--quiet', action='store_true', help='do not echo the node logs')
    args = p.parse_args(argv)
    if not args.t0 + 0.5 <= args.seconds:
        raise ValueError(f'--t0 {args.t0:g} s: the tip-in must come at least 0.5 s before the end '
                         f'(--seconds {args.seconds:g} s)')
    check_drivable(tip_in(t0=args.t0, duration=args.seconds), default_vehicle())   # (--seconds, --t0)
    out: Path = check_target(args.out, args.force)   # before the graph is started
    try:
        with ResultDir(out, command='demo', force=args.force) as tmp:
            summary, png = _run(args, tmp, out)
    except GraphFailed as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return exc.code
    print('\nSPEC section 5 metrics of the open-loop tip-in:')
    print(format_metrics(summary))
    print(f'\n  graph run vs ROS-free core: max |theta_b difference| = '
          f'{summary["graph_vs_core_max_theta_b_diff_rad"]:.3g} rad ({summary["truth_samples"]} truth samples at '
          f'{summary["truth_rate_hz"]:.0f} Hz, {summary["wall_time_s"]:.1f} s wall)')
    print(f'\nwrote {out / "summary.json"}, {out / png.name}, {out / "truth.csv"}')
    return 0


def _run(args, tmp: Path, out: Path) -> tuple[dict, Path]:
    """The graph run, the metrics and every file, into the temporary folder ``tmp``."""
    overrides = {
        'plant': {'duration': args.seconds,
                  'wait_topics': ['powertrain/engine/torque', 'sim/truth', 'sim/scenario_ready']},
        'scenario': {'t0': args.t0, 'seconds': args.seconds},
    }
    print(f'demo: open-loop tip-in at t0 = {args.t0} s through the ROS 2 graph '
          '(plant + scenario in lockstep) ...', flush=True)
    wall = time.monotonic()
    rec, code = record_graph('sim_open_loop.yaml', overrides, args.timeout, tmp / 'logs',
                             echo=not args.quiet)
    wall = time.monotonic() - wall
    truth = rec.truth_arrays()
    n = len(truth['t'])
    if code != 0 or n == 0:
        raise GraphFailed(f'the graph failed (exit code {code}, {n} truth samples); ' + failed_logs(tmp / 'logs', out))
    rec.out_dir = str(tmp)
    rec.save()
    vehicle = default_vehicle()
    profile = tip_in(t0=args.t0, duration=args.seconds)
    a_ref = profile.accels[-1]
    m = manoeuvre_metrics(truth, args.t0, a_ref, t_end=args.seconds, i_gear=vehicle.i)
    # cross-check: the same scenario on the ROS-free core
    drv = OpenLoopTorque(vehicle, PlantConfig().road, profile)
    core = simulate(vehicle, lambda t, s: drv(t), args.seconds, v0=profile.v0, a0=profile.accels[0])
    k = min(n, len(core.truth['t']))
    same_t = np.allclose(truth['t'][:k], core.truth['t'][:k], atol=1e-9)
    diff = float(np.max(np.abs(truth['theta_b'][:k] - core.truth['theta_b'][:k]))) if same_t else math.inf
    req = np.array([(t, u) for t, _, u in rec.requests]).reshape(-1, 2)
    png = plot_manoeuvre(truth, tmp / 'tip_in.png', args.t0, profile.a_ref,
                         (args.t0 - 0.2, args.t0 + 0.8), request=(req[:, 0], req[:, 1]),
                         title='Open-loop tip-in (step in requested torque), reference car',
                         metrics=m)
    summary = dict(m)
    summary.update({
        'scenario': 'tip_in', 'a_ref': a_ref, 'alpha': float(truth['alpha'][0]),
        'vehicle': vehicle.name, 'truth_samples': n, 'truth_rate_hz': 1.0 / float(np.median(np.diff(truth['t']))),
        'torque_requests': len(rec.requests), 'wall_time_s': wall,
        'graph_vs_core_max_theta_b_diff_rad': diff,
        'jerk_window_s': 0.01, 'units': UNITS,
    })
    (tmp / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary, Path(png)


if __name__ == '__main__':
    sys.exit(run_main(main))
