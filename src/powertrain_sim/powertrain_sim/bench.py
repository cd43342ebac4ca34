"""Benchmarks: ``python -m powertrain_sim.bench --out results/bench``.

Runs every benchmark of the workspace that is installed (this package's
plant benchmark; the estimator and controller packages add theirs), writes
one JSON file per benchmark under ``--out`` and prints a table of figure,
value, target and verdict. The exit code is 1 when a target is missed.

Plant benchmark (``plant.json``): ``realtime_factor`` = simulated seconds
per wall second of the ROS-free core on the reference car with both pulse
sensors (per-tooth errors on), the estimation drive, the ECS and the truth
recorded -- the work the ``plant`` node does minus the message publishing.
Target >= 20 on the project's 2-core machine.

Wire benchmark (``wire.json``, :mod:`backlash_common.wire_bench`): what a
message costs built with rclpy's Python classes and as CDR bytes (the
in-vehicle nodes' hot topics), in a tight loop and between two processes
(about 1.5 minutes).

Graph benchmark (``graph.json``, :mod:`backlash_controller.graph_bench`):
the closed loop in real time, ``--graph-seconds`` (300) of it.

CAN benchmark (``can.json``, :mod:`backlash_estimator.can_bench`): the
``can_bridge`` node on python-can-remote and on the virtual bus -- the
highest frame rate without loss, 60 s at 4000 frames/s, latency, CPU at
the nominal load (about 5 minutes).

Bag benchmark (``bag.json``, :mod:`backlash_controller.bag_bench`): the
recorder's CPU in the real-time loop, a lockstep bag replayed offline and
through the nodes' message path (the 1e-6 agreement), about 3 minutes.

Fleet benchmark (``fleet.json``, :mod:`backlash_estimator.fleet_bench`): the
batch replay of a generated 8-drive fleet on 1 and 2 local workers and on a
2-worker Dask LocalCluster -- drives per minute (per core) and the scaling.

Memory benchmark (``memory.json``, :mod:`backlash_estimator.memory_bench`):
peak memory and speed of ``generate`` and ``replay`` on 60, 600 and 3600 s
drives (about 15 minutes).

``--out`` is written whole or not at all: the files go into a temporary
folder beside it, renamed onto it at the end; an interrupted run (Ctrl-C,
SIGTERM) leaves a previous result untouched. A finished run replaces the
previous result as a whole, except that with ``--only`` the files of the
benchmarks not run this time (``NAME.json``, ``control.png``) are carried
over from it. A non-empty folder no backlash command wrote is refused
unless ``--force``.
"""
from __future__ import annotations

import argparse
import importlib
import inspect
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

from backlash_common.cli import bounded_float, run_main, single_threaded_blas
from backlash_common.outdir import ResultDir, add_out_options, check_target

single_threaded_blas()

from backlash_common.bench import Figure, machine_info, print_table  # noqa: E402

from .plant import PlantConfig  # noqa: E402
from .scenarios import OpenLoopTorque, estimation_drive  # noqa: E402
from .sensors import ToothWheelConfig  # noqa: E402
from .simulate import simulate  # noqa: E402
from backlash_common.vehicle import default_vehicle  # noqa: E402

__all__ = ['bench_plant', 'main']

#: (name, "module:function") of every benchmark; missing modules are skipped
BENCHMARKS = (
    ('plant', 'powertrain_sim.bench:bench_plant'),
    ('estimation', 'backlash_estimator.bench:bench_estimation'),
    ('control', 'backlash_controller.bench:bench_control'),
    ('wire', 'backlash_common.wire_bench:bench_wire'),
    ('graph', 'backlash_controller.graph_bench:bench_graph'),
    ('can', 'backlash_estimator.can_bench:bench_can'),
    ('bag', 'backlash_controller.bag_bench:bench_bag'),
    ('fleet', 'backlash_estimator.fleet_bench:bench_fleet'),
    ('memory', 'backlash_estimator.memory_bench:bench_memory'),
)

#: files a benchmark writes besides ``NAME.json`` (kept with it by ``--only``)
EXTRA_FILES = {'control': ('control.png', 'limit.png')}

