"""Offline replay of a recorded drive through the estimators.

    python -m backlash_estimator.replay INPUT --out DIR [--vehicle FILE] [--params FILE]
    python -m backlash_estimator.replay LOGFILE --vehicle FILE --out DIR [--dbc FILE]
    python -m backlash_estimator.replay INPUT [INPUT ...] --out DIR [--workers N] [--scheduler ADDRESS]

Several INPUTs, a quoted glob or a folder of data sets (a fleet) make a
batch: every drive replayed in parallel into ``DIR/drives/NAME/``, with
``DIR/fleet_summary.csv``, ``.parquet`` and ``alpha_trend.png``
(:mod:`.batch`, whose docstring describes the table and the exit codes).

INPUT is a raw pulse data set folder (SPEC section 3), or a CAN log of the
frames of ``config/can/backlash.dbc`` (a file ending in ``.log`` (candump),
``.asc`` or ``.blf``; :mod:`.can_replay`): its frames are decoded by the
``can_bridge`` node's core (frame checks, sensor ECU timer, counted pulse
decoder), so ``--vehicle`` is required (a log carries no tooth counts) and
``--dbc`` may name another DBC of the same contract; or a rosbag2 bag
(a folder with ``metadata.yaml`` and ``.mcap`` / ``.db3`` files, as
``run_graph --record`` or the ``bag_recorder`` node write;
:mod:`.bag_replay`): its pulse and ECS topics become the data set, a bag
left by a killed recorder is read up to its last complete chunk
(``bag.recovered`` says so), and the live ``estimation/backlash/size``,
when recorded, is compared with the offline estimate (``bag.live``: the
offline chain sees the whole drive, so it differs from the live nodes by
about 1e-3 rad) and the bag's pulse and request messages are also run
through the nodes' own message path (:mod:`.node_path`, ``bag.node_path``:
of a lockstep run it reproduces the live alpha_hat to rounding;
``--no-node-path`` skips it). The replay runs the
very same core as the nodes (decoder, prefilters, size and state
estimators, :mod:`.chain`) and writes

- ``DIR/estimates.csv``: ``t, alpha_hat, alpha_hat_filtered, theta_o_pos,
  theta_o_neg, size_mode, theta_b_hat, theta_d_hat, omega_m_hat,
  omega_l_hat, state_mode`` at the state estimator's rate (1 kHz), the modes
  as words (``wait+ wait- est+ est-``, ``contact backlash``);
- ``DIR/summary.json``: the quality verdict (``quality``: ok, degraded or
  invalid, ``quality_reasons`` in words, every gate in ``quality_checks``;
  :mod:`.quality`), final alpha_hat with its uncertainty
  (``alpha_uncertainty``: filter sigma, per-traverse spread, traverses,
  shift for a +-10 % stiffness error; ``alpha_hat`` is null when the
  estimator never left its initial guess), ECS clock alignment, decoder
  counters, innovation statistics and, when truth.csv is present, every
  estimation metric of SPEC section 5; ``units`` names the units;
- PNGs: ``alpha.png`` (thesis Fig. 4.4), ``startup.png`` (Fig. 4.5),
  ``switching.png`` (Paper VI Fig. 4), ``theta_d.png`` (Fig. 6),
  ``theta_b.png`` (Fig. 7).

For a CAN log, summary.json says ``input_kind: can_log`` and holds the
decode (``can_log``: frames, rejects by reason with the first rejected
frames' numbers, ids and times, lost frames, re-bases, timer and decoder
resets, the share of edges stamped), the times are seconds from
``can_log.time_origin_s`` (the log's first stamp floored to a second), the
gate ``ecs_speed`` is not applicable (the ECS frames are received on the
pulse frames' clock and carry no speed) and the gate ``can_frames`` judges
the frames missing from the streams. A log has no truth: no truth metrics,
no theta_b / theta_d plots.

The data set is validated completely before anything is computed; a bad
file stops the replay with a message naming the file, row and column (for
a CAN log: the frame) and exit code 2, and nothing is written.

Long drives in bounded memory: a data-set folder is read and checked block
by block into files in the temporary folder (:mod:`.drive_input`), the
chain runs on the blocks (:mod:`.chain_loop`) and keeps its 1 kHz rows in
a column store on disk (:mod:`.column_store`); the CSV is written from it a
chunk at a time (:mod:`.replay_output`, with the plots and console lines), the metrics against the truth run over blocks
(:mod:`.replay_truth`), the whole-drive plots draw at most
:data:`~.column_store.PLOT_POINTS` rows (the envelope of theta_b beyond) and
the ECS clock is aligned on the first :data:`~.drive_input.SYNC_HEAD_S` s.
The results of a drive up to that long are those of the replay before it
streamed, to the bit. The results
are written into a temporary folder beside DIR and renamed onto it at the
end: DIR is replaced
as a whole (a folder not written by backlash needs ``--force``), and an
interrupted replay leaves the previous DIR untouched.

Exit codes: 0 verdict ``ok`` or ``degraded``; 3 ``invalid`` (the estimates
are written, marked so in summary.json and in a comment line on top of
estimates.csv); 2 bad input (nothing written); 1 internal error.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import (EXIT_INVALID, EXIT_OK, Progress, bounded_int, return_freed_memory, run_main,
                                  single_threaded_blas)

single_threaded_blas()

import numpy as np  # noqa: E402

from backlash_common.outdir import ResultDir, check_target  # noqa: E402
from backlash_common.vehicle import config_dir, load_vehicle  # noqa: E402

# (can_replay imports python-can and cantools only when a log is read)
from backlash_common.bag import is_bag, open_bag  # noqa: E402

from .bag_replay import BagDrive, bag_summary, read_bag  # noqa: E402
from .can_replay import (CanLog, can_log_verdict, is_can_log, print_progress, read_can_log,  # noqa: E402
                         tooth_pattern_note)
from .chain import OUTPUT_COLUMNS, ChainResult, EstimatorChain, check_edges  # noqa: E402
from .chain_loop import rows_to_columns  # noqa: E402
from .chain_samples import interleave  # noqa: E402
from .chain_worker import RemoteStage, usable_cores  # noqa: E402
from .column_store import ColumnStore  # noqa: E402
from .dataset_io import DatasetError  # noqa: E402
from .drive_input import SYNC_HEAD_S, DriveInput, Edges, in_memory, spill_dataset  # noqa: E402
from .ecs_sync import estimate_ecs_offset  # noqa: E402
from .replay_output import print_bag, print_can, print_result, write_csv, write_plots  # noqa: E402
from .replay_truth import CONVERGED_TOL, traverse_switches, truth_metrics  # noqa: E402,F401
from .node_path import replay_node_path  # noqa: E402
from .params import load_estimator_config  # noqa: E402
from .quality import (INVALID, QualityThresholds, alpha_uncertainty, assess, load_thresholds,  # noqa: E402
                      stiffness_shadows)
from .size_estimator import SizeParams  # noqa: E402
from .state_estimator import StateParams  # noqa: E402

__all__ = ['replay', 'replay_can', 'replay_input', 'main']


def default_params_path() -> Path:
    """config/estimator.yaml."""
    return config_dir() / 'estimator.yaml'


def _spans(drive: DriveInput, ecs_t: np.ndarray) -> dict:
    """First and last stamp (s) of each stream, the ECS on the pulse time base."""
    return {'engine_pulses.csv': (drive.engine.first, drive.engine.last),
            'wheel_pulses.csv': (drive.wheel.first, drive.wheel.last),
            'ecs.csv': (float(ecs_t[0]), float(ecs_t[-1]))}


def _check_common_window(where, spans: dict) -> None:
    """Refuse streams without a common time window (bad input, nothing to estimate on)."""
    lo = max(a for a, _ in spans.values())
    hi = min(b for _, b in spans.values())
    if hi - lo > 0:
        return
    text = ', '.join(f'{k} {a:.6g}..{b:.6g} s' for k, (a, b) in spans.items())
    apart = []
    for name, (a, b) in spans.items():
        others = [v for k, v in spans.items() if k != name]
        if all(b <= o[0] or a >= o[1] for o in others):
            apart.append(name)
    who = (' and '.join(apart) + (' share' if len(apart) > 1 else ' shares') + ' no time with '
           'any other file') if apart else 'no time is common to all the files'
    raise DatasetError(f'{where}: the time spans do not overlap ({text}): {who}; all files must be '
                       'in seconds on one time base '
                       '(stamps in milliseconds, or a log on another clock?)')


#: units of the summary's figures (keys without a unit suffix)
SUMMARY_UNITS = {
    'alpha_hat': 'rad (half the backlash gap, load side)', 'alpha_hat_filtered': 'rad',
    'alpha_initial_guess': 'rad', 'alpha_true': 'rad', 'alpha_error': '- (relative)',
    'theta_b_rms_error': '- (relative to alpha)', 'contact_time_error_median': 's',
    'contact_time_error_max': 's', 'rate_hz': 'Hz', 'size_rate_hz': 'Hz', 'wall_time_s': 's',
}


class _Setup:
    """Estimator parameters (validated, the file named in errors), quality thresholds and the model."""

    def __init__(self, vehicle, params_file, use_prefilter: bool, initial_alpha: Optional[float],
                 thresholds: Optional[QualityThresholds]):
        pfile = params_file or default_params_path()
        self.sections = load_estimator_config(pfile)
        try:
            self.size_p = SizeParams.from_mapping(self.sections.get('size'), 'size')
            self.state_p = StateParams.from_mapping(self.sections.get('state'), 'state')
            EstimatorChain(vehicle, self.size_p, self.state_p, self.sections.get('prefilter'), use_prefilter)
        except ValueError as exc:
            raise ValueError(f'{pfile}: {exc}') from exc
        self.thresholds = thresholds if thresholds is not None else load_thresholds()
        self.vehicle = vehicle if initial_alpha is None else vehicle.replace(alpha=initial_alpha)
        self.use_prefilter = use_prefilter

    def chain_args(self) -> tuple:
        """:class:`~.chain.EstimatorChain`'s arguments (picklable: the chain worker builds the same chain)."""
        return (self.vehicle, self.size_p, self.state_p, self.sections.get('prefilter'), self.use_prefilter)

    def chain(self) -> EstimatorChain:
        """A new estimator chain."""
        return EstimatorChain(*self.chain_args())


