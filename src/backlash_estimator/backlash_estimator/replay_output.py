"""What :mod:`.replay` writes and prints of one drive: ``estimates.csv``, the PNGs, the console lines.

ROS-free. ``estimates.csv`` is formatted :data:`CSV_CHUNK` rows at a time from the chain's column
store (a one-hour drive's 3.6 million rows are never held as text); the whole-drive plots draw the
column store's decimated view (:data:`~.column_store.PLOT_POINTS` rows), the traverse plots a window.
"""
from __future__ import annotations

import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .chain import OUTPUT_COLUMNS
from .column_store import MemoryColumns, envelope
from .drive_input import memory_truth
from .quality import INVALID
from .size_estimator import MODES

if TYPE_CHECKING:
    from .bag_replay import BagDrive
    from .can_replay import CanLog

__all__ = ['CSV_CHUNK', 'write_csv', 'write_plots', 'print_result', 'print_bag', 'print_can']


#: rows of estimates.csv formatted at a time (bounds the text held in memory: the file is the same)
CSV_CHUNK = 20_000


def write_csv(path: Path, cols, quality: str = 'ok') -> None:
    """``estimates.csv`` (``NAME.part``, renamed when complete), written ``CSV_CHUNK`` rows at a time
    from the columns (a column store, or a dict of arrays): a one-hour drive's 3.6 million rows are
    never held at once."""
    if not hasattr(cols, 'chunks'):
        cols = MemoryColumns(cols)
    num = [c for c in OUTPUT_COLUMNS if c not in ('size_mode', 'state_mode')]
    fmt = ['%.6f'] + ['%.9g'] * (len(num) - 1)
    idx = {c: k for k, c in enumerate(num)}
    tmp = path.with_name(path.name + '.part')
    with open(tmp, 'w', encoding='utf-8', newline='\n') as f:
        if quality == INVALID:
            # marked where nobody can miss it (the data-set reader accepts '#' lines;
            # pandas: read_csv(..., comment='#'))
            f.write('# quality: invalid (see summary.json quality_reasons); these estimates '
                    'are not to be used as they are\n')
        f.write(','.join(OUTPUT_COLUMNS) + '\n')
        for chunk in cols.chunks(rows=CSV_CHUNK):
            size_mode = np.asarray(chunk['size_mode'], dtype=int)
            state_mode = np.asarray(chunk['state_mode'], dtype=int)
            data = np.column_stack([np.asarray(chunk[c]) for c in num])
            lines = []
            for j in range(len(data)):
                row = [fmt[idx[c]] % data[j, idx[c]] if c in idx else
                       (MODES[size_mode[j]] if c == 'size_mode' else
                        ('contact' if state_mode[j] else 'backlash')) for c in OUTPUT_COLUMNS]
                lines.append(','.join(row) + '\n')
            f.write(''.join(lines))
    os.replace(tmp, path)


#: truth margin around a plot window (s): np.interp of the estimates' instants takes the same truth
#: neighbours from the window as from the whole truth (1 kHz)
_TRUTH_MARGIN = 0.01


