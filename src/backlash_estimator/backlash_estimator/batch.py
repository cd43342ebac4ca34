"""Batch replay of many drives: a fleet's backlash trend (thesis chapter 5, component wear).

    python -m backlash_estimator.replay INPUT [INPUT ...] --out DIR [--workers N] [--scheduler ADDRESS]

Each INPUT is a data-set folder, a CAN log (``.log``, ``.asc``, ``.blf``;
needs ``--vehicle``), a glob (quoted; expanded here with
``glob.glob(recursive=True)``) or a folder holding data sets below it (a
fleet folder of :mod:`powertrain_sim.fleet`: every data set under it). A
folder is a data set when it holds ``engine_pulses.csv``,
``wheel_pulses.csv``, ``ecs.csv`` or ``drive.yaml``; CAN logs are taken
only when named (or globbed), not found in folders.

Every drive runs :func:`.replay.replay_input`, the same per-drive path as a
single replay, into ``DIR/drives/NAME/`` (NAME: the input's path below the
inputs' common folder, e.g. ``veh001/2025-01-19_1``), in parallel:
``--workers N`` spawned processes (default the CPU count; single-threaded
BLAS), or with ``--scheduler ADDRESS`` one task per drive on a Dask
distributed cluster (``dask.distributed.Client(ADDRESS)``). Dask workers
must import this project (same machine or same image, the workspace's
``env.sh`` sourced) and see DIR's parent folder at the same path (same
machine, or a shared file system): each task writes its drive's folder.
Dask's nanny starts workers with ``OMP/MKL/OPENBLAS_NUM_THREADS=1`` by default.

A drive that cannot be read (bad file, missing column, invalid
``drive.yaml``) is a row with ``quality`` ``error`` and the message (naming
file and row or key) in ``error``; the other drives go on. Outputs:

- ``DIR/fleet_summary.csv`` and ``DIR/fleet_summary.parquet``, one row per
  drive, sorted by vehicle, date, drive: :data:`COLUMNS` (+ ``alpha_true``
  when a drive has one: from its ``drive.yaml``, else its ``truth.csv``).
  ``alpha_hat`` (rad) is empty when there is no estimate; ``alpha_sigma``
  (rad) is the filter sigma and the per-traverse spread combined
  (``hypot``, as the band of ``alpha.png``); ``quality_reasons`` joined by
  ``'; '``; ``duration_s`` the drive's length, ``wall_s`` its replay's
  wall time. In the CSV a missing number is an empty cell, in the Parquet
  file a null; strings are '' in both.
- ``DIR/alpha_trend.png``: alpha_hat +- 2 sigma over the drive date, one
  colour per vehicle; ok drives joined (degraded ones hollow), invalid ones
  marked x and not joined, the true alpha dashed when known.
- ``DIR/drives/NAME/``: each drive's replay folder (``--no-plots``: without PNGs).

DIR is written whole or not at all. Exit codes: 0 every drive ``ok`` or
``degraded``; 3 some ``invalid`` or ``error``; 2 bad options (nothing run).
"""
from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import glob
import math
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Callable, List, Optional, Sequence

from backlash_common.cli import EXIT_INVALID, EXIT_OK, Progress, single_threaded_blas

single_threaded_blas()

from backlash_common.drive_meta import DRIVE_META_FILE, find_drive_meta  # noqa: E402
from backlash_common.outdir import ResultDir, check_target  # noqa: E402
from backlash_common.vehicle import load_vehicle  # noqa: E402

from backlash_common.bag import is_bag  # noqa: E402

from .can_replay import is_can_log  # noqa: E402
from .dataset_io import ECS_FILE, EDGE_FILES  # noqa: E402

__all__ = ['DriveTask', 'ReplayOptions', 'COLUMNS', 'expand_inputs', 'is_batch', 'run_drive', 'run_batch',
           'main_batch', 'write_table', 'plot_trend', 'DriveProgress']

#: columns of fleet_summary.csv/.parquet (``alpha_true`` appended when known)
COLUMNS = ('drive', 'vehicle_id', 'date', 'input', 'input_kind', 'alpha_hat', 'alpha_sigma', 'quality',
           'quality_reasons', 'traverses', 'duration_s', 'wall_s', 'error')