def _finish(where, setup: _Setup, chain: EstimatorChain, res: ChainResult, spans: dict, sync, has_speed: bool,
            can_log: Optional[CanLog] = None) -> tuple:
    """Uncertainty, quality verdict and the common summary of a chain run: (verdict, summary)."""
    cols = res.columns
    if not cols.rows:
        raise DatasetError(f'{where}: no estimator step in the common time window of the '
                           'pulse and ECS logs (' + ', '.join(
                               f'{k} {a:.6g}..{b:.6g} s' for k, (a, b) in spans.items()) + ')')
    vehicle, size_p, state_p = setup.vehicle, setup.size_p, setup.state_p
    st = res.size_table     # the size estimator's outputs at its rate (the 1 kHz rows repeat them)
    last = cols.last()
    unc = alpha_uncertainty({'t': st[:, 0], 'alpha_hat': st[:, 1], 'size_mode': st[:, 5]}, 1, chain.size,
                            res.traverses, res.shadow_alphas)
    verdict = assess(spans=spans, counters=res.counters, vehicle=vehicle, cols=cols, sync=sync,
                     has_speed=has_speed, traverses=res.traverses,
                     innovations=res.innovations, uncertainty=unc, size_params=size_p,
                     thresholds=setup.thresholds)
    if can_log is not None:
        verdict = can_log_verdict(verdict, can_log, setup.thresholds)
    is_estimate = res.traverses > 0
    summary = {
        'input': str(where), 'input_kind': 'dataset' if can_log is None else 'can_log',
        'quality': verdict.level, 'quality_reasons': verdict.reasons,
        'quality_checks': [c.as_dict() for c in verdict.checks],
        'alpha_is_estimate': is_estimate,
        # never the initial guess presented as an estimate
        'alpha_hat': last['alpha_hat'] if is_estimate else None,
        'alpha_hat_filtered': last['alpha_hat_filtered'] if is_estimate else None,
        'alpha_filter_output_rad': last['alpha_hat'],
        'alpha_initial_guess': vehicle.alpha, 'traverses_detected': res.traverses,
        'alpha_uncertainty': unc, 'innovations': res.innovations,
        'estimator_contacts': len(res.contacts), 'samples': int(cols.rows),
        'rate_hz': state_p.rate, 'size_rate_hz': size_p.rate, 'prefilter': setup.use_prefilter,
        'ecs_sync': None if sync is None else {
            'offset_s': sync.offset, 'ok': sync.ok, 'reason': sync.reason,
            'residual_rms_rad_s': sync.residual_rms, 'speed_gain': sync.speed_gain,
            'applied': bool(sync.ok)},
        'time_spans_s': spans,
        'decoder_counters': res.counters,
        # reversing needs a standstill; the tooth sensors cannot tell the
        # direction, so after one the estimates assume forward rotation
        'standstills': int(res.counters.get('engine_restarts', 0) + res.counters.get('wheel_restarts', 0)),
        'direction': 'forward assumed (direction-blind sensors)',
        'units': SUMMARY_UNITS,
    }
    return verdict, summary


