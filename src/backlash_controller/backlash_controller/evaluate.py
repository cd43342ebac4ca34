"""Evaluate a controller in closed loop on the ROS-free core (SPEC section 5 metrics).

    python -m backlash_controller.evaluate --controller NAME [--estimated] [--alpha-scale S]
           [--noise N] [--scenario tip_in|tip_out] --out FILE.json [--plot PNG]
           [--vehicle FILE] [--params FILE_OR_DIR] [--rate HZ] [--seed N]

``--estimated`` feeds the law the estimators' outputs (pulse sensors and ECS
only, after a 20 s warm-up drive so that alpha_hat has converged) instead
of the plant's truth. ``--alpha-scale`` sets the plant's true alpha to S
times the vehicle file's (the controllers and estimators keep the file's
value as their model / initial guess). ``--noise`` adds measurement noise
of N times the signal levels of :mod:`.closed_loop` (0.05 = Paper I's 5 %).
The JSON holds the run's settings and the metrics under the names of SPEC
section 5.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from powertrain_sim.cli import run_main, single_threaded_blas
from powertrain_sim.vehicle import load_vehicle, reference_vehicle_path

from .closed_loop import SCENARIO_NAMES, run_closed_loop
from .config import load_law_params
from .laws import CONTROLLERS

__all__ = ['evaluate', 'main']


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


def main(argv: Optional[Sequence[str]] = None) -> int:
    single_threaded_blas()
    p = argparse.ArgumentParser(prog='python -m backlash_controller.evaluate',
                                description=__doc__.split('\n')[0])
    p.add_argument('--controller', required=True, choices=sorted(CONTROLLERS))
    p.add_argument('--estimated', action='store_true', help='inputs from the estimators, not the truth')
    p.add_argument('--alpha-scale', type=float, default=1.0, help="true alpha / the vehicle file's")
    p.add_argument('--noise', type=float, default=0.0, help='measurement noise level (0.05 = 5 %%)')
    p.add_argument('--scenario', default='tip_in', choices=SCENARIO_NAMES)
    p.add_argument('--out', required=True, help='JSON file to write')
    p.add_argument('--plot', default=None, help='PNG of the run (acceleration, torque, theta_d, mode)')
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--params', default=None, help='controller parameter file or folder (default: shipped)')
    p.add_argument('--rate', type=float, default=100.0, help='control rate (Hz)')
    p.add_argument('--seed', type=int, default=0)
    args = p.parse_args(argv)
    vehicle = load_vehicle(args.vehicle or reference_vehicle_path())
    law_params = load_law_params(args.params)
    summary, res = evaluate(vehicle, args.controller, args.estimated, args.alpha_scale, args.noise,
                            args.scenario, args.rate, args.seed, law_params)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=2) + '\n')
    if args.plot:
        from .plots import plot_loop
        plot_loop(res, args.plot, f'{args.controller} ({"estimated" if args.estimated else "true"} states)')
    m = summary['metrics']
    fmt = lambda v: 'None' if v is None else f'{v:.3f}'  # noqa: E731
    print(f'{args.controller}: rise_time {fmt(m["rise_time"])} s, contact_jerk {fmt(m["contact_jerk"])} m/s^3, '
          f'time_to_contact {fmt(m["time_to_contact"])} s, traverse {fmt(m["traverse_time"])} s; wrote {out}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