_FLOATS = ('alpha_hat', 'alpha_sigma', 'duration_s', 'wall_s', 'alpha_true')
_INTS = ('traverses',)
#: files whose presence makes a folder a data set
DATASET_MARKERS = EDGE_FILES + (ECS_FILE, DRIVE_META_FILE)
GOOD = ('ok', 'degraded')


@dataclasses.dataclass(frozen=True)
class ReplayOptions:
    """Per-drive replay options (absolute paths: a worker may run elsewhere)."""

    vehicle: Optional[str] = None
    dbc: Optional[str] = None
    params: Optional[str] = None
    quality: Optional[str] = None
    initial_alpha: Optional[float] = None
    use_prefilter: bool = True
    ecs_sync: bool = True
    compare_no_prefilter: bool = False
    plots: bool = True


@dataclasses.dataclass(frozen=True)
class DriveTask:
    """One drive of a batch: ``name`` (its folder under DIR/drives), input ``path``, ``kind``, result ``out``."""

    name: str
    path: str
    kind: str
    out: str
    options: ReplayOptions = ReplayOptions()


# ------------------------------------------------------------------ inputs
def is_dataset_dir(path: Path) -> bool:
    """A folder holding one of :data:`DATASET_MARKERS`, or a rosbag2 bag folder."""
    return path.is_dir() and (any((path / m).exists() for m in DATASET_MARKERS) or is_bag(path))


def input_kind(path: Path) -> str:
    """``'can_log'``, ``'bag'`` or ``'dataset'``."""
    return 'can_log' if is_can_log(path) else 'bag' if is_bag(path) else 'dataset'


def _datasets_below(root: Path) -> List[Path]:
    """Data-set folders at or below ``root`` (sorted; hidden folders skipped; not below a data set)."""
    found = []
    for top, dirs, _ in os.walk(root):
        p = Path(top)
        if is_dataset_dir(p):
            found.append(p)
            dirs[:] = []
            continue
        dirs[:] = sorted(d for d in dirs if not d.startswith('.'))
    return sorted(found)


def is_batch(inputs: Sequence[str]) -> bool:
    """True for several inputs, a glob, or one folder that is not a data set but holds some below it."""
    if len(inputs) != 1:
        return True
    text = str(inputs[0])
    if glob.has_magic(text):
        return True
    p = Path(text)
    return p.is_dir() and not is_dataset_dir(p) and bool(_datasets_below(p))


def _expand_one(text: str) -> List[Path]:
    if glob.has_magic(text):
        hits = sorted(glob.glob(text, recursive=True))
        if not hits:
            raise ValueError(f'{text}: the glob matches nothing')
        out = []
        for h in hits:
            p = Path(h)
            if is_can_log(p) or is_dataset_dir(p):
                out.append(p)
            elif p.is_dir():
                out.extend(_datasets_below(p))
        if not out:
            raise ValueError(f'{text}: the glob matches no data set folder, CAN log nor bag ({len(hits)} paths)')
        return out
    p = Path(text)
    if not (p.exists() or p.is_symlink()):
        raise ValueError(f'{p}: no such data set folder, CAN log or bag')
    if is_can_log(p) or is_dataset_dir(p) or is_bag(p):
        return [p]
    if p.is_dir():
        below = _datasets_below(p)
        if not below:
            raise ValueError(f'{p}: a folder with no data set in it or below it (a data set holds '
                             f'{", ".join(DATASET_MARKERS)})')
        return below
    raise ValueError(f'{p}: neither a data set folder, a CAN log (.log, .asc, .blf) nor a rosbag2 bag')


def expand_inputs(inputs: Sequence[str], out: Path, options: ReplayOptions = ReplayOptions()) -> List[DriveTask]:
    """The drives of a batch, one :class:`DriveTask` each (duplicates dropped).

    Raises
    ------
    ValueError
        An input that does not exist, a glob that matches nothing, a folder with no data set.
    """
    paths, seen = [], set()
    for text in inputs:
        for p in _expand_one(str(text)):
            r = p.resolve()
            if r not in seen:
                seen.add(r)
                paths.append(r)
    base = Path(os.path.commonpath([str(p.parent) for p in paths]))
    return [DriveTask(name=p.relative_to(base).as_posix(), path=str(p),
                      kind=input_kind(p),
                      out=str(Path(out) / 'drives' / p.relative_to(base)), options=options) for p in paths]