def _chain_run(setup: _Setup, feed, progress, stage=None) -> tuple:
    """A new chain fed by ``feed(loop)`` (which returns the decoder counters): (chain, ChainResult),
    the 1 kHz columns in a :class:`~.column_store.ColumnStore` (on disk: bounded memory); ``stage``:
    the loop's prefilter half when it runs elsewhere (:class:`~.chain_worker.RemoteStage`)."""
    chain = setup.chain()
    store = ColumnStore(OUTPUT_COLUMNS)
    i_gear = setup.vehicle.i

    def sink(rows: np.ndarray) -> None:
        c = rows_to_columns(rows, i_gear)
        store.append(np.column_stack([c[k] for k in OUTPUT_COLUMNS]))
    loop = chain.loop(sink=sink, progress=progress, stage=stage, shadows=stiffness_shadows(chain.size))
    try:
        counters = feed(loop)
    except BaseException:
        store.close()
        raise
    return chain, chain.result(loop, counters, columns=store)


def _interleave(loop, blocks: dict, push) -> None:
    """Give the loop both sensors' blocks (:func:`~.chain_samples.interleave`, the loop run after each:
    it runs what each piece completes), then end it. ``push(sensor, block)``."""
    interleave(blocks, push, loop.run)
    loop.end()


def _feed_edge_times(engine: Edges, wheel: Edges, ecs_t: np.ndarray, ecs_u: np.ndarray):
    """Feed of raw edge stamps (a data set): the ECS log at once, the edge blocks decoded by the chain;
    returns the decoders' counters."""
    def feed(loop) -> dict:
        loop.push_ecs(ecs_t, ecs_u)
        _interleave(loop, {'engine': ((b,) for b in engine.blocks()), 'wheel': ((b,) for b in wheel.blocks())},
                    lambda sensor, block: loop.push_edge_times(sensor, block[0]))
        return loop.decoder_counters()
    return feed