def write_plots(out: Path, result: dict, baseline) -> list:
    """The PNGs: the whole-drive plots from the columns' plot view (decimated beyond
    :data:`~.column_store.PLOT_POINTS` rows), the traverse plots from windows of the columns."""
    from . import plots
    cols = result['columns']
    if not hasattr(cols, 'view'):
        cols = MemoryColumns(cols)
    truth = memory_truth(result['truth'])
    if baseline is not None and not hasattr(baseline, 'window'):
        baseline = MemoryColumns(baseline)
    alpha_true = (truth.first()['alpha'] if truth is not None else None)
    trav = result['summary'].get('traverses') or []
    t_contacts = [tv['t_contact'] for tv in trav] if trav else []
    view = cols.view()
    paths = [plots.plot_alpha(view, out / 'alpha.png', alpha_true, t_contacts,
                              result['summary']['alpha_uncertainty'], result['summary']['quality']),
             plots.plot_startup(view, out / 'startup.png', alpha_true),
             plots.plot_switching(view, out / 'switching.png', *envelope(result['ecs_t'], result['ecs_u']))]
    del view
    if truth is not None and trav:
        # a converged traverse late in the drive, as the thesis shows
        tv = trav[len(trav) * 3 // 4]
        for name, half, fn in (('theta_b.png', 0.1, plots.plot_theta_b), ('theta_d.png', 1.0, plots.plot_theta_d)):
            w = (tv['t_enter'] - half, tv['t_contact'] + half)
            tw = truth.window(w[0] - _TRUTH_MARGIN, w[1] + _TRUTH_MARGIN)
            paths.append(fn(cols.window(*w), tw, out / name, w, alpha_true,
                            None if baseline is None else baseline.window(*w)))
    return paths


def print_result(s: dict, wall: float) -> None:
    """Console lines: alpha with its uncertainty (or 'no estimate'), truth, verdict."""
    u = s['alpha_uncertainty']
    if s['alpha_is_estimate']:
        a = s['alpha_hat']
        spread = u['alpha_spread_rad']
        shift = u['alpha_stiffness_shift_rad'] or {}
        k_txt = ', '.join(f'{v:+.5f}' for v in shift.values()) or 'n/a'
        print(f"alpha (half the backlash gap, load side) = {a:.5f} rad = {math.degrees(a):.3f} deg; "
              f"filter sigma {u['alpha_sigma_filter_rad']:.5f} rad, spread of per-traverse "
              f"estimates {'n/a' if spread is None else f'{spread:.5f} rad'}, "
              f"{s['traverses_detected']} traverses, shift for k -/+10 %: {k_txt} rad "
              f"(initial guess {s['alpha_initial_guess']:.5f} rad; {wall:.1f} s wall)")
    else:
        print(f"alpha: NO ESTIMATE - the size estimator never estimated both contact sides "
              f"({s['traverses_detected']} traverses); the filter still holds the initial guess "
              f"{s['alpha_initial_guess']:.5f} rad, which is not an estimate ({wall:.1f} s wall)")
    if 'alpha_true' in s:
        def pct(x):
            return 'n/a' if x is None else f'{100 * x:.2f} %'

        def ms(x):
            return 'n/a' if x is None else f'{1e3 * x:.2f} ms'
        print(f"truth: alpha = {s['alpha_true']:.5f} rad; alpha_error {pct(s.get('alpha_error'))}, "
              f"converged after {s.get('traverses_to_converge')} traverses, theta_b RMS error "
              f"{pct(s.get('theta_b_rms_error'))} of alpha, contact time error median "
              f"{ms(s.get('contact_time_error_median'))} max {ms(s.get('contact_time_error_max'))}")
        print(f"after convergence: theta_b RMS error {pct(s.get('theta_b_rms_error_converged'))}, "
              f"contact time error median {ms(s.get('contact_time_error_median_converged'))} "
              f"max {ms(s.get('contact_time_error_max_converged'))}")
    print(f"quality: {s['quality'].upper()}" + ('' if s['quality'] == 'ok' else
                                                 ' - ' + '; '.join(s['quality_reasons'][:1])))
    for reason in s['quality_reasons'][1:]:
        print(f'  also {reason}')


def print_bag(bag: BagDrive) -> None:
    """Console line of a bag's topics and message counts (and its recovery, when a killed recorder left it)."""
    n = {t: c for t, (_, c) in bag.topics.items()}
    print(f'replay: bag {bag.dataset.folder}: ' + ', '.join(f'{t} {c}' for t, c in sorted(n.items()))
          + (f' (recovered: {bag.recovered})' if bag.recovered else ''), file=sys.stderr, flush=True)


def print_can(log: CanLog) -> None:
    """Console line of a CAN log's decode: frames, rejects by reason, lost frames, resets, stamped share."""
    h = log.health
    rejects = ', '.join(f'{v} {k[len("rejected_"):]}' for k, v in h.items() if k.startswith('rejected_') and v)
    lost = sum(v for k, v in h.items() if k.startswith('lost_'))
    resets = sum(v for k, v in h.items() if k.startswith(('decoder_resets_', 'timer_resets_')))
    print(f'CAN log: {log.frames} frames; rejected: {rejects or "none"}; {lost} frames missing from the streams; '
          f'{resets} decoder/timer resets; edges stamped: engine {100 * log.stamped_share("engine"):.0f} %, wheel '
          f'{100 * log.stamped_share("wheel"):.0f} % ({log.wall_s:.1f} s wall)', file=sys.stderr, flush=True)
    for r in log.rejected_frames[:3]:
        print(f'  rejected frame {r["frame"]} of the log: id {r["id"]} at {r["t_s"]:.6f} s, {r["reason"]}',
              file=sys.stderr)