# --------------------------------------------------------------- one drive
def _row(task: DriveTask) -> dict:
    row = {c: '' for c in COLUMNS}
    row.update(drive=task.name, input=task.path, input_kind=task.kind, alpha_hat=None, alpha_sigma=None,
               traverses=None, duration_s=None, wall_s=None, alpha_true=None)
    return row


def error_row(task: DriveTask, exc: BaseException, wall: Optional[float] = None) -> dict:
    """The row of a drive that failed: ``quality`` error, the message in ``error``."""
    row = _row(task)
    bad_input = isinstance(exc, (ValueError, OSError))
    row.update(quality='error', wall_s=wall,
               error=str(exc) if bad_input else f'internal error (please report): {type(exc).__name__}: {exc}')
    return row


def run_drive(task: DriveTask) -> dict:
    """Replay one drive of a batch into ``task.out``; returns its row (never raises for a bad drive).

    Runs in a worker process (local pool or Dask): reads the drive's
    ``drive.yaml`` (validated: an invalid one is an ``error`` row), then
    :func:`.replay.replay_input`.
    """
    from .quality import load_thresholds
    from .replay import replay_input
    t0 = time.monotonic()
    row = _row(task)
    o = task.options
    try:
        meta = find_drive_meta(task.path) if task.kind == 'dataset' else None
        if meta is not None:
            row.update(vehicle_id=meta.vehicle_id, date=meta.date_iso, alpha_true=meta.alpha_true)
        res = replay_input(Path(task.path), Path(task.out), vehicle=_p(o.vehicle), dbc=_p(o.dbc),
                           params=_p(o.params), thresholds=load_thresholds(_p(o.quality)),
                           initial_alpha=o.initial_alpha, use_prefilter=o.use_prefilter, ecs_sync=o.ecs_sync,
                           compare_no_prefilter=o.compare_no_prefilter, plots=o.plots, force=True, quiet=True)
    except Exception as exc:  # a bad drive is a row, the batch goes on
        err = error_row(task, exc, time.monotonic() - t0)
        err.update({k: row[k] for k in ('vehicle_id', 'date', 'alpha_true')})
        return err
    s = res['summary']
    u = s.get('alpha_uncertainty') or {}
    est = bool(s.get('alpha_is_estimate'))
    sig = math.hypot(u.get('alpha_sigma_filter_rad') or 0.0, u.get('alpha_spread_rad') or 0.0)
    if row['alpha_true'] is None and s.get('alpha_true') is not None:
        row['alpha_true'] = float(s['alpha_true'])
    row.update(alpha_hat=s['alpha_hat'] if est else None, alpha_sigma=sig if est else None,
               quality=s['quality'], quality_reasons='; '.join(s.get('quality_reasons') or []),
               traverses=int(s.get('traverses_detected') or 0), duration_s=float(res['duration_s']),
               wall_s=time.monotonic() - t0)
    return row


def _p(text: Optional[str]) -> Optional[Path]:
    return None if text is None else Path(text)


# ---------------------------------------------------------------- back ends
class DriveProgress(Progress):
    """:class:`backlash_common.cli.Progress` for whole drives: done / total, drives per minute, ETA."""

    def __init__(self, total: int, label: str = 'replaying', stream=None, clock: Callable[[], float] = time.monotonic):
        super().__init__(total, label, unit='drives', stream=stream, clock=clock)

    def text(self, done: float, pct: float, elapsed: float) -> str:
        """done/total drives, percent, drives per minute, wall seconds and the ETA."""
        rate = done / elapsed
        eta = f'ETA {(self.total - done) / rate:.0f} s' if 0 < done < self.total else \
            ('done' if done >= self.total else 'ETA n/a')
        return (f'{int(done)}/{int(self.total)} drives ({pct:3.0f} %, {60.0 * rate:.1f} drives/min, '
                f'{elapsed:.0f} s, {eta})')