def _feed_remote(stage, ecs_t: np.ndarray, ecs_u: np.ndarray):
    """Feed of a :class:`~.chain_worker.RemoteStage` (it reads the edges itself): the ECS log at once,
    then the loop runs as the worker's readings come; returns the worker's decoder counters."""
    def feed(loop) -> dict:
        loop.push_ecs(ecs_t, ecs_u)
        stage.pump(loop)
        return loop.decoder_counters()
    return feed


def _feed_edges(edges: dict, ecs_t: np.ndarray, ecs_u: np.ndarray, counters: Optional[dict]):
    """Feed of decoded edges (a CAN log's or a bridge bag's :class:`~.can_replay.SensorEdges`: time,
    angle, next angle), a block at a time; returns ``counters``."""
    def feed(loop) -> Optional[dict]:
        loop.push_ecs(ecs_t, ecs_u)

        def push(sensor, block):
            check_edges(sensor, *block)
            loop.push_edges(sensor, *block)
        _interleave(loop, {name: edges[name].blocks() for name in ('engine', 'wheel')}, push)
        return counters
    return feed


def _sync(drive: DriveInput, ecs_t: np.ndarray):
    """ECS clock alignment on the first :data:`~.drive_input.SYNC_HEAD_S` s of the engine edges."""
    speed = np.asarray(drive.ecs['engine_speed'], dtype=float)
    head = drive.engine.head(SYNC_HEAD_S)
    if len(head) < drive.engine.count:
        sel = ecs_t <= head[-1]
        ecs_t, speed = ecs_t[sel], speed[sel]
    v = drive.vehicle
    return estimate_ecs_offset(head, v.engine_teeth, v.engine_missing_teeth, ecs_t, speed)


