"""Evaluate a controller in closed loop on the ROS-free core (SPEC section 5 metrics).

    python -m backlash_controller.evaluate --controller NAME|all [--estimated] [--alpha-scale S]
           [--noise N] [--scenario tip_in|tip_out|drive] --out FILE.json [--plot PNG]
           [--vehicle FILE] [--params FILE_OR_DIR] [--rate HZ] [--seed N] [--seconds S]

``--estimated`` feeds the law the estimators' outputs (pulse sensors and ECS
only, after a 20 s warm-up drive so that alpha_hat has converged) instead
of the plant's truth. ``--alpha-scale`` sets the plant's true alpha to S
times the vehicle file's (the controllers and estimators keep the file's
value as their model / initial guess). ``--noise`` adds measurement noise
of N times the signal levels of :mod:`.closed_loop` (0.05 = Paper I's 5 %).
The JSON holds the run's settings and the metrics under the names of SPEC
section 5.

``--scenario drive`` runs the law on an estimation drive instead (``--seconds``
long, seed ``--seed``: tip-ins and tip-outs from varied accelerations; on
estimates the law waits, under ``industrial``, until alpha_hat has seen
``min_traverses`` traverses) and writes the metrics of every manoeuvre
('manoeuvres'), the worst contact jerk and mean rise time per kind and the
request's chatter in steady driving ('summary'); ``--plot`` then shows the
whole drive.

``--controller all`` runs every controller on the same scenario (same
settings and seed), prints one comparison table and writes one JSON with a
record per controller (``records``); ``--plot`` then overlays their
acceleration and request (tip-in or tip-out only).

The JSON and the PNG are written whole or not at all, and only after the
whole computation: both go to temporary names beside them and are renamed
at the end, so that an interrupted or failed run leaves earlier files
untouched (and a failing plot leaves no new JSON either).
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import bounded_float, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import check_file_target, write_files

single_threaded_blas()   # before numpy is imported (by closed_loop), else it does not take effect

from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from .closed_loop import SCENARIO_NAMES, run_closed_loop, run_drive  # noqa: E402
from .config import load_law_params  # noqa: E402
from .laws import CONTROLLERS  # noqa: E402
from .report import fmt  # noqa: E402

__all__ = ['evaluate', 'evaluate_drive', 'main', 'ALL']

#: ``--controller`` value that runs every controller of CONTROLLERS
ALL = 'all'

#: option ranges (argparse types; ``.text`` is the range for the help)
ALPHA_SCALE = bounded_float('--alpha-scale', 0.1, 10)   # a gap 10 x smaller or larger than the file's
NOISE = bounded_float('--noise', 0, 1)                  # up to 100 % of the signal levels
SECONDS = bounded_float('--seconds', 5, 3600, 's')      # a drive needs a few manoeuvres; <= 1 h
RATE = bounded_float('--rate', 10, 1000, 'Hz')          # the plant steps 1 ms; ECS samples at 100 Hz


def evaluate(vehicle, controller: str, estimated: bool = False, alpha_scale: float = 1.0,
             noise: float = 0.0, scenario: str = 'tip_in', rate: float = 100.0, seed: int = 0,
             law_params: Optional[dict] = None):
    """Run and return (summary dict, LoopResult)."""
    t0 = time.monotonic()
    res = run_closed_loop(vehicle, controller, law_params, estimated=estimated, alpha_scale=alpha_scale,
                          noise=noise, scenario=scenario, rate=rate, seed=seed)
    out = {'controller': controller, 'estimated': estimated, 'alpha_scale': alpha_scale,
           'alpha_true': vehicle.alpha * alpha_scale, 'noise': noise, 'scenario': scenario,
           'rate_hz': rate, 'seed': seed, 't0': res.t0, 'a_ref': res.a_ref,
           'metrics': res.metrics, 'arbiter': res.counters,
           'fallback_periods_after_t0': int(sum(1 for t, f in zip(res.status['t'], res.status['fallback'])
                                                if t >= res.t0 and f)),
           'wall_time_s': time.monotonic() - t0}
    if res.estimate is not None:
        out['alpha_hat_at_t0'] = float(res.estimate['alpha'][res.estimate['t'] <= res.t0][-1])
    return out, res


def evaluate_drive(vehicle, controller: str, estimated: bool = False, alpha_scale: float = 1.0,
                   noise: float = 0.0, seconds: float = 30.0, rate: float = 100.0, seed: int = 0,
                   law_params: Optional[dict] = None):
    """Run an estimation drive and return (summary dict, DriveResult)."""
    t0 = time.monotonic()
    res = run_drive(vehicle, controller, law_params, estimated=estimated, alpha_scale=alpha_scale,
                    noise=noise, seconds=seconds, seed=seed, rate=rate)
    out = {'controller': controller, 'estimated': estimated, 'alpha_scale': alpha_scale,
           'alpha_true': vehicle.alpha * alpha_scale, 'noise': noise, 'scenario': 'drive',
           'seconds': seconds, 'rate_hz': rate, 'seed': seed, 'summary': res.summary,
           'manoeuvres': res.manoeuvres, 'arbiter': res.counters,
           'fallback_periods': int(sum(res.status['fallback'])), 'wall_time_s': time.monotonic() - t0}
    return out, res


def write_outputs(out: Path, summary: dict, plot: Optional[Path] = None, draw=None) -> Path:
    """Write the JSON (and the PNG) whole or not at all.

    Both are written to temporary names beside them first (``draw(path)``
    draws the PNG), then renamed; on any failure, Ctrl-C or SIGTERM the
    temporary files are removed and earlier files stay untouched.

    Parameters
    ----------
    out : Path
        The JSON file.
    summary : dict
        Its content.
    plot : Path, optional
        The PNG file (needs ``draw``).
    draw : callable, optional
        ``draw(path)`` writes the figure to ``path``.

    Returns
    -------
    Path
        ``out``.
    """
    files = [(out, lambda tmp: tmp.write_text(json.dumps(summary, indent=2) + '\n'))]
    if plot is not None:
        files.append((plot, draw))
    write_files(files)
    return out


def _print_drive(summary: dict, out: Path) -> None:
    print(f'{"#":>2} {"kind":<8} {"t0 s":>6} {"a from":>6} {"a_ref":>6} {"rise s":>7} {"c.jerk":>7} '
          f'{"impact":>7}  law')
    for r in summary['manoeuvres']:
        print(f'{r["k"]:>2} {r["kind"]:<8} {r["t0"]:>6.2f} {r["a_before"]:>6.2f} {r["a_ref"]:>6.2f} '
              f'{fmt(r["rise_time"]):>7} {fmt(r["contact_jerk"], 1):>7} {fmt(r["impact_speed"], 2):>7}  '
              f'{r.get("controller", "")}')
    s = summary['summary']
    print(f'{summary["controller"]} on the drive: worst contact jerk tip-in {fmt(s["tip_in"]["contact_jerk_max"], 1)}'
          f' / tip-out {fmt(s["tip_out"]["contact_jerk_max"], 1)} m/s^3, mean rise time tip-in '
          f'{fmt(s["tip_in"]["rise_time_mean"])} / tip-out {fmt(s["tip_out"]["rise_time_mean"])} s, '
          f'request chatter {fmt(s.get("request_chatter"), 2)} Nm; wrote {out}')


def _print_compare(records: list, scenario: str, out: Path) -> None:
    """One table: a row per controller (SPEC section 5 metrics, or the drive's summary)."""
    f = functools.partial(fmt, missing='-')
    if scenario == 'drive':
        print(f'{"controller":<14} {"worst c.jerk in":>15} {"worst c.jerk out":>16} {"mean rise in":>12} '
              f'{"mean rise out":>13} {"chatter":>8}')
        print(f'{"":<14} {"m/s^3":>15} {"m/s^3":>16} {"s":>12} {"s":>13} {"Nm":>8}')
        for r in records:
            s = r['summary']
            print(f'{r["controller"]:<14} {f(s["tip_in"]["contact_jerk_max"], 1):>15} '
                  f'{f(s["tip_out"]["contact_jerk_max"], 1):>16} {f(s["tip_in"]["rise_time_mean"]):>12} '
                  f'{f(s["tip_out"]["rise_time_mean"]):>13} {f(s.get("request_chatter"), 2):>8}')
    else:
        print(f'{"controller":<14} {"rise time":>9} {"contact jerk":>12} {"time to contact":>15} '
              f'{"traverse":>8}')
        print(f'{"":<14} {"s":>9} {"m/s^3":>12} {"s":>15} {"s":>8}')
        for r in records:
            m = r['metrics']
            print(f'{r["controller"]:<14} {f(m["rise_time"]):>9} {f(m["contact_jerk"], 1):>12} '
                  f'{f(m["time_to_contact"]):>15} {f(m["traverse_time"]):>8}')
    print(f'{len(records)} controllers on {scenario} (- : event not reached); wrote {out}')


def _run_all(args, vehicle, law_params) -> tuple[dict, list]:
    """Every controller on the same scenario; (one JSON-ready dict, their results)."""
    records, results = [], []
    for name in CONTROLLERS:
        print(f'evaluate: {name} on {args.scenario} ...', file=sys.stderr, flush=True)
        if args.scenario == 'drive':
            summary, res = evaluate_drive(vehicle, name, args.estimated, args.alpha_scale, args.noise,
                                          args.seconds, args.rate, args.seed, law_params)
        else:
            summary, res = evaluate(vehicle, name, args.estimated, args.alpha_scale, args.noise,
                                    args.scenario, args.rate, args.seed, law_params)
        records.append(summary)
        results.append(res)
    out = {'controller': ALL, 'controllers': list(CONTROLLERS), 'estimated': args.estimated,
           'alpha_scale': args.alpha_scale, 'noise': args.noise, 'scenario': args.scenario,
           'rate_hz': args.rate, 'seed': args.seed, 'records': records}
    if args.scenario == 'drive':
        out['seconds'] = args.seconds
    return out, results


def main(argv: Optional[Sequence[str]] = None) -> int:
    single_threaded_blas()
    p = argparse.ArgumentParser(prog='python -m backlash_controller.evaluate',
                                description=__doc__.split('\n')[0])
    p.add_argument('--controller', required=True, choices=sorted(CONTROLLERS) + [ALL],
                   help='the law to run, or all: every law on the same scenario, one comparison table')
    p.add_argument('--estimated', action='store_true', help='inputs from the estimators, not the truth')
    p.add_argument('--alpha-scale', type=ALPHA_SCALE, default=1.0,
                   help=f"true alpha / the vehicle file's ({ALPHA_SCALE.text})")
    p.add_argument('--noise', type=NOISE, default=0.0,
                   help=f'measurement noise level (0.05 = 5 %%; {NOISE.text})')
    p.add_argument('--scenario', default='tip_in', choices=SCENARIO_NAMES + ('drive',),
                   help='tip_in, tip_out, or drive (an estimation drive of tip-ins and tip-outs)')
    p.add_argument('--seconds', type=SECONDS, default=30.0,
                   help=f'length of the drive, --scenario drive ({SECONDS.text})')
    p.add_argument('--out', required=True, help='JSON file to write (not a folder)')
    p.add_argument('--plot', default=None, help='PNG of the run (acceleration, torque, theta_d, mode)')
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--params', default=None, help='controller parameter file or folder (default: shipped)')
    p.add_argument('--rate', type=RATE, default=100.0,
                   help=f"control rate ({RATE.text}; 1000/k Hz: a whole number of the plant's 1 ms "
                        'steps per period)')
    p.add_argument('--seed', type=seed_int(), default=0, help='seed (an integer within [0, 2^32-1])')
    args = p.parse_args(argv)
    out = check_file_target(args.out, '--out', 'evaluate.json')
    plot = check_file_target(args.plot, '--plot', 'evaluate.png') if args.plot else None
    if plot is not None and plot.resolve() == out.resolve():
        raise ValueError(f'--plot {plot}: the same file as --out')
    if args.controller == ALL and plot is not None and args.scenario == 'drive':
        raise ValueError('--plot with --controller all: only for --scenario tip_in or tip_out '
                         '(one PNG per drive; run the controllers one by one)')
    vehicle = load_vehicle(args.vehicle or reference_vehicle_path())
    law_params = load_law_params(args.params)
    states = 'estimated' if args.estimated else 'true'
    if args.controller == ALL:
        summary, results = _run_all(args, vehicle, law_params)

        def draw(path):
            from .plots import plot_compare
            plot_compare(results, list(CONTROLLERS), path, f'every controller on {args.scenario} '
                         f'({states} states)')
        write_outputs(out, summary, plot, draw)
        _print_compare(summary['records'], args.scenario, out)
        return 0
    if args.scenario == 'drive':
        summary, res = evaluate_drive(vehicle, args.controller, args.estimated, args.alpha_scale, args.noise,
                                      args.seconds, args.rate, args.seed, law_params)

        def draw(path):
            from .plots import plot_drive
            plot_drive(res, path, f'{args.controller} ({states} states) on an estimation drive '
                       f'(seed {args.seed})')
        write_outputs(out, summary, plot, draw)
        _print_drive(summary, out)
        return 0
    summary, res = evaluate(vehicle, args.controller, args.estimated, args.alpha_scale, args.noise,
                            args.scenario, args.rate, args.seed, law_params)

    def draw(path):
        from .plots import plot_loop
        plot_loop(res, path, f'{args.controller} ({states} states)')
    write_outputs(out, summary, plot, draw)
    m = summary['metrics']
    f = functools.partial(fmt, missing='None')
    print(f'{args.controller}: rise_time {f(m["rise_time"])} s, contact_jerk {f(m["contact_jerk"])} m/s^3, '
          f'time_to_contact {f(m["time_to_contact"])} s, traverse {f(m["traverse_time"])} s; wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
