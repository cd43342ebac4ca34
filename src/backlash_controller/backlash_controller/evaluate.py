"""Evaluate a controller in closed loop on the ROS-free core (SPEC section 5 metrics).

    python -m backlash_controller.evaluate --controller NAME [--estimated] [--alpha-scale S]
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
"""
from __future__ import annotations

import argparse
import functools
import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import run_main, single_threaded_blas
from backlash_common.vehicle import load_vehicle, reference_vehicle_path

from .closed_loop import SCENARIO_NAMES, run_closed_loop, run_drive
from .config import load_law_params
from .laws import CONTROLLERS
from .report import fmt

__all__ = ['evaluate', 'evaluate_drive', 'main']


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


def _write(path, summary: dict) -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=2) + '\n')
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


def main(argv: Optional[Sequence[str]] = None) -> int:
    single_threaded_blas()
    p = argparse.ArgumentParser(prog='python -m backlash_controller.evaluate',
                                description=__doc__.split('\n')[0])
    p.add_argument('--controller', required=True, choices=sorted(CONTROLLERS))
    p.add_argument('--estimated', action='store_true', help='inputs from the estimators, not the truth')
    p.add_argument('--alpha-scale', type=float, default=1.0, help="true alpha / the vehicle file's")
    p.add_argument('--noise', type=float, default=0.0, help='measurement noise level (0.05 = 5 %%)')
    p.add_argument('--scenario', default='tip_in', choices=SCENARIO_NAMES + ('drive',),
                   help='tip_in, tip_out, or drive (an estimation drive of tip-ins and tip-outs)')
    p.add_argument('--seconds', type=float, default=30.0, help='length of the drive (s), --scenario drive')
    p.add_argument('--out', required=True, help='JSON file to write')
    p.add_argument('--plot', default=None, help='PNG of the run (acceleration, torque, theta_d, mode)')
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--params', default=None, help='controller parameter file or folder (default: shipped)')
    p.add_argument('--rate', type=float, default=100.0, help='control rate (Hz)')
    p.add_argument('--seed', type=int, default=0)
    args = p.parse_args(argv)
    vehicle = load_vehicle(args.vehicle or reference_vehicle_path())
    law_params = load_law_params(args.params)
    if args.scenario == 'drive':
        if not 5.0 <= args.seconds <= 3600.0:
            raise ValueError(f'--seconds must be within [5, 3600], got {args.seconds}')
        summary, res = evaluate_drive(vehicle, args.controller, args.estimated, args.alpha_scale, args.noise,
                                      args.seconds, args.rate, args.seed, law_params)
        out = _write(args.out, summary)
        if args.plot:
            from .plots import plot_drive
            plot_drive(res, args.plot, f'{args.controller} ({"estimated" if args.estimated else "true"} states)'
                       f' on an estimation drive (seed {args.seed})')
        _print_drive(summary, out)
        return 0
    summary, res = evaluate(vehicle, args.controller, args.estimated, args.alpha_scale, args.noise,
                            args.scenario, args.rate, args.seed, law_params)
    out = _write(args.out, summary)
    if args.plot:
        from .plots import plot_loop
        plot_loop(res, args.plot, f'{args.controller} ({"estimated" if args.estimated else "true"} states)')
    m = summary['metrics']
    f = functools.partial(fmt, missing='None')
    print(f'{args.controller}: rise_time {f(m["rise_time"])} s, contact_jerk {f(m["contact_jerk"])} m/s^3, '
          f'time_to_contact {f(m["time_to_contact"])} s, traverse {f(m["traverse_time"])} s; wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