def replay(ds, params_file=None, use_prefilter: bool = True, ecs_sync: bool = True,
           progress=None, initial_alpha: Optional[float] = None,
           thresholds: Optional[QualityThresholds] = None, counted: Optional[dict] = None,
           counters: Optional[dict] = None, two_processes: bool = False) -> dict:
    """Run the estimators over a data set: loaded (:func:`.dataset_io.load_dataset`) or spilled
    (:func:`.drive_input.spill_dataset`, a :class:`~.drive_input.DriveInput`).

    ``counted`` (a CAN bridge's bag, :attr:`.bag_replay.BagDrive.counted`): the stamped edges with
    their angles and bounds per sensor; the chain runs on them with ``counters`` for the quality
    gates, and the ECS stamps are taken as they are (the bridge stamps ECS frames and pulses on one
    clock).

    ``two_processes``: the decoders, tooth-pattern learners and prefilters run in a worker process
    (:mod:`.chain_worker`) meanwhile this one aligns the ECS clock and steps the estimators; the same
    numbers, on two cores (raw edge stamps only: not with ``counted``). The summary's
    ``chain_worker`` then gives the worker's CPU time and peak memory.

    Returns a dict with 'columns' (the estimates: a :class:`~.column_store.ColumnStore`, whose
    ``close()`` deletes its file), 'size_table', 'summary' (with the quality verdict,
    :mod:`.quality`), 'verdict', 'dataset', 'contacts', 'vehicle', and for the plots 'truth' (or
    None), 'ecs_t' and 'ecs_u'.

    Raises
    ------
    DatasetError
        When the pulse and ECS logs share no time window.
    """
    drive = ds if isinstance(ds, DriveInput) else in_memory(ds)
    setup = _Setup(drive.vehicle, params_file, use_prefilter, initial_alpha, thresholds)
    ecs_t = np.asarray(drive.ecs['t'], dtype=float)
    _check_common_window(drive.folder, _spans(drive, ecs_t))
    remote = RemoteStage(setup.chain_args(), drive.engine, drive.wheel) if two_processes and counted is None \
        else None         # (it decodes and filters the edges meanwhile the truth is read and the ECS clock aligned)
    try:
        drive.load_truth()
        sync = None
        if counted is None and ecs_sync and 'engine_speed' in drive.ecs and \
                np.any(np.isfinite(drive.ecs['engine_speed'])):
            sync = _sync(drive, ecs_t)
            if sync.ok:
                ecs_t = ecs_t + sync.offset
        spans = _spans(drive, ecs_t)
        _check_common_window(drive.folder, spans)
        ecs_u = np.asarray(drive.ecs['torque_request'], float)
        if remote is not None:
            feed = _feed_remote(remote, ecs_t, ecs_u)
        elif counted is None:
            feed = _feed_edge_times(drive.engine, drive.wheel, ecs_t, ecs_u)
        else:
            feed = _feed_edges(counted, ecs_t, ecs_u, counters)
        chain, res = _chain_run(setup, feed, progress, stage=remote)
    finally:
        if remote is not None:
            remote.close()
    try:
        verdict, summary = _finish(drive.folder, setup, chain, res, spans, sync,
                                   drive.has_engine_speed and ecs_sync and counted is None)
        if drive.truth is not None:
            summary.update(truth_metrics(drive.truth, res.columns, res.size_table, res.contacts))
        if remote is not None:
            summary['chain_worker'] = remote.stats
    except BaseException:
        res.columns.close()
        raise
    return {'columns': res.columns, 'size_table': res.size_table, 'summary': summary, 'verdict': verdict,
            'dataset': ds, 'contacts': res.contacts, 'vehicle': setup.vehicle, 'truth': drive.truth,
            'ecs_t': np.asarray(drive.ecs['t']), 'ecs_u': np.asarray(drive.ecs['torque_request'])}


def replay_can(log: CanLog, params_file=None, use_prefilter: bool = True, progress=None,
               initial_alpha: Optional[float] = None, thresholds: Optional[QualityThresholds] = None) -> dict:
    """Run the estimators over a decoded CAN log (:func:`.can_replay.read_can_log`).

    The chain runs on the edges the bridge's core decoded (each Edge's ``next_angle`` as the
    prefilter's bound) and on the ECS_TORQUE samples at their receive times (the pulse frames' clock:
    no ECS clock alignment). Same outputs as :func:`replay`, with the decode in
    ``summary['can_log']`` (see the module docstring); no truth.

    Returns
    -------
    dict
        As :func:`replay` ('columns', 'size_table', 'summary', 'verdict', 'contacts', 'vehicle',
        'truth' None, 'ecs_t', 'ecs_u'), and 'can_log'.

    Raises
    ------
    DatasetError
        When the decoded streams share no time window.
    """
    setup = _Setup(log.vehicle, params_file, use_prefilter, initial_alpha, thresholds)
    spans = log.spans()
    _check_common_window(log.path, spans)
    chain, res = _chain_run(setup, _feed_edges(log.edges, log.ecs_t, log.ecs_u, log.chain_counters), progress)
    try:
        verdict, summary = _finish(log.path, setup, chain, res, spans, None, False, log)
    except BaseException:
        res.columns.close()
        raise
    summary['can_log'] = log.summary()
    summary['ecs_clock'] = 'ECS_TORQUE receive times, the clock of the pulse frames (no alignment)'
    summary['tooth_pattern'] = tooth_pattern_note(log, setup.sections.get('prefilter') or {})
    return {'columns': res.columns, 'size_table': res.size_table, 'summary': summary, 'verdict': verdict,
            'contacts': res.contacts, 'vehicle': setup.vehicle, 'truth': None, 'ecs_t': log.ecs_t,
            'ecs_u': log.ecs_u, 'can_log': log}