GRAPH_SECONDS = bounded_float('--graph-seconds', 30, 3600, 's')


def files_of(name: str) -> tuple:
    """Names of the files benchmark ``name`` writes into ``--out``."""
    return (f'{name}.json',) + EXTRA_FILES.get(name, ())


def bench_plant(repeats: int = 3, seconds: float = 60.0) -> dict:
    """Real-time factor of the plant core on the estimation drive."""
    v = default_vehicle()
    profile = estimation_drive(seconds, seed=0)
    rates = []
    rec = None
    for _ in range(repeats):
        drv = OpenLoopTorque(v, PlantConfig().road, profile)
        t = time.perf_counter()
        rec = simulate(v, lambda tt, s: drv(tt), seconds,
                       engine_sensor=ToothWheelConfig(0.0005, 0.0, 1),
                       wheel_sensor=ToothWheelConfig(0.0015, 0.0, 2),
                       v0=profile.v0, a0=profile.accels[0])
        rates.append(seconds / (time.perf_counter() - t))
    rtf = statistics.median(rates)
    edges = len(rec.engine_edges_ns) + len(rec.wheel_edges_ns)
    return {
        'benchmark': 'plant', 'realtime_factor': rtf, 'realtime_factor_runs': rates,
        'simulated_seconds': seconds, 'engine_edges': len(rec.engine_edges_ns),
        'wheel_edges': len(rec.wheel_edges_ns), 'plant_events': len(rec.events),
        'edges_per_wall_second': edges / (seconds / rtf),
        'figures': [Figure('plant realtime_factor (median of %d)' % repeats, rtf, '>= 20', rtf >= 20,
                           'sim s / wall s')],
        'machine': machine_info(),
    }


def _load(target: str) -> Optional[Callable[[], dict]]:
    module, _, func = target.partition(':')
    try:
        mod = importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name and module.startswith(exc.name):
            return None
        raise
    return getattr(mod, func, None)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns 1 if a target is missed."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.bench', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_out_options(p, 'results/bench', 'see --only')
    p.add_argument('--only', action='append', default=[], choices=[n for n, _ in BENCHMARKS],
                   help='run only this benchmark (repeatable); the others\' files of the previous result are kept')
    p.add_argument('--graph-seconds', type=GRAPH_SECONDS, default=300.0,
                   help=f'length of the real-time graph run of the graph benchmark ({GRAPH_SECONDS.text})')
    args = p.parse_args(argv)
    out = check_target(args.out, args.force)   # before minutes of benchmarks
    keep = [f for name, _ in BENCHMARKS if args.only and name not in args.only for f in files_of(name)]
    with ResultDir(out, command='bench', force=args.force, keep=keep) as tmp:
        results = _run(args, tmp)
        kept = sorted(f.name for f in tmp.iterdir() if f.name in keep)
    print()
    print_table(results)
    missed = [f for r in results for f in r.get('figures', []) if f['ok'] is False]
    print(f'\nwrote {", ".join(str(out / (r["benchmark"] + ".json")) for r in results)}'
          + (f'; kept {", ".join(kept)} of the previous run' if kept else ''))
    return 1 if missed else 0


def _run(args, tmp: Path) -> list:
    """Run the selected benchmarks, their files into the temporary folder ``tmp``."""
    results = []
    for name, target in BENCHMARKS:
        if args.only and name not in args.only:
            continue
        fn = _load(target)
        if fn is None:
            print(f'bench: {name}: not installed yet, skipped', flush=True)
            continue
        print(f'bench: running {name} ...', flush=True)
        t = time.perf_counter()
        kwargs = {'seconds': args.graph_seconds} if name == 'graph' else {}
        if 'out_dir' in inspect.signature(fn).parameters:
            kwargs['out_dir'] = tmp
        res = fn(**kwargs)
        res['wall_seconds'] = time.perf_counter() - t
        (tmp / f'{name}.json').write_text(json.dumps(res, indent=2) + '\n')
        results.append(res)
    return results


if __name__ == '__main__':
    sys.exit(run_main(main))
