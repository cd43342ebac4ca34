"""Tune a controller for minimum rise time under driveability limits (Paper I §4.1).

    python -m backlash_controller.tune --controller NAME --vehicle FILE [--out FILE]
           [--iterations N] [--restarts R] [--scenario tip_in|tip_out|both] [--check tip_out|none]

Each law is simulated on the tip-in scenario (``--scenario``) with true
states (as in Paper I) and its parameters are optimised (Nelder-Mead on the logarithms of the
parameters, from the current file's values and ``restarts`` perturbed
starts; for the switching laws once with and once without ``gap_at_tip``)
for the shortest ``rise_time`` subject to

- ``contact_jerk`` no larger than ``industrial``'s on the same scenario,
- the acceleration never above ``overshoot`` x a_ref (default 1.2),
- ``max_jerk`` no larger than ``jerk_factor`` x industrial's contact jerk
  (default 1.5: no violent oscillation anywhere in the manoeuvre),
- the acceleration settled (within 5 %) before the end of the scenario,
- the request within [u_min, T_m_max] unlimited for all but ``sat_time``
  of the manoeuvre (default 0.15 s).

The same limits hold on the tip-out (``--check``; its rise time does not
count; its jerk limit is the larger of industrial's tip-out and tip-in
contact jerks, one comfort limit for the car): a law tuned for tip-ins
must not shunt or oscillate on tip-outs.
Each violation adds a penalty proportional to its size, so the optimiser
can cross infeasible regions. Progress goes to stderr; the result is a
parameter file the ``arbiter`` node, ``evaluate`` and ``make bench`` read
(``config/controllers/NAME.yaml`` by default).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from powertrain_sim.cli import run_main, single_threaded_blas
from powertrain_sim.vehicle import load_vehicle, reference_vehicle_path

from .closed_loop import finish_loop, prepare_loop, run_closed_loop
from .config import default_params_dir, load_law_params, write_law_params
from .laws import CONTROLLERS

__all__ = ['TUNED_KEYS', 'Tuner', 'main']

#: parameters the tuner varies per law (the rest keep their values)
TUNED_KEYS = {
    'industrial': (),
    'pid': ('kp', 'ki', 'kd'),
    'pid_comp': ('kp', 'ki', 'kd', 'K', 'tau_filt'),
    'switching': ('k1', 'k2', 'k3', 'k4', 'landing_offset'),
    'switching_mod': ('kp', 'ki', 'kd', 'K', 'k5', 'k6', 'k7', 'landing_offset'),
    'lq': ('q_int', 'q_osc', 'r_u', 'k5', 'k6', 'k7', 'landing_offset'),
}


@dataclasses.dataclass
class Limits:
    """Driveability limits of the tuning."""

    contact_jerk: float        #: m/s^3 (industrial's)
    overshoot: float = 1.2     #: largest a / a_ref (-)
    jerk_factor: float = 1.5   #: max_jerk / contact_jerk limit (-)
    sat_time: float = 0.15     #: longest time with the request limited (s)


class Tuner:
    """Penalised rise-time objective of one law on one scenario."""

    def __init__(self, vehicle, name: str, base: dict, limits: dict, scenarios=('tip_in',),
                 checks=('tip_out',), rate: float = 100.0):
        self.vehicle, self.name, self.base, self.limits = vehicle, name, dict(base), limits
        self.scenarios, self.rate = tuple(scenarios), rate
        self.checks = tuple(c for c in checks if c not in self.scenarios)
        self.prepared = {}   # scenario -> (loop, t0, a_ref) of a shared warm-up (estimated tuning)
        self.alpha_checks = ()   # alpha scales whose tip-in jerk must stay near the nominal
        self.alpha_ratio = 1.2
        self.keys = TUNED_KEYS[name]
        self.evals = 0
        self.best = (math.inf, dict(base), None)

    def params_of(self, z: np.ndarray) -> dict:
        p = dict(self.base)
        for k, val in zip(self.keys, z):
            sign = -1.0 if self.base.get(k, 1.0) < 0 else 1.0
            p[k] = sign * float(math.exp(val))
        return p

    def z0(self) -> np.ndarray:
        return np.array([math.log(max(abs(self.base[k]), 1e-6)) for k in self.keys])

    def cost(self, params: dict) -> tuple[float, dict]:
        """Rise time + penalties on the objective scenario(s), plus the penalties
        alone on the check scenario(s); metrics per scenario."""
        self.evals += 1
        try:
            CONTROLLERS[self.name][1].from_mapping(params, f'controller {self.name}')
        except ValueError:
            return 1e6, {}
        total, ms = 0.0, {}
        penalty = self._alpha_penalty(params, ms)
        total += penalty
        for sc in self.scenarios + self.checks:
            try:
                if sc in self.prepared:
                    loop, t0, a_ref = self.prepared[sc]
                    res = finish_loop(loop, self.name, {self.name: params}, t0, a_ref)
                else:
                    res = run_closed_loop(self.vehicle, self.name, {self.name: params}, scenario=sc,
                                          rate=self.rate)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                return 1e6, {}
            rise, pen, ms[sc] = self._scenario_cost(res, self.limits[sc])
            total += (rise / len(self.scenarios) if sc in self.scenarios else 0.0) + pen
            penalty += pen
        ms['limits_met'] = penalty == 0.0
        return total, ms

    def _alpha_penalty(self, params: dict, ms: dict) -> float:
        """Robustness to the gap size: the tip-in with the true alpha at each of
        ``alpha_checks`` x the file's (the law told the true alpha, as a
        converged alpha_hat would) keeps its contact jerk within
        ``alpha_ratio`` x the nominal one and settles."""
        if not self.alpha_checks:
            return 0.0
        def run(scale):
            key = ('tip_in', scale)
            if key in self.prepared:
                loop, t0, a_ref = self.prepared[key]
                return finish_loop(loop, self.name, {self.name: params}, t0, a_ref).metrics
            return run_closed_loop(self.vehicle, self.name, {self.name: params}, scenario='tip_in',
                                   rate=self.rate, alpha_scale=scale).metrics
        cj0 = run(1.0)['contact_jerk'] or 1e3
        pen = 0.0
        for scale in self.alpha_checks:
            m = run(scale)
            ms[f'tip_in alpha x{scale}'] = m
            cj = m['contact_jerk'] if m['contact_jerk'] is not None else 1e3
            pen += 0.2 * max(0.0, cj - self.alpha_ratio * cj0)
            pen += 1.0 if m['settling_time'] is None else 0.0
        return pen

    def _scenario_cost(self, res, lim: Limits) -> tuple[float, dict]:
        m = res.metrics
        a_ref = res.a_ref
        sel = res.truth['t'] >= res.t0
        acc = res.truth['accel'][sel] * (1 if a_ref > 0 else -1)
        rise = m['rise_time'] if m['rise_time'] is not None else 3.0
        pen = 0.0
        cj = m['contact_jerk'] if m['contact_jerk'] is not None else 1e3
        pen += 0.2 * max(0.0, cj - lim.contact_jerk)
        pen += 2.0 * max(0.0, float(np.max(acc)) / abs(a_ref) - lim.overshoot)
        pen += 0.02 * max(0.0, (m['max_jerk'] or 0) - lim.jerk_factor * lim.contact_jerk)
        pen += 1.0 if m['settling_time'] is None else 0.0
        st = res.status
        lo, hi = self.vehicle.u_min, self.vehicle.T_m_max
        limited = ((st['u_unlimited'] < lo - 1e-9) | (st['u_unlimited'] > hi + 1e-9)) & (st['t'] >= res.t0)
        pen += 2.0 * max(0.0, float(np.sum(limited)) / self.rate - lim.sat_time)
        return rise, pen, m

    def objective(self, z: np.ndarray) -> float:
        p = self.params_of(z)
        c, m = self.cost(p)
        if c < self.best[0]:
            self.best = (c, p, m)
        return c


def tune(vehicle, name: str, base: dict, iterations: int = 250, restarts: int = 2, seed: int = 0,
         scenarios=('tip_in',), checks=('tip_out',), progress=None, method: str = 'nm',
         variants=None, estimated: bool = False, data_seed: int = 1,
         jerk_margin: float = 1.0, alpha_checks=(), alpha_ratio: float = 1.2) -> tuple[dict, dict, dict]:
    """Tune ``name``; returns (parameters, metrics per scenario of the best, limits per scenario).

    ``method`` 'nm': Nelder-Mead from the base and ``restarts`` perturbed
    starts, ``iterations`` runs each; 'de': differential evolution within
    +-1.5 of the base's logarithms (about x/4.5 .. x4.5), ``iterations``
    generations, then Nelder-Mead from its best. ``variants``: structural
    choices to try (default: ``gap_at_tip`` off and on for the switching laws).
    ``estimated``: run the laws on the estimators' outputs, after one warm-up
    drive per scenario (seed ``data_seed``, shared by all runs; keep it apart
    from the evaluation's seed 0 so that the evaluation is on other data).
    ``jerk_margin``: the contact-jerk limit is this times industrial's (a
    calibration margin for what the estimates add). ``alpha_checks``: true
    alpha scales at which the tip-in's contact jerk must stay within
    ``alpha_ratio`` x the nominal one (robustness to wear; issue 4 asks 1.3).
    """
    from scipy.optimize import differential_evolution, minimize
    limits, prepared = {}, {}
    for sc in tuple(scenarios) + tuple(checks):
        if estimated:
            loop, _, t0, a_ref = prepare_loop(vehicle, True, scenario=sc, seed=data_seed)
            prepared[sc] = (loop, t0, a_ref)
            ref = finish_loop(loop, 'industrial', None, t0, a_ref).metrics
        else:
            ref = run_closed_loop(vehicle, 'industrial', scenario=sc).metrics
        limits[sc] = Limits(contact_jerk=jerk_margin * float(ref['contact_jerk']))
    # a jerk the driver accepts on the objective's manoeuvre is accepted on the
    # checked one too: the comfort limit is one number for the car
    top = max(limits[sc].contact_jerk for sc in scenarios)
    for sc in checks:
        if sc not in scenarios:
            limits[sc] = Limits(contact_jerk=max(limits[sc].contact_jerk, top))
    tuner = Tuner(vehicle, name, base, limits, scenarios, checks)
    if estimated:
        for scale in (1.0,) + tuple(alpha_checks):
            loop, _, t0, a_ref = prepare_loop(vehicle, True, alpha_scale=scale, seed=data_seed)
            prepared[('tip_in', scale)] = (loop, t0, a_ref)
    tuner.prepared = prepared
    tuner.alpha_checks = tuple(alpha_checks)
    tuner.alpha_ratio = float(alpha_ratio)
    if not tuner.keys:
        c, m = tuner.cost(dict(base))
        return dict(base), m, limits
    rng = np.random.default_rng(seed)
    if variants is None:
        variants = [dict()] if 'gap_at_tip' not in base else [{'gap_at_tip': False}, {'gap_at_tip': True}]
    j = 0
    for var in variants:
        tuner.base = dict(base, **var)
        z0 = tuner.z0()
        if method == 'de':
            def cb(_xk, convergence=0.0, j=j):
                if progress:
                    progress(j, tuner)
            r = differential_evolution(tuner.objective, [(z - 1.5, z + 1.5) for z in z0], maxiter=iterations,
                                       popsize=8, seed=seed, polish=False, callback=cb, x0=z0, tol=1e-3)
            starts = [r.x]
        else:
            starts = [z0] + [z0 + rng.normal(0, 0.5, len(tuner.keys)) for _ in range(restarts)]
        for z in starts:
            def cb2(_xk, j=j):
                if progress:
                    progress(j, tuner)
            minimize(tuner.objective, z, method='Nelder-Mead', callback=cb2,
                     options={'maxfev': iterations if method == 'nm' else 150, 'xatol': 1e-3,
                              'fatol': 1e-4})
            j += 1
    return tuner.best[1], tuner.best[2], limits


def _summary(ms: Optional[dict]) -> str:
    if not ms:
        return 'no feasible run yet'
    f = lambda v, d: 'None' if v is None else f'{v:.{d}f}'  # noqa: E731
    met = ms.get('limits_met')
    runs = {k: m for k, m in ms.items() if isinstance(m, dict)}
    text = '; '.join(f"{sc}: rise {f(m.get('rise_time'), 3)} s, contact jerk {f(m.get('contact_jerk'), 1)}, "
                     f"max jerk {f(m.get('max_jerk'), 1)} m/s^3" for sc, m in runs.items())
    return text + ('' if met is None else ('; all limits met' if met else '; LIMITS NOT ALL MET'))


def main(argv: Optional[Sequence[str]] = None) -> int:
    single_threaded_blas()
    p = argparse.ArgumentParser(prog='python -m backlash_controller.tune', description=__doc__.split('\n')[0])
    p.add_argument('--controller', required=True, choices=sorted(CONTROLLERS))
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--out', default=None, help='parameter file to write (default config/controllers/NAME.yaml)')
    p.add_argument('--start', default=None, help='parameter file or folder to start from (default: shipped)')
    p.add_argument('--iterations', type=int, default=250, help='evaluations per start')
    p.add_argument('--restarts', type=int, default=2, help='perturbed starts besides the file values')
    p.add_argument('--scenario', default='tip_in', choices=('tip_in', 'tip_out', 'both'),
                   help='scenario(s) of the rise-time objective (both: their mean)')
    p.add_argument('--check', default='tip_out', choices=('tip_in', 'tip_out', 'none'),
                   help='scenario whose limits (not its rise time) also count: a law tuned on tip-ins '
                        'must not shunt or oscillate on tip-outs')
    p.add_argument('--method', default='nm', choices=('nm', 'de'),
                   help='nm: Nelder-Mead restarts; de: differential evolution, then Nelder-Mead')
    p.add_argument('--gap-at-tip', default='both', choices=('both', 'true', 'false'),
                   help='switching laws: gap-mode law from the tip on, off, or try both')
    p.add_argument('--estimated', action='store_true',
                   help="tune on the estimators' outputs (one shared 20 s warm-up per scenario, seed "
                        '--data-seed) instead of the true states')
    p.add_argument('--data-seed', type=int, default=1, help='seed of the drive with --estimated')
    p.add_argument('--jerk-margin', type=float, default=1.0,
                   help="contact-jerk limit as a fraction of industrial's (e.g. 0.9: 10 %% margin)")
    p.add_argument('--alpha-checks', default='',
                   help='comma-separated true-alpha scales (e.g. 0.5,2) whose tip-in contact jerk must '
                        'stay within 1.2 x the nominal one')
    p.add_argument('--alpha-ratio', type=float, default=1.2,
                   help='largest contact jerk at the --alpha-checks scales / nominal (-)')
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--quiet', action='store_true')
    args = p.parse_args(argv)
    if args.iterations < 1 or args.restarts < 0:
        raise ValueError('--iterations must be >= 1 and --restarts >= 0')
    try:
        alpha_checks = tuple(float(x) for x in args.alpha_checks.split(',') if x.strip())
    except ValueError:
        raise ValueError(f'--alpha-checks: expected numbers separated by commas, got {args.alpha_checks!r}')
    if any(not (0.1 <= x <= 10) for x in alpha_checks):
        raise ValueError(f'--alpha-checks: scales must be within [0.1, 10], got {args.alpha_checks!r}')
    if not 1.0 <= args.alpha_ratio <= 10.0:
        raise ValueError(f'--alpha-ratio must be within [1, 10], got {args.alpha_ratio}')
    if not 0.1 <= args.jerk_margin <= 2.0:
        raise ValueError(f'--jerk-margin must be within [0.1, 2], got {args.jerk_margin}')
    vfile = args.vehicle or reference_vehicle_path()
    vehicle = load_vehicle(vfile)
    name = args.controller
    try:
        shipped = load_law_params(args.start)
    except FileNotFoundError:
        if args.start:
            raise
        shipped = {}
    base = dataclasses.asdict(shipped.get(name, CONTROLLERS[name][1]()))
    t_start = time.monotonic()
    last = [0.0]

    def progress(j, tuner):
        now = time.monotonic()
        if args.quiet or now - last[0] < 2.0:
            return
        last[0] = now
        c, _, ms = tuner.best
        print(f'tune {name}: start {j + 1}, {tuner.evals} runs, best cost {c:.4f} '
              f'({_summary(ms)}), {now - t_start:.0f} s', file=sys.stderr, flush=True)

    scenarios = ('tip_in', 'tip_out') if args.scenario == 'both' else (args.scenario,)
    checks = () if args.check == 'none' else (args.check,)
    variants = None
    if 'gap_at_tip' in base and args.gap_at_tip != 'both':
        variants = [{'gap_at_tip': args.gap_at_tip == 'true'}]
    params, ms, limits = tune(vehicle, name, base, args.iterations, args.restarts, args.seed, scenarios,
                              checks, progress, args.method, variants, args.estimated, args.data_seed,
                              args.jerk_margin, alpha_checks, args.alpha_ratio)
    out = Path(args.out) if args.out else default_params_dir() / f'{name}.yaml'
    lim = ', '.join(f'{sc} {lv.contact_jerk:.2f}' for sc, lv in limits.items())
    states = f'estimated states (drive seed {args.data_seed})' if args.estimated else 'true states'
    header = (f'{name} tuned by python -m backlash_controller.tune on {Path(vfile).name}, {states},\n'
              f'objective: rise time on {", ".join(scenarios)}, limits also on {", ".join(checks) or "-"} '
              f'(contact jerk of industrial: {lim} m/s^3).\nResult: {_summary(ms)}.')
    write_law_params(out, name, params, header)
    if not args.quiet:
        print(f'tune {name}: {_summary(ms)}; wrote {out}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