def _node_path(path: Path, bag: BagDrive, params: Optional[Path], initial_alpha: Optional[float],
               quiet: bool) -> dict:
    """The bag through the nodes' cores (:func:`.node_path.replay_node_path`), compared with the live run."""
    sections = load_estimator_config(params or default_params_path())
    prog = None if quiet else Progress(100.0, 'node path', unit='%')
    res = replay_node_path(open_bag(path), bag.dataset.vehicle, sections, initial_alpha,
                           None if prog is None else (lambda f: prog(100.0 * f)))
    if prog is not None:
        prog(100.0)
    size = res.summary['size']
    if not quiet:
        d = size['alpha_hat_max_abs_diff_rad']
        print(f"replay: node path: {size['compared']} of {size['live']} live size estimates compared, "
              f"max |alpha_hat - live| = {'n/a' if d is None else f'{d:.3g}'} rad", file=sys.stderr, flush=True)
    return res.summary


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m backlash_estimator.replay', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('input', nargs='+', metavar='INPUT',
                   help='raw pulse data set folder (SPEC section 3), or a CAN log (FILE.log candump, FILE.asc, '
                        'FILE.blf) of the frames of config/can/backlash.dbc; several INPUTs, a quoted glob '
                        "('fleet/**/20*') or a folder of data sets (a fleet) make a batch "
                        '(backlash_estimator.batch: DIR/drives/NAME/, DIR/fleet_summary.csv/.parquet, '
                        'DIR/alpha_trend.png)')
    p.add_argument('--out', type=Path, required=True,
                   help='output folder (replaced as a whole; a folder not written by backlash '
                        'needs --force)')
    p.add_argument('--force', action='store_true',
                   help='replace --out even when it holds files not written by backlash')
    p.add_argument('--vehicle', type=Path, default=None,
                   help="vehicle file (default: the data set's; required for a CAN log)")
    p.add_argument('--dbc', type=Path, default=None,
                   help='CAN log only: the DBC of the frames (default config/can/backlash.dbc)')
    p.add_argument('--params', type=Path, default=None, help='estimator parameters (config/estimator.yaml)')
    p.add_argument('--quality', type=Path, default=None,
                   help='quality thresholds (default config/quality.yaml)')
    p.add_argument('--initial-alpha', type=_alpha_arg, default=None,
                   help='initial guess of alpha (rad, within [0.0005, 0.5])')
    p.add_argument('--no-prefilter', action='store_true', help='feed the raw count-based angles')
    p.add_argument('--no-ecs-sync', action='store_true', help='do not align the ECS clock')
    p.add_argument('--compare-no-prefilter', action='store_true',
                   help='also run without prefilter and draw it in the plots')
    p.add_argument('--no-plots', action='store_true', help='no PNGs (in a batch: none per drive; '
                   'alpha_trend.png is still drawn)')
    p.add_argument('--no-node-path', action='store_true', help="a bag with the live size estimates: skip "
                   "the replay of the nodes' message path and its comparison with the live run")
    p.add_argument('--workers', type=bounded_int('--workers', 1, 256), default=None,
                   help='batch only: worker processes (default the CPU count)')
    p.add_argument('--scheduler', default=None, metavar='ADDRESS',
                   help='batch only: run the drives on this Dask distributed scheduler (tcp://HOST:PORT); '
                        'its workers need this project importable and DIR on a shared file system')
    p.add_argument('--one-process', action='store_true',
                   help='run the whole chain in this process (default with 2+ cores: the decoders and '
                        'prefilters of a single drive in a second process, the same numbers)')
    p.add_argument('--quiet', action='store_true')
    return p