def _init_worker() -> None:
    single_threaded_blas()


def run_local(tasks: Sequence[DriveTask], workers: int, progress: Optional[Callable] = None) -> List[dict]:
    """Run the tasks on ``workers`` spawned processes; rows in completion order."""
    ctx = multiprocessing.get_context('spawn')
    rows: List[dict] = []
    ex = cf.ProcessPoolExecutor(max_workers=max(1, min(workers, len(tasks))), mp_context=ctx,
                                initializer=_init_worker)
    try:
        futs = {ex.submit(run_drive, t): t for t in tasks}
        for f in cf.as_completed(futs):
            try:
                rows.append(f.result())
            except Exception as exc:  # a worker died (BrokenProcessPool): that drive is an error row
                rows.append(error_row(futs[f], exc))
            if progress is not None:
                progress(len(rows))
    except BaseException:
        ex.shutdown(wait=True, cancel_futures=True)
        raise
    ex.shutdown(wait=True)
    return rows


def connect(address: str, timeout: float = 20.0):
    """A ``dask.distributed.Client`` of the scheduler at ``address``; ValueError (exit 2) when unreachable."""
    from dask.distributed import Client
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ValueError(f'--scheduler {address}: cannot connect to a Dask scheduler there '
                         f'({type(exc).__name__}: {exc})') from None


def run_dask(tasks: Sequence[DriveTask], client, progress: Optional[Callable] = None) -> List[dict]:
    """Run each task as one Dask task on ``client``; rows gathered as they complete."""
    from dask.distributed import as_completed
    futs = [client.submit(run_drive, t, key=f'replay-drive-{k}-{os.getpid()}-{time.time_ns()}', pure=False)
            for k, t in enumerate(tasks)]
    by_key = {f.key: t for f, t in zip(futs, tasks)}
    rows: List[dict] = []
    try:
        for f in as_completed(futs, loop=client.loop):
            try:
                rows.append(f.result())
            except Exception as exc:  # the task could not run (worker lost, project not importable there)
                rows.append(error_row(by_key[f.key], exc))
            if progress is not None:
                progress(len(rows))
    except BaseException:
        client.cancel(futs)
        raise
    return rows


# ------------------------------------------------------------------ outputs
def _sort_key(row: dict) -> tuple:
    return (row['vehicle_id'] == '', row['vehicle_id'], row['date'] == '', row['date'], row['drive'])


def columns_of(rows: Sequence[dict]) -> tuple:
    """:data:`COLUMNS`, with ``alpha_true`` when a row has one."""
    return COLUMNS + (('alpha_true',) if any(r.get('alpha_true') is not None for r in rows) else ())


def _cell(value) -> str:
    if value is None:
        return ''
    if isinstance(value, float):
        return repr(value)
    return str(value)


