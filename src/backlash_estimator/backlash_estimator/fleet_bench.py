"""Fleet batch benchmark (``results/bench/fleet.json``), run by ``make bench``.

A generated fleet (:mod:`powertrain_sim.fleet`: 2 vehicles x 4 drives of 30 s, seed 1) replayed by
the batch (:func:`.batch.run_batch`, the path of ``replay 'fleet/**' --out DIR``): on a local pool
of 1 worker and of 2 workers (alternating, twice each, the best of each kept), and on a Dask
``LocalCluster`` (2 worker processes, 1 thread each, bound to 127.0.0.1). Figures: drives per minute
and per minute per worker (a worker is a core here: single-threaded BLAS), the scaling from 1 to 2
workers (wall time with 1 / with 2; ideal 2 on 2 free cores), drive seconds per wall second, and the
Dask run beside the local pool. The batch's wall time includes starting the workers (spawned
processes import the estimator: about a second each) and writing the tables and the trend plot; the
drives' own PNGs are off (``--no-plots``), as in a fleet run where only the trend is looked at.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from backlash_common.bench import Figure, machine_info

from .batch import ReplayOptions, run_batch

__all__ = ['bench_fleet']

VEHICLES, DRIVES, SECONDS = 2, 4, 30.0


def _fleet(folder: Path) -> Path:
    from powertrain_sim.fleet import main as fleet_main
    if fleet_main([str(folder), '--vehicles', str(VEHICLES), '--drives', str(DRIVES), '--seconds', str(SECONDS),
                   '--seed', '1', '--quiet']) != 0:
        raise RuntimeError(f'generating the fleet {folder} failed')
    return folder


def _run(fleet: Path, out: Path, workers=None, scheduler=None) -> dict:
    res = run_batch([str(fleet)], out, ReplayOptions(plots=False), workers=workers, scheduler=scheduler,
                    quiet=True)
    n = len(res.rows)
    bad = [r['drive'] for r in res.rows if r['quality'] == 'error']
    drive_s = sum(float(r.get('duration_s') or 0.0) for r in res.rows)
    return {'backend': res.backend, 'drives': n, 'errors': bad, 'wall_s': res.wall_s,
            'drives_per_min': 60.0 * n / res.wall_s, 'drive_s_per_wall_s': drive_s / res.wall_s,
            'drive_wall_s_mean': sum(float(r.get('wall_s') or 0.0) for r in res.rows) / max(n, 1)}


def _best(runs: list) -> dict:
    """The run of the shortest wall time (the machine's noise only ever adds time)."""
    return min(runs, key=lambda r: r['wall_s'])


def bench_fleet(repeats: int = 2) -> dict:
    """Throughput of the fleet batch: 1 and 2 local workers, a 2-worker Dask LocalCluster.

    After one unmeasured warm-up batch (one drive), the 1- and 2-worker batches alternate ``repeats``
    times; each figure is the best of its runs (this VM's speed drifts by tens of percent within
    minutes: alternating keeps the drift out of the ratio).
    """
    from dask.distributed import LocalCluster
    with tempfile.TemporaryDirectory(prefix='fleet_bench_') as tmp:
        tmp = Path(tmp)
        fleet = _fleet(tmp / 'fleet')
        first = sorted(p for p in fleet.glob('veh*/*') if p.is_dir())[0]
        _run(first, tmp / 'warmup', workers=1)
        ones, twos = [], []
        for k in range(repeats):
            ones.append(_run(fleet, tmp / f'out1_{k}', workers=1))
            twos.append(_run(fleet, tmp / f'out2_{k}', workers=2))
        one, two = _best(ones), _best(twos)
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host='127.0.0.1',
                          dashboard_address=None) as cluster:
            dask = _run(fleet, tmp / 'out_dask', scheduler=cluster.scheduler_address)
    scaling = one['wall_s'] / two['wall_s']
    cores = os.cpu_count() or 1
    per_core = two['drives_per_min'] / 2
    errors = [e for r in ones + twos + [dask] for e in r['errors']]
    figures = [
        Figure('drives_per_min_1_worker', one['drives_per_min'], None, None, '/min'),
        Figure('drives_per_min_2_workers', two['drives_per_min'], None, None, '/min'),
        Figure('drives_per_min_per_core', per_core, None, None, '/min'),
        Figure('scaling_1_to_2_workers', scaling, '>= 1.5 (2 cores)' if cores >= 2 else None,
               scaling >= 1.5 if cores >= 2 else None),
        Figure('drives_per_min_dask_2_workers', dask['drives_per_min'], None, None, '/min'),
        Figure('drive_s_per_wall_s_2_workers', two['drive_s_per_wall_s'], None, None, 'x'),
        Figure('failed_drives', len(errors), '0', not errors),
    ]
    return {'benchmark': 'fleet', 'figures': figures,
            'fleet': {'vehicles': VEHICLES, 'drives_per_vehicle': DRIVES, 'seconds_per_drive': SECONDS},
            'local_1_worker': one, 'local_2_workers': two, 'dask_2_workers': dask,
            'wall_s_runs': {'1_worker': [r['wall_s'] for r in ones], '2_workers': [r['wall_s'] for r in twos]},
            'machine': machine_info()}