def _alpha_arg(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'--initial-alpha: {text!r} is not a number') from None
    if not (math.isfinite(value) and 0.0005 <= value <= 0.5):
        raise argparse.ArgumentTypeError(f'--initial-alpha must be within [0.0005, 0.5] rad, got '
                                         f'{text!r}')
    return value


def check_input_options(path: Path, vehicle: Optional[Path], dbc: Optional[Path]) -> None:
    """Refuse an input and options that do not go together (a CAN log without --vehicle, --dbc for a data set)."""
    if is_can_log(path):
        if vehicle is None:
            raise ValueError(f'{path}: a CAN log carries no tooth counts nor model: give the vehicle file with '
                             '--vehicle FILE (e.g. the vehicle.yaml of the data set the log was encoded from)')
    elif dbc is not None:
        raise ValueError(f'--dbc {dbc}: only for a CAN log input (a .log, .asc or .blf file); '
                         f'{path} is read as a data set folder or a rosbag2 bag')


def replay_input(path: Path, out: Path, *, vehicle: Optional[Path] = None, dbc: Optional[Path] = None,
                 params: Optional[Path] = None, thresholds: Optional[QualityThresholds] = None,
                 initial_alpha: Optional[float] = None, use_prefilter: bool = True, ecs_sync: bool = True,
                 compare_no_prefilter: bool = False, plots: bool = True, force: bool = False,
                 quiet: bool = False, node_path: bool = True, two_processes: bool = False) -> dict:
    """Replay one drive (a data set folder or a CAN log) and write its result folder ``out`` whole.

    The one per-drive path of the command line, also run by each task of a
    batch (:mod:`.batch`).

    Parameters
    ----------
    path : Path
        Data-set folder or CAN log file.
    out : Path
        Result folder (estimates.csv, summary.json, PNGs), replaced as a whole.
    vehicle, dbc, params : Path, optional
        As ``--vehicle``, ``--dbc``, ``--params``.
    thresholds : QualityThresholds, optional
        Quality thresholds (default config/quality.yaml).
    initial_alpha : float, optional
        Initial guess of alpha (rad).
    use_prefilter, ecs_sync, compare_no_prefilter, plots : bool
        As ``--no-prefilter``, ``--no-ecs-sync``, ``--compare-no-prefilter``, ``--no-plots`` (negated).
    force : bool
        Replace ``out`` even when no backlash command wrote it.
    quiet : bool
        No progress nor result lines.
    node_path : bool
        For a bag with the live size estimates: also replay the nodes' message path
        (:mod:`.node_path`) and compare (``bag.node_path`` of the summary).
    two_processes : bool
        A data set or bag of raw edge stamps: the chain's prefilter half in a worker process
        (:func:`replay`'s ``two_processes``; the command line's default on a machine of 2+ cores, a
        batch's drives never: its workers take the cores).

    Returns
    -------
    dict
        ``summary`` (what summary.json holds), ``duration_s`` (s of drive: the engine pulses' span),
        ``wall_s`` and ``pngs`` (the plot files' names).

    Raises
    ------
    ValueError
        Bad input (DatasetError, CanLogError, VehicleError...): the message names the file, row or key;
        nothing is written.
    """
    check_input_options(path, vehicle, dbc)
    if thresholds is None:
        thresholds = load_thresholds()
    cleanup = []        # the spilled inputs and the column stores, deleted at the end
    try:
        return _replay_one(path, out, cleanup, vehicle=vehicle, dbc=dbc, params=params, thresholds=thresholds,
                           initial_alpha=initial_alpha, use_prefilter=use_prefilter, ecs_sync=ecs_sync,
                           compare_no_prefilter=compare_no_prefilter, plots=plots, force=force, quiet=quiet,
                           node_path=node_path, two_processes=two_processes)
    finally:
        for c in cleanup:
            c.close()