def write_table(rows: Sequence[dict], folder: Path) -> List[Path]:
    """``fleet_summary.csv`` and ``fleet_summary.parquet`` of ``rows`` into ``folder``."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    cols = columns_of(rows)
    csv_path, pq_path = folder / 'fleet_summary.csv', folder / 'fleet_summary.parquet'
    with open(csv_path, 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(cols)
        for r in rows:
            w.writerow([_cell(r.get(c)) for c in cols])
    schema = pa.schema([(c, pa.float64() if c in _FLOATS else pa.int64() if c in _INTS else pa.string())
                        for c in cols])
    table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows], schema=schema)
    pq.write_table(table, pq_path)
    return [csv_path, pq_path]


def _when(text: str):
    import datetime
    try:
        return datetime.datetime.fromisoformat(text) if text else None
    except ValueError:
        return None


def plot_trend(rows: Sequence[dict], path: Path) -> Path:
    """``alpha_trend.png``: alpha_hat +- 2 sigma over the drive date, one colour per vehicle.

    ok and degraded drives (degraded: hollow markers) are joined per vehicle;
    invalid ones are marked x and not joined; the true alpha is dashed when
    known. Without any dates the x axis is the drive's number per vehicle.
    Drives without an estimate (errors, no traverse) are counted in the title.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    dated = any(_when(r['date']) is not None for r in rows)
    vehicles = sorted({r['vehicle_id'] for r in rows}, key=lambda v: (v == '', v))
    cmap = plt.get_cmap('tab10' if len(vehicles) <= 10 else 'tab20')
    fig, ax = plt.subplots(figsize=(9, 4.8))
    skipped = 0
    for k, vid in enumerate(vehicles):
        color = cmap(k % cmap.N)
        mine = [r for r in rows if r['vehicle_id'] == vid]
        xs = [_when(r['date']) if dated else n + 1 for n, r in enumerate(mine)]
        pts = [(x, r) for x, r in zip(xs, mine) if x is not None]
        skipped += len(mine) - len(pts)
        truth = [(x, 1e3 * r['alpha_true']) for x, r in pts if r.get('alpha_true') is not None]
        if truth:
            ax.plot(*zip(*truth), ls='--', lw=1.2, color=color, alpha=0.8, zorder=1)
        good = [(x, r) for x, r in pts if r['quality'] in GOOD and r['alpha_hat'] is not None]
        if good:
            gx = [x for x, _ in good]
            gy = [1e3 * r['alpha_hat'] for _, r in good]
            ax.errorbar(gx, gy, yerr=[2e3 * (r['alpha_sigma'] or 0.0) for _, r in good], color=color, lw=1.6,
                        marker=None, capsize=3, zorder=2, label=vid or '(no vehicle_id)')
            for (x, r), y in zip(good, gy):
                ax.plot([x], [y], 'o', ms=6, color=color, mfc=color if r['quality'] == 'ok' else 'white', zorder=3)
        bad = [(x, r) for x, r in pts if r['quality'] == 'invalid' and r['alpha_hat'] is not None]
        for x, r in bad:
            ax.errorbar([x], [1e3 * r['alpha_hat']], yerr=[2e3 * (r['alpha_sigma'] or 0.0)], fmt='x', ms=9,
                        mew=2, color=color, capsize=3, zorder=3)
        skipped += sum(1 for _, r in pts if r['alpha_hat'] is None)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color='0.3', marker='o', ls='', label='ok'),
                Line2D([], [], color='0.3', marker='o', mfc='white', ls='', label='degraded'),
                Line2D([], [], color='0.3', marker='x', mew=2, ls='', label='invalid (not joined)'),
                Line2D([], [], color='0.3', ls='--', label=r'true $\alpha$')]
    ax.legend(handles=handles, loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)
    ax.set_xlabel('drive date' if dated else 'drive number (no dates in drive.yaml)')
    ax.set_ylabel(r'$\hat\alpha$ (mrad, half the gap) $\pm 2\sigma$')
    n_bad = sum(r['quality'] not in GOOD for r in rows)
    title = f'backlash trend: {len(rows)} drives of {len(vehicles)} vehicles'
    if n_bad:
        title += f', {n_bad} invalid or error'
    if skipped:
        title += f' ({skipped} without estimate or date not shown)'
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    if dated:
        fig.autofmt_xdate()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


# ------------------------------------------------------------------ driver
@dataclasses.dataclass
class BatchResult:
    """Rows (sorted), the exit code and the wall time (s) of a batch."""

    rows: List[dict]
    exit_code: int
    wall_s: float
    backend: str


