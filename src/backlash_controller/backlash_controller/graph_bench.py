"""The closed loop in real time, measured: ``make bench`` graph suite and ``demo --realtime``.

:func:`measure_realtime` runs ``config/graphs/sim_closed_loop_realtime.yaml``
(plant paced by the wall clock, every node its own process, or with
``composed`` the in-vehicle nodes in one) with the plant's, the state
estimator's and the arbiter's timing logs on, one external
:class:`~backlash_controller.observer.Observer` (``powertrain/engine/torque``,
``powertrain/torque_request``, ``control/status``, ``/diagnostics``) and a
CPU meter reading every process from the operating system, and returns the
figures of issue 9 (keys of ``results/bench/graph.json``):

``plant_lag_max_ms``, ``stale_fallback_periods``, ``cpu_cores`` (per
node) and ``cpu_cores_vehicle`` (prefilters, estimators, arbiter),
``request_latency_p50_ms``, ``request_latency_p99_ms``,
``pulse_to_state_latency_p99_ms``, ``lost_messages`` (and per topic and
node in ``lost_by_topic``).

:func:`bench_graph` is the benchmark: 300 s of the graph (the issue asks
for the figures over 120 s and for no loss over 5 minutes: one 5-minute
run gives both), targets checked.

``python -m backlash_controller.graph_bench [--seconds S] [--composed]
[--set NODE.PARAM=VALUE ...] [--out FILE.json]`` measures one variant of
the graph (how BENCHMARKS.md's table of design choices was measured: for
example ``--set engine_prefilter.executor=single_threaded``).
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

from backlash_common.bench import Figure, machine_info, print_table
from backlash_common.cli import run_main

__all__ = ['measure_realtime', 'bench_graph', 'VEHICLE_NODES', 'REALTIME_GRAPH', 'main']

REALTIME_GRAPH = 'sim_closed_loop_realtime.yaml'
#: the nodes that run in the car (their CPU is the budget)
VEHICLE_NODES = ('engine_prefilter', 'wheel_prefilter', 'size_estimator', 'state_estimator', 'arbiter')


def measure_realtime(overrides: Optional[dict] = None, seconds: float = 120.0, log_dir: Optional[Path] = None,
                     recorder_factory: Optional[Callable] = None, echo: bool = False, composed: bool = False,
                     warmup: float = 5.0, law: str = 'lq', config: str = REALTIME_GRAPH,
                     timing_dir: Optional[Path] = None, record: Optional[Path] = None) -> tuple:
    """Run the real-time closed loop for ``seconds`` and measure it.

    Returns (figures, recorder or None, observer, exit code); exit code
    non-zero: the figures are only ``log_tails`` (the node logs' ends). ``warmup``:
    simulated seconds left out of the CPU and latency window at the start.
    ``timing_dir``: keep the nodes' timing logs there (default: a temporary
    folder, removed). ``record``: a ``bag_recorder`` records the graph topics
    into this bag (as ``run_graph --record``); its CPU is in ``cpu_cores``
    (``bag_recorder``), not in ``cpu_cores_vehicle``.
    """
    from powertrain_sim.demo import node_log_tails, record_graph
    from powertrain_sim.graph import load_graph
    from powertrain_sim.graph_record import add_recorder
    from powertrain_sim.procstat import CpuMeter, StallProbe

    from .observer import TOPICS, Observer
    from .rt_figures import fallback_after_takeover, timing_figures
    tmp = Path(tempfile.mkdtemp(prefix='backlash_rt_'))
    timing = Path(timing_dir) if timing_dir else tmp / 'timing'
    ov = {k: dict(v) for k, v in (overrides or {}).items()}
    base = load_graph(config).nodes[0].parameters.get('wait_topics', [])
    # the plant starts once this process's subscriptions are matched too
    wait = list(base) + list(TOPICS) + (['control/status:2', 'sim/truth'] if recorder_factory else [])
    ov.setdefault('plant', {}).update({'duration': seconds, 'timing_log': str(timing),
                                       'wait_topics': wait, 'start_delay': 1.0})
    ov.setdefault('scenario', {}).setdefault('seconds', seconds)
    for node in ('state_estimator', 'arbiter'):
        ov.setdefault(node, {})['timing_log'] = str(timing)
    meter = CpuMeter()
    made = {}

    def observer():
        made['observer'] = Observer()
        return made['observer']

    def sample(runner, rec):
        obs = made.get('observer')
        meter.sample({n: p.pid for n, p in runner.procs.items()}, obs.sim_t if obs else 0.0)

    transform = None if record is None else (lambda spec: add_recorder(spec, Path(record)))
    probe = StallProbe(tmp / 'stalls.csv').start()
    try:
        if recorder_factory is None:
            rec, code = record_graph(config, ov, seconds * 1.5 + 120, log_dir or tmp / 'logs', echo=echo,
                                     recorder_factory=observer, on_sample=sample, composed=composed,
                                     transform=transform)
            obs, rec = rec, None
        else:
            rec, code = record_graph(config, ov, seconds * 1.5 + 120, log_dir or tmp / 'logs', echo=echo,
                                     recorder_factory=recorder_factory, on_sample=sample, composed=composed,
                                     extra_nodes=[observer], progress_every=10.0, transform=transform)
            obs = made.get('observer')              # None: the graph failed before it was made
        stalls = probe.stop()
        if code != 0:
            # no timing logs to read (a node that hung never wrote its own): the figures say why
            return {'log_tails': node_log_tails(log_dir or tmp / 'logs')}, rec, obs, code
        figures = timing_figures(timing, warmup, seconds - 0.5)
        # the machine's own stalls inside the measured window (a SCHED_FIFO 99 probe)
        epoch = obs.epoch_ns or 0
        inside = [ms for wall, ms in stalls if warmup * 1e9 <= wall - epoch <= (seconds - 0.5) * 1e9]
        figures['machine_stall_max_ms'] = max(inside, default=0.0)
        figures['machine_stalls_over_20ms'] = sum(1 for ms in inside if ms > 20)
        figures['machine_stall_probe_priority'] = 'SCHED_FIFO 99' if probe.priority else 'normal'
        figures['machine_stalls'] = [((wall - epoch) * 1e-9, ms) for wall, ms in stalls if ms > 10][:100]
        cores, wall = meter.cores(warmup, seconds - 0.5)
        vehicle = [n for n in cores if n in VEHICLE_NODES or n == 'vehicle']
        figures['cpu_cores'] = cores
        figures['cpu_cores_vehicle'] = sum(cores[n] for n in vehicle)
        figures['cpu_window_wall_s'] = wall
        status = obs.status_rows()
        periods, takeover, reasons = fallback_after_takeover(status, law)
        figures['stale_fallback_periods'] = periods
        figures['takeover_s'] = takeover
        figures['fallback_decisions_after_takeover'] = reasons[:50]
        figures['control_periods'] = len(status)
        losses = obs.losses()
        figures['lost_by_topic'] = losses
        figures['lost_messages'] = int(sum(losses.values()))
        figures['diagnostics'] = {n: {'level': obs.diag_level.get(n), 'message': obs.diag_message.get(n)}
                                  for n in sorted(obs.diag)}
        figures['composed'] = composed
        figures['seconds'] = seconds
    finally:
        probe.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    return figures, rec, obs, code


def _figures(f: dict, seconds: float) -> list:
    """The table rows (targets of issue 9)."""
    rows = [
        Figure(f'plant lag behind the wall clock, max over {seconds:.0f} s', f['plant_lag_max_ms'], '<= 20',
               f['plant_lag_max_ms'] <= 20, 'ms'),
        Figure('plant lag behind the wall clock, p99', f['plant_lag_p99_ms'], None, None, 'ms'),
        Figure(f'the machine\'s own longest stall ({f["machine_stall_probe_priority"]} probe)',
               f['machine_stall_max_ms'], None, None, 'ms'),
        Figure('control periods on the fallback once alpha_hat is learnt', f['stale_fallback_periods'], '0',
               f['stale_fallback_periods'] == 0),
        Figure('CPU of the in-vehicle nodes', f['cpu_cores_vehicle'], '<= 0.5 (goal 0.25)',
               f['cpu_cores_vehicle'] <= 0.5, 'cores'),
        Figure('request latency ECS sample -> request, p50', f['request_latency_p50_ms'], None, None, 'ms'),
        Figure('request latency ECS sample -> request, p99', f['request_latency_p99_ms'], '<= 5 (goal 2)',
               f['request_latency_p99_ms'] is not None and f['request_latency_p99_ms'] <= 5, 'ms'),
        Figure('pulse batch -> state estimate latency, p99', f.get('pulse_to_state_latency_p99_ms'), None,
               None, 'ms'),
        Figure(f'messages lost over {seconds:.0f} s (all topics, sequence counters)', f['lost_messages'], '0',
               f['lost_messages'] == 0),
    ]
    for name, cores in sorted(f['cpu_cores'].items()):
        rows.append(Figure(f'CPU {name}', cores, None, None, 'cores'))
    return rows


def bench_graph(seconds: float = 300.0, composed_seconds: float = 120.0) -> dict:
    """The graph benchmark (``results/bench/graph.json``).

    ``seconds`` of the real-time graph, one process per node (the figures
    with targets); then ``composed_seconds`` of the same graph composed (the
    in-vehicle nodes in one process), reported beside it under
    ``composed`` (0: not run).
    """
    t = time.monotonic()
    fig, _, _, code = measure_realtime(seconds=seconds)
    if code != 0:
        raise RuntimeError(f'the real-time graph failed (exit code {code}); the node logs end:\n{fig["log_tails"]}')
    res = {'benchmark': 'graph', 'graph': REALTIME_GRAPH}
    res.update(fig)
    res['figures'] = _figures(fig, seconds)
    if composed_seconds > 0:
        comp, _, _, code = measure_realtime(seconds=composed_seconds, composed=True)
        if code != 0:
            raise RuntimeError(f'the composed real-time graph failed (exit code {code})')
        res['composed'] = comp
        for row in _figures(comp, composed_seconds)[:10]:
            row = dict(row, figure=f'composed: {row["figure"]}', target=None, ok=None)
            res['figures'].append(row)
    res['machine'] = machine_info()
    res['run_wall_s'] = time.monotonic() - t
    return res


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Measure one variant of the real-time graph; prints the figures (exit 1 if a target is missed)."""
    from powertrain_sim.run_graph import parse_set
    p = argparse.ArgumentParser(prog='python -m backlash_controller.graph_bench', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--seconds', type=float, default=120.0, help='simulated (= wall) seconds, >= 20')
    p.add_argument('--composed', action='store_true', help='the in-vehicle nodes in one process')
    p.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='override a node parameter of the graph (repeatable)')
    p.add_argument('--out', type=Path, default=None, help='write the figures to this JSON file')
    p.add_argument('--timing-dir', type=Path, default=None,
                   help="keep the nodes' timing logs (<node>_timing.npz) in this folder")
    args = p.parse_args(argv)
    if not args.seconds >= 20:
        raise ValueError(f'--seconds must be >= 20, got {args.seconds}')
    overrides = parse_set(args.set)
    print(f'graph_bench: {REALTIME_GRAPH} for {args.seconds:.0f} s'
          + (' (composed)' if args.composed else '') + (f', {" ".join(args.set)}' if args.set else ''),
          flush=True)
    fig, _, _, code = measure_realtime(overrides, args.seconds, composed=args.composed,
                                       timing_dir=args.timing_dir)
    if code != 0:
        print(f'graph_bench: the graph failed (exit code {code})', file=sys.stderr)
        return 1
    res = {'benchmark': 'graph', 'variant': {'composed': args.composed, 'set': args.set}}
    res.update(fig)
    res['figures'] = _figures(fig, args.seconds)
    res['machine'] = machine_info()
    print_table([res])
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2) + '\n')
        print(f'wrote {args.out}')
    return 1 if any(f['ok'] is False for f in res['figures']) else 0


if __name__ == '__main__':
    sys.exit(run_main(main))