def _replay_one(path: Path, out: Path, cleanup: list, *, vehicle, dbc, params, thresholds, initial_alpha,
                use_prefilter, ecs_sync, compare_no_prefilter, plots, force, quiet, node_path,
                two_processes) -> dict:
    """:func:`replay_input`'s work; what is to be deleted at the end goes into ``cleanup``."""
    wall = wall0 = time.monotonic()
    prog = None
    if not quiet:
        print(f'replay: checking {path} ...', file=sys.stderr, flush=True)
    bag = None
    if is_can_log(path):
        log = read_can_log(path, load_vehicle(vehicle, purpose='offline'), dbc,
                           progress=None if quiet else print_progress)
        cleanup.append(log)
        t_last = log.edges['engine'].last
        duration = t_last - log.edges['engine'].first
        if not quiet:
            print_can(log)
            prog = Progress(t_last, 'replaying')

        def run(prefilter, progress, two=False):     # (decoded edges: one process)
            return replay_can(log, params, prefilter, progress, initial_alpha, thresholds)
    else:
        if is_bag(path):
            bag = read_bag(path, vehicle)       # validates every message first, spills edges and truth
            drive = bag.dataset
            if not quiet:
                print_bag(bag)
        else:
            # validates everything before the chain, keeps blocks (the truth read by replay(), the worker running)
            drive = spill_dataset(path, vehicle_file=vehicle, defer_truth=True)
        cleanup.append(drive)
        duration = drive.engine.last - drive.engine.first if drive.engine.count else 0.0
        if not quiet:
            prog = Progress(drive.engine.last, 'replaying')

        counted = bag.counted if bag is not None else None
        counters = bag.chain_counters() if bag is not None else None

        def run(prefilter, progress, two=False):
            return replay(drive, params, prefilter, ecs_sync, progress, initial_alpha, thresholds, counted, counters,
                          two_processes=two)
    result = run(use_prefilter, prog, two_processes)
    cleanup.append(result['columns'])
    if prog is not None:
        prog(prog.total)  # the last line (the chain reports whole seconds only)
    baseline = None
    if compare_no_prefilter:
        baseline = run(False, None)
        cleanup.append(baseline['columns'])
        result['summary']['without_prefilter'] = {
            k: baseline['summary'].get(k) for k in ('alpha_hat', 'alpha_error', 'theta_b_rms_error',
                                                    'contact_time_error_median',
                                                    'contact_time_error_max', 'quality')}
    wall = time.monotonic() - wall
    s = result['summary']
    if bag is not None:
        s['input_kind'] = 'bag'
        s['bag'] = bag_summary(bag, result['columns'])
        if node_path and bag.live_size is not None:
            s['bag']['node_path'] = _node_path(path, bag, params, initial_alpha, quiet)
        wall = time.monotonic() - wall0
    s['wall_time_s'] = wall
    s['speed_vs_realtime'] = duration / wall if wall > 0 else None
    with ResultDir(out, 'replay', force) as tmp:
        write_csv(tmp / 'estimates.csv', result['columns'], s['quality'])
        pngs = [] if not plots else write_plots(tmp, result, baseline['columns'] if baseline else None)
        (tmp / 'summary.json').write_text(json.dumps(s, indent=2, default=float) + '\n')
    if not quiet:
        print_result(s, wall)
        print(f'wrote {out}: estimates.csv, summary.json'
              + (', ' + ', '.join(p.name for p in pngs) if pngs else ''))
    return {'summary': s, 'duration_s': duration, 'wall_s': wall, 'pngs': [p.name for p in pngs]}


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code (0 ok/degraded, 3 invalid or a drive of a batch failed, 2 bad input)."""
    args = build_parser().parse_args(argv)
    return_freed_memory()       # a long drive's passing blocks must not pile up in the process
    from . import batch  # (imports the batch machinery only here)
    if batch.is_batch(args.input):
        return batch.main_batch(args)
    if args.workers is not None or args.scheduler is not None:
        raise ValueError(f'--workers/--scheduler: only for a batch (several INPUTs, a glob or a folder of data '
                         f'sets); {args.input[0]} is one drive')
    path = Path(args.input[0])
    check_target(args.out, args.force)  # before any work: a file or a foreign folder is refused
    if args.vehicle is not None:
        load_vehicle(args.vehicle, purpose='offline')  # fail early, naming the file and key
    check_input_options(path, args.vehicle, args.dbc)
    thresholds = load_thresholds(args.quality)
    res = replay_input(path, args.out, vehicle=args.vehicle, dbc=args.dbc, params=args.params,
                       thresholds=thresholds, initial_alpha=args.initial_alpha,
                       use_prefilter=not args.no_prefilter, ecs_sync=not args.no_ecs_sync,
                       compare_no_prefilter=args.compare_no_prefilter, plots=not args.no_plots,
                       force=args.force, quiet=args.quiet, node_path=not args.no_node_path,
                       two_processes=not args.one_process and usable_cores() >= 2)
    return EXIT_INVALID if res['summary']['quality'] == INVALID else EXIT_OK

if __name__ == '__main__':
    sys.exit(run_main(main))