def run_batch(inputs: Sequence[str], out: Path, options: ReplayOptions = ReplayOptions(),
              workers: Optional[int] = None, scheduler: Optional[str] = None, force: bool = False,
              quiet: bool = False) -> BatchResult:
    """Replay every drive of ``inputs`` into the batch folder ``out`` (written whole).

    Parameters
    ----------
    inputs : sequence of str
        Data-set folders, CAN logs, globs, folders of data sets (:func:`expand_inputs`).
    out : Path
        The batch folder (``drives/``, ``fleet_summary.csv``/``.parquet``, ``alpha_trend.png``).
    options : ReplayOptions
        Per-drive options.
    workers : int, optional
        Local worker processes (default the CPU count); not with ``scheduler``.
    scheduler : str, optional
        Address of a Dask scheduler: run there instead.
    force, quiet : bool
        Replace a foreign ``out``; no progress output.

    Raises
    ------
    ValueError
        Bad options or inputs (nothing run).
    """
    if scheduler is not None and workers is not None:
        raise ValueError('--workers: not with --scheduler (the Dask cluster has its own workers)')
    check_target(out, force)
    out = Path(out).resolve()
    tasks = expand_inputs(inputs, out, options)
    logs = [t for t in tasks if t.kind == 'can_log']
    if logs and options.vehicle is None:
        raise ValueError(f'{logs[0].path}: a CAN log carries no tooth counts nor model: give the vehicle file '
                         'with --vehicle FILE')
    if options.dbc is not None and not logs:
        raise ValueError(f'--dbc {options.dbc}: only for CAN log inputs (.log, .asc, .blf); none among the inputs')
    _check_files(options)
    client = connect(scheduler) if scheduler is not None else None
    n = workers or os.cpu_count() or 1
    backend = f'dask {scheduler}' if client is not None else f'local pool, {min(n, len(tasks))} workers'
    if not quiet:
        print(f'replay: batch of {len(tasks)} drives on {backend} into {out} ...', file=sys.stderr, flush=True)
    prog = None if quiet else DriveProgress(len(tasks))
    t0 = time.monotonic()
    try:
        with ResultDir(out, 'replay-batch', force) as tmp:
            tasks = [dataclasses.replace(t, out=str(tmp / 'drives' / t.name)) for t in tasks]
            rows = run_dask(tasks, client, prog) if client is not None else run_local(tasks, n, prog)
            rows.sort(key=_sort_key)
            write_table(rows, tmp)
            plot_trend(rows, tmp / 'alpha_trend.png')
    finally:
        if client is not None:
            client.close()
    bad = [r for r in rows if r['quality'] not in GOOD]
    return BatchResult(rows, EXIT_INVALID if bad else EXIT_OK, time.monotonic() - t0, backend)


def _check_files(o: ReplayOptions) -> None:
    """Fail before any work on a bad --vehicle, --params or --quality file (naming it)."""
    from .params import load_estimator_config
    from .quality import load_thresholds
    if o.vehicle is not None:
        load_vehicle(o.vehicle, purpose='offline')
    if o.params is not None:
        load_estimator_config(o.params)
    load_thresholds(_p(o.quality))


def _abs(p: Optional[Path]) -> Optional[str]:
    return None if p is None else str(Path(p).resolve())


def main_batch(args) -> int:
    """The batch of ``python -m backlash_estimator.replay`` (parsed ``args`` of its parser)."""
    opts = ReplayOptions(vehicle=_abs(args.vehicle), dbc=_abs(args.dbc), params=_abs(args.params),
                         quality=_abs(args.quality), initial_alpha=args.initial_alpha,
                         use_prefilter=not args.no_prefilter, ecs_sync=not args.no_ecs_sync,
                         compare_no_prefilter=args.compare_no_prefilter, plots=not args.no_plots)
    res = run_batch(args.input, args.out, opts, workers=args.workers, scheduler=args.scheduler,
                    force=args.force, quiet=args.quiet)
    if not args.quiet:
        _print_batch(res, args.out)
    return res.exit_code


def _print_batch(res: BatchResult, out: Path) -> None:
    counts = {q: sum(r['quality'] == q for r in res.rows) for q in ('ok', 'degraded', 'invalid', 'error')}
    for r in res.rows:
        a = 'no estimate' if r['alpha_hat'] is None else f"{r['alpha_hat']:.5f} +- {2 * r['alpha_sigma']:.5f} rad"
        where = ' '.join(x for x in (r['vehicle_id'], r['date']) if x)
        print(f"  {r['drive']}{' (' + where + ')' if where else ''}: {a}, {r['quality']}"
              + (f": {r['error']}" if r['error'] else ''))
    n = len(res.rows)
    print(f'{n} drives in {res.wall_s:.1f} s ({60 * n / max(res.wall_s, 1e-9):.1f} drives/min, {res.backend}): '
          + ', '.join(f'{v} {k}' for k, v in counts.items()))
    print(f'wrote {out}: fleet_summary.csv, fleet_summary.parquet, alpha_trend.png, drives/')
