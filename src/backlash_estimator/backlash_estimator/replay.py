"""Offline replay of a recorded drive through the estimators.

    python -m backlash_estimator.replay INPUT --out DIR [--vehicle FILE] [--params FILE]

INPUT is a raw pulse data set folder (SPEC section 3). The replay runs the
very same core as the nodes (decoder, prefilters, size and state
estimators, :mod:`.chain`) and writes

- ``DIR/estimates.csv``: ``t, alpha_hat, alpha_hat_filtered, theta_o_pos,
  theta_o_neg, size_mode, theta_b_hat, theta_d_hat, omega_m_hat,
  omega_l_hat, state_mode`` at the state estimator's rate (1 kHz), the modes
  as words (``wait+ wait- est+ est-``, ``contact backlash``);
- ``DIR/summary.json``: final alpha_hat, traverses detected, ECS clock
  alignment, decoder counters and, when truth.csv is present, every
  estimation metric of SPEC section 5;
- PNGs: ``alpha.png`` (thesis Fig. 4.4), ``startup.png`` (Fig. 4.5),
  ``switching.png`` (Paper VI Fig. 4), ``theta_d.png`` (Fig. 6),
  ``theta_b.png`` (Fig. 7).

The data set is validated completely before anything is computed; a bad
file stops the replay with a message naming the file, row and column and
exit code 2, and nothing is written. Outputs are written under temporary
names and renamed at the end, so a folder never presents half a result.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import Progress, run_main, single_threaded_blas

single_threaded_blas()

import numpy as np  # noqa: E402

from backlash_common.vehicle import config_dir, load_vehicle  # noqa: E402

from .chain import OUTPUT_COLUMNS, EstimatorChain  # noqa: E402
from .dataset_io import load_dataset  # noqa: E402
from .ecs_sync import estimate_ecs_offset  # noqa: E402
from .est_metrics import estimation_summary  # noqa: E402
from .params import load_estimator_config  # noqa: E402
from .size_estimator import MODES, SizeParams  # noqa: E402
from .state_estimator import StateParams  # noqa: E402

__all__ = ['replay', 'main']


def default_params_path() -> Path:
    """config/estimator.yaml."""
    return config_dir() / 'estimator.yaml'


def traverse_switches(contacts) -> list:
    """Contact instants of the estimator that change the contact side.

    A re-contact on the side just left (a bounce or a flicker of the mode at
    the start of a traverse) is not the traverse's contact.
    """
    out = []
    last = None
    for t, side in contacts:
        if side != last:
            out.append(t)
        last = side
    return out


#: alpha error (-) the state estimator's alpha must stay within for the
#: ``*_converged`` figures: the size estimator's accuracy target (issue 3).
CONVERGED_TOL = 0.03


def converged_metrics(truth: dict, alpha_true: float, cols: dict, contacts, m: dict,
                      tol: float = CONVERGED_TOL) -> dict:
    """theta_b and contact-time metrics from the first traverse after convergence.

    The estimators start from an initial guess of alpha (half the true one
    in the benchmarks); until the alpha the state estimator uses -- the
    low-passed alpha_hat_filtered -- has converged, the position estimate is
    necessarily off (a 5 % error of a 0.058 rad gap is 4 ms of contact
    time). These figures cover the traverses after which the filtered
    estimate stays within ``tol`` of the truth (keys ``*_converged``;
    ``traverses_to_converge_filtered``).
    """
    mf = estimation_summary(truth['t'], truth['theta_b'], alpha_true, alpha_t=cols['t'],
                            alpha_hat=cols['alpha_hat_filtered'], est_t=cols['t'],
                            theta_b_hat=cols['theta_b_hat'],
                            switch_times=traverse_switches(contacts), tol=tol)
    conv = mf.get('traverses_to_converge')
    trav = m.get('traverses') or []
    if conv is None or conv >= len(trav):
        return {'theta_b_rms_error_converged': None, 'contact_time_error_median_converged': None,
                'contact_time_error_max_converged': None, 'converged_from_t': None,
                'traverses_to_converge_filtered': conv}
    t_from = trav[conv]['t_enter'] - 0.05
    sel = np.asarray(truth['t']) >= t_from
    sub = {k: np.asarray(v)[sel] for k, v in truth.items()}
    mc = estimation_summary(sub['t'], sub['theta_b'], alpha_true, alpha_t=cols['t'],
                            alpha_hat=cols['alpha_hat'], est_t=cols['t'],
                            theta_b_hat=cols['theta_b_hat'],
                            switch_times=[t for t in traverse_switches(contacts) if t >= t_from])
    return {'theta_b_rms_error_converged': mc['theta_b_rms_error'],
            'contact_time_error_median_converged': mc['contact_time_error_median'],
            'contact_time_error_max_converged': mc['contact_time_error_max'],
            'converged_from_t': t_from, 'traverses_to_converge_filtered': conv}


def replay(ds, params_file=None, use_prefilter: bool = True, ecs_sync: bool = True,
           progress=None, initial_alpha: Optional[float] = None) -> dict:
    """Run the estimators over a loaded data set (:func:`.dataset_io.load_dataset`).

    Returns a dict with 'columns' (the estimates), 'summary', 'dataset',
    'contacts' and 'vehicle'.
    """
    pfile = params_file or default_params_path()
    sections = load_estimator_config(pfile)
    try:
        size_p = SizeParams.from_mapping(sections.get('size'), 'size')
        state_p = StateParams.from_mapping(sections.get('state'), 'state')
        EstimatorChain(ds.vehicle, size_p, state_p, sections.get('prefilter'), use_prefilter)
    except ValueError as exc:
        raise ValueError(f'{pfile}: {exc}') from exc
    vehicle = ds.vehicle if initial_alpha is None else ds.vehicle.replace(alpha=initial_alpha)
    ecs_t = np.asarray(ds.ecs['t'], dtype=float)
    sync = None
    if ecs_sync and 'engine_speed' in ds.ecs and np.any(np.isfinite(ds.ecs['engine_speed'])):
        sync = estimate_ecs_offset(ds.engine_t, vehicle.engine_teeth, vehicle.engine_missing_teeth,
                                   ecs_t, np.asarray(ds.ecs['engine_speed'], dtype=float))
        if sync.ok:
            ecs_t = ecs_t + sync.offset
    chain = EstimatorChain(vehicle, size_p, state_p, sections.get('prefilter'), use_prefilter)
    res = chain.run(ds.engine_t, ds.wheel_t, ecs_t, np.asarray(ds.ecs['torque_request'], float),
                    progress=progress)
    cols = res.columns
    summary = {
        'input': str(ds.folder), 'alpha_hat': float(cols['alpha_hat'][-1]),
        'alpha_hat_filtered': float(cols['alpha_hat_filtered'][-1]),
        'alpha_initial_guess': vehicle.alpha, 'traverses_detected': res.traverses,
        'estimator_contacts': len(res.contacts), 'samples': int(len(cols['t'])),
        'rate_hz': state_p.rate, 'size_rate_hz': size_p.rate, 'prefilter': use_prefilter,
        'ecs_sync': None if sync is None else {
            'offset_s': sync.offset, 'ok': sync.ok, 'reason': sync.reason,
            'residual_rms_rad_s': sync.residual_rms, 'applied': bool(sync.ok)},
        'decoder_counters': res.counters,
        # reversing needs a standstill; the tooth sensors cannot tell the
        # direction, so after one the estimates assume forward rotation
        'standstills': int(res.counters.get('engine_restarts', 0) + res.counters.get('wheel_restarts', 0)),
        'direction': 'forward assumed (direction-blind sensors)',
    }
    if ds.truth is not None:
        tr = ds.truth
        alpha_true = float(np.asarray(tr['alpha'])[0])
        m = estimation_summary(tr['t'], tr['theta_b'], alpha_true, alpha_t=cols['t'],
                               alpha_hat=cols['alpha_hat'], est_t=cols['t'],
                               theta_b_hat=cols['theta_b_hat'],
                               switch_times=traverse_switches(res.contacts))
        summary['alpha_true'] = alpha_true
        summary.update(m)
        summary.update(converged_metrics(tr, alpha_true, cols, res.contacts, m))
    return {'columns': cols, 'summary': summary, 'dataset': ds, 'contacts': res.contacts,
            'vehicle': vehicle}


def _write_csv(path: Path, cols: dict) -> None:
    n = len(cols['t'])
    size_mode = np.asarray(cols['size_mode'], dtype=int)
    state_mode = np.asarray(cols['state_mode'], dtype=int)
    num = [c for c in OUTPUT_COLUMNS if c not in ('size_mode', 'state_mode')]
    data = np.column_stack([cols[c] for c in num])
    fmt = ['%.6f'] + ['%.9g'] * (len(num) - 1)
    lines = [','.join(OUTPUT_COLUMNS)]
    idx = {c: k for k, c in enumerate(num)}
    for j in range(n):
        row = [fmt[idx[c]] % data[j, idx[c]] if c in idx else
               (MODES[size_mode[j]] if c == 'size_mode' else
                ('contact' if state_mode[j] else 'backlash')) for c in OUTPUT_COLUMNS]
        lines.append(','.join(row))
    tmp = path.with_name(path.name + '.part')
    tmp.write_text('\n'.join(lines) + '\n')
    os.replace(tmp, path)


def _plots(out: Path, result: dict, baseline: Optional[dict]) -> list:
    from . import plots
    cols = result['columns']
    ds = result['dataset']
    truth = ds.truth
    alpha_true = float(truth['alpha'][0]) if truth is not None else None
    trav = result['summary'].get('traverses') or []
    t_contacts = [tv['t_contact'] for tv in trav] if trav else []
    paths = [plots.plot_alpha(cols, out / 'alpha.png', alpha_true, t_contacts),
             plots.plot_startup(cols, out / 'startup.png', alpha_true),
             plots.plot_switching(cols, out / 'switching.png', np.asarray(ds.ecs['t']),
                                  np.asarray(ds.ecs['torque_request']))]
    if truth is not None and trav:
        # a converged traverse late in the drive, as the thesis shows
        tv = trav[len(trav) * 3 // 4]
        w = (tv['t_enter'] - 0.1, tv['t_contact'] + 0.1)
        paths.append(plots.plot_theta_b(cols, truth, out / 'theta_b.png', w, alpha_true, baseline))
        w2 = (tv['t_enter'] - 1.0, tv['t_contact'] + 1.0)
        paths.append(plots.plot_theta_d(cols, truth, out / 'theta_d.png', w2, alpha_true, baseline))
    return paths


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog='python -m backlash_estimator.replay', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('input', type=Path, help='raw pulse data set folder (SPEC section 3)')
    p.add_argument('--out', type=Path, required=True, help='output folder')
    p.add_argument('--vehicle', type=Path, default=None, help="vehicle file (default: the data set's)")
    p.add_argument('--params', type=Path, default=None, help='estimator parameters (config/estimator.yaml)')
    p.add_argument('--initial-alpha', type=float, default=None, help='initial guess of alpha (rad)')
    p.add_argument('--no-prefilter', action='store_true', help='feed the raw count-based angles')
    p.add_argument('--no-ecs-sync', action='store_true', help='do not align the ECS clock')
    p.add_argument('--compare-no-prefilter', action='store_true',
                   help='also run without prefilter and draw it in the plots')
    p.add_argument('--no-plots', action='store_true')
    p.add_argument('--quiet', action='store_true')
    args = p.parse_args(argv)
    if args.vehicle is not None:
        load_vehicle(args.vehicle)  # fail early, naming the file and key
    wall = time.monotonic()
    prog = None
    if not args.quiet:
        print(f'replay: checking {args.input} ...', file=sys.stderr, flush=True)
    ds = load_dataset(args.input, vehicle_file=args.vehicle)  # validates everything first
    duration = float(ds.engine_t[-1] - ds.engine_t[0]) if len(ds.engine_t) else 0.0
    if not args.quiet:
        prog = Progress(float(ds.engine_t[-1]), 'replaying')
    result = replay(ds, args.params, not args.no_prefilter, not args.no_ecs_sync, prog,
                    args.initial_alpha)
    baseline = None
    if args.compare_no_prefilter:
        baseline = replay(ds, args.params, False, not args.no_ecs_sync, None, args.initial_alpha)
        result['summary']['without_prefilter'] = {
            k: baseline['summary'].get(k) for k in ('alpha_hat', 'alpha_error', 'theta_b_rms_error',
                                                    'contact_time_error_median',
                                                    'contact_time_error_max')}
    wall = time.monotonic() - wall
    result['summary']['wall_time_s'] = wall
    result['summary']['speed_vs_realtime'] = duration / wall if wall > 0 else None
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / 'estimates.csv', result['columns'])
    pngs = [] if args.no_plots else _plots(out, result, baseline['columns'] if baseline else None)
    tmp = out / 'summary.json.part'
    tmp.write_text(json.dumps(result['summary'], indent=2, default=float) + '\n')
    os.replace(tmp, out / 'summary.json')
    s = result['summary']
    if not args.quiet:
        print(f"alpha_hat = {s['alpha_hat']:.5f} rad (initial guess {s['alpha_initial_guess']:.5f}), "
              f"{s['traverses_detected']} traverses, {wall:.1f} s wall")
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
        print(f'wrote {out / "estimates.csv"}, {out / "summary.json"}'
              + (', ' + ', '.join(str(p) for p in pngs) if pngs else ''))
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
