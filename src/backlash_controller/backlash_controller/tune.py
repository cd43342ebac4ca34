"""Tune a controller for minimum rise time under driveability limits (Paper I §4.1).

    python -m backlash_controller.tune --controller NAME --vehicle FILE [--out FILE] [--force]
           [--iterations N] [--restarts R] [--scenario tip_in|tip_out|both] [--check tip_out,drive|none]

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

The same limits hold on the tip-out (``--check``; with ``--check-limits
own``, the default, its contact jerk and rise time no larger than
``industrial``'s on the tip-out; with ``comfort`` its jerk limit is the
larger of industrial's tip-out and tip-in contact jerks, one comfort limit
for the car, and its rise time free): a law tuned for tip-ins must not
shunt or oscillate on tip-outs. The ``drive`` check runs the law
on a 30 s estimation drive (seed ``--drive-seed``, default 4, apart from the
bench's drives 0-3; true states: tip-ins and
tip-outs from accelerations of 0.3-1.5 m/s^2, what ``make demo`` drives)
and holds every manoeuvre the law runs to the same limits (contact jerk,
max jerk, reaching 0.9 a_ref; with ``own``, industrial's worst contact
jerk and mean rise time of the kind on that drive): one tuned tip-in and
tip-out do not show how a law lands from other starting accelerations.
Each violation adds a penalty proportional to its size, so the optimiser
can cross infeasible regions. Progress goes to stderr, starting with the
expected duration (one evaluation timed, times the evaluations of the
starts: for the defaults about 15 min on pid and pid_comp, 30 min on the
laws with ``gap_at_tip``, whose two variants are both tried; measured on the
project's 2-core machine); the result is a parameter file in the format
the ``arbiter`` node, ``evaluate`` (``--params``) and ``make bench`` read:
``results/tune/NAME.yaml`` by default, written whole or
not at all (a temporary name, then renamed) once the tuning is done. The
shipped files (``config/controllers/NAME.yaml``, what the nodes and the
bench read by default) are overwritten only with ``--force``.
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import bounded_float, bounded_int, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import check_file_target

# before numpy is imported, else it does not take effect (measured: one evaluation
# 5.7 s with the threaded OpenBLAS on the 2-core machine, 1.0 s single-threaded)
single_threaded_blas()

import numpy as np  # noqa: E402

from backlash_common.vehicle import config_dir, load_vehicle, reference_vehicle_path  # noqa: E402

from .closed_loop import finish_loop, prepare_loop, run_closed_loop, run_drive  # noqa: E402
from .config import load_law_params, write_law_params  # noqa: E402
from .laws import CONTROLLERS  # noqa: E402
from .report import fmt  # noqa: E402

__all__ = ['TUNED_KEYS', 'CHECKS', 'Tuner', 'main', 'evaluations', 'check_out']

#: default ``--out`` (``{name}``: the law)
DEFAULT_OUT = 'results/tune/{name}.yaml'
#: wall time of one evaluation with the default checks (tip-in, tip-out, 30 s drive; s),
#: measured on the project's 2-core machine: 1.15-1.33 s (pid, pid_comp, switching, lq);
#: a whole default pid run did 518 evaluations in 661 s
MEASURED_EVAL_S = 1.2

#: option ranges (argparse types; ``.text`` is the range for the help)
ITERATIONS = bounded_int('--iterations', 1, 100_000)
RESTARTS = bounded_int('--restarts', 0, 100)
JERK_MARGIN = bounded_float('--jerk-margin', 0.1, 2)
ALPHA_RATIO = bounded_float('--alpha-ratio', 1, 10)

#: scenarios whose limits (not their rise times) can be checked
CHECKS = ('tip_in', 'tip_out', 'drive')

#: parameters the tuner varies per law (the rest keep their values)
TUNED_KEYS = {
    'industrial': (),
    'pid': ('kp', 'ki', 'kd'),
    'pid_comp': ('kp', 'ki', 'kd', 'K', 'tau_filt'),
    'switching': ('k1', 'k2', 'k3', 'k4', 'landing_offset'),
    'switching_mod': ('kp', 'ki', 'kd', 'K', 'k5', 'k6', 'k7', 'landing_offset'),
    'lq': ('q_int', 'q_osc', 'r_u', 'k5', 'k6', 'k7', 'landing_offset', 'landing_offset_out', 'contact_lead'),
    # the MPC's almost-contact set and impact bound, and its lq back-up's weights
    'mpc_b': ('theta_band', 'impact_speed', 'torque_tol', 'w_max', 'q_int', 'q_osc', 'r_u'),
    'mpc_c': ('theta_band', 'impact_speed', 'torque_tol', 'w_max', 'w_tol_c', 'dw_tol_c', 'q_int', 'q_osc', 'r_u'),
}


@dataclasses.dataclass
class Limits:
    """Driveability limits of the tuning."""

    contact_jerk: float        #: m/s^3 (industrial's)
    overshoot: float = 1.2     #: largest a / a_ref (-)
    jerk_factor: float = 1.5   #: max_jerk / contact_jerk limit (-)
    sat_time: float = 0.15     #: longest time with the request limited (s)
    rise_time: Optional[float] = None   #: a checked scenario's rise time no longer than this (s)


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
        self.drive_seed = 0      # seed of the 'drive' check
        self._why = []           # limits violated in the last cost() (for the report)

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
        self._why = []
        penalty = self._alpha_penalty(params, ms)
        total += penalty
        for sc in self.scenarios + self.checks:
            if sc == 'drive':
                try:
                    pen, ms[sc] = self._drive_cost(params, self.limits[sc])
                except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                    return 1e6, {}
                total += pen
                penalty += pen
                continue
            try:
                if sc in self.prepared:
                    loop, t0, a_ref = self.prepared[sc]
                    res = finish_loop(loop, self.name, {self.name: params}, t0, a_ref)
                else:
                    res = run_closed_loop(self.vehicle, self.name, {self.name: params}, scenario=sc,
                                          rate=self.rate)
            except (ValueError, np.linalg.LinAlgError, FloatingPointError):
                return 1e6, {}
            rise, pen, ms[sc] = self._scenario_cost(res, self.limits[sc], sc)
            total += (rise / len(self.scenarios) if sc in self.scenarios else 0.0) + pen
            penalty += pen
        ms['limits_met'] = penalty == 0.0
        ms['violations'] = list(self._why)
        return total, ms

    def _pen(self, where: str, what: str, weight: float, excess: float) -> float:
        """A penalty weight x excess (if positive), noted as a violated limit."""
        if excess > 0:
            self._why.append(f'{where}: {what} {excess:+.3g}')
            return weight * excess
        return 0.0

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
            where = f'tip_in alpha x{scale}'
            pen += self._pen(where, 'contact jerk over alpha_ratio x nominal', 0.2, cj - self.alpha_ratio * cj0)
            pen += self._pen(where, 'not settled', 1.0, 1.0 if m['settling_time'] is None else 0.0)
        return pen

    def _drive_cost(self, params: dict, lims: dict) -> tuple[float, dict]:
        """Penalties of every manoeuvre the law runs on the estimation drive (true states);
        ``lims`` per kind ('tip_in', 'tip_out'), a rise-time limit on the kind's mean."""
        res = run_drive(self.vehicle, self.name, {self.name: params}, estimated=False, seed=self.drive_seed,
                        rate=self.rate)
        pen = 0.0
        for r in res.manoeuvres:
            if r.get('controller') != self.name:
                continue
            lim = lims[r['kind']]
            cj = r['contact_jerk'] if r['contact_jerk'] is not None else 1e3
            where = f"drive {r['kind']} #{r['k']}"
            pen += self._pen(where, 'contact jerk over the limit', 0.2, cj - lim.contact_jerk)
            pen += self._pen(where, 'max jerk over the limit', 0.02,
                             (r['max_jerk'] or 0) - lim.jerk_factor * lim.contact_jerk)
            pen += self._pen(where, 'never at 0.9 a_ref', 0.5, 1.0 if r['rise_time'] is None else 0.0)
        for kind, lim in lims.items():
            mean = res.summary[kind]['rise_time_mean']
            if lim.rise_time is not None and mean is not None:
                pen += self._pen(f'drive {kind}s', "mean rise time over industrial's (s)", 1.0,
                                 mean - lim.rise_time)
        return pen, dict(res.summary, kind='drive')

    def _scenario_cost(self, res, lim: Limits, where: str = '') -> tuple[float, dict]:
        m = res.metrics
        a_ref = res.a_ref
        sel = res.truth['t'] >= res.t0
        acc = res.truth['accel'][sel] * (1 if a_ref > 0 else -1)
        rise = m['rise_time'] if m['rise_time'] is not None else 3.0
        pen = 0.0
        cj = m['contact_jerk'] if m['contact_jerk'] is not None else 1e3
        pen += self._pen(where, 'contact jerk over the limit', 0.2, cj - lim.contact_jerk)
        pen += self._pen(where, 'overshoot a / a_ref over the limit', 2.0,
                         float(np.max(acc)) / abs(a_ref) - lim.overshoot)
        pen += self._pen(where, 'max jerk over the limit', 0.02,
                         (m['max_jerk'] or 0) - lim.jerk_factor * lim.contact_jerk)
        pen += self._pen(where, 'not settled', 1.0, 1.0 if m['settling_time'] is None else 0.0)
        if lim.rise_time is not None:
            pen += self._pen(where, "rise time over industrial's (s)", 1.0, rise - lim.rise_time)
        st = res.status
        lo, hi = self.vehicle.u_min, self.vehicle.T_m_max
        limited = ((st['u_unlimited'] < lo - 1e-9) | (st['u_unlimited'] > hi + 1e-9)) & (st['t'] >= res.t0)
        pen += self._pen(where, 'request limited longer than sat_time (s)', 2.0,
                         float(np.sum(limited)) / self.rate - lim.sat_time)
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
         jerk_margin: float = 1.0, alpha_checks=(), alpha_ratio: float = 1.2,
         drive_seed: int = 4, check_limits: str = 'own', estimate=None) -> tuple[dict, dict, dict]:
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
    A 'drive' check runs the estimation drive of seed ``drive_seed`` on true
    states. ``check_limits`` 'own': a checked scenario (and each kind of
    manoeuvre on the drive) is held to industrial's contact jerk and rise
    time on that same scenario (kind); 'comfort': to the larger of its and
    the objective's contact jerk (one comfort limit for the car), rise time
    free. ``estimate``: called once before the optimisation as
    ``estimate(seconds_per_evaluation, evaluations)`` (one evaluation timed
    here, the most the optimiser runs; see :func:`evaluations`).
    """
    if check_limits not in ('own', 'comfort'):
        raise ValueError(f"check_limits must be 'own' or 'comfort', got {check_limits!r}")
    unknown = [c for c in checks if c not in CHECKS]
    if unknown:
        raise ValueError(f'unknown check {unknown[0]!r} (known: {", ".join(CHECKS)})')
    from scipy.optimize import differential_evolution, minimize
    limits, prepared = {}, {}
    for sc in tuple(scenarios) + tuple(checks):
        if sc == 'drive':
            continue
        if estimated:
            loop, _, t0, a_ref = prepare_loop(vehicle, True, scenario=sc, seed=data_seed)
            prepared[sc] = (loop, t0, a_ref)
            ref = finish_loop(loop, 'industrial', None, t0, a_ref).metrics
        else:
            ref = run_closed_loop(vehicle, 'industrial', scenario=sc).metrics
        limits[sc] = Limits(contact_jerk=jerk_margin * float(ref['contact_jerk']),
                            rise_time=ref['rise_time'] if sc not in scenarios and check_limits == 'own' else None)
    # 'comfort': a jerk the driver accepts on the objective's manoeuvre is
    # accepted on the checked one too (one comfort limit for the car)
    top = max(limits[sc].contact_jerk for sc in scenarios)
    for sc in checks:
        if sc not in scenarios and sc != 'drive' and check_limits == 'comfort':
            limits[sc] = Limits(contact_jerk=max(limits[sc].contact_jerk, top))
    if 'drive' in checks:
        ref = run_drive(vehicle, 'industrial', None, estimated=False, seed=drive_seed).summary
        limits['drive'] = {
            kind: (Limits(contact_jerk=jerk_margin * ref[kind]['contact_jerk_max'],
                          rise_time=ref[kind]['rise_time_mean']) if check_limits == 'own'
                   else Limits(contact_jerk=top)) for kind in ('tip_in', 'tip_out')}
    tuner = Tuner(vehicle, name, base, limits, scenarios, checks)
    tuner.drive_seed = int(drive_seed)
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
    if estimate is not None:
        tuner.base = dict(base, **variants[0])
        t = time.monotonic()
        tuner.objective(tuner.z0())
        estimate(time.monotonic() - t, evaluations(len(tuner.keys), iterations, restarts, len(variants),
                                                   method))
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


def evaluations(keys: int, iterations: int, restarts: int, variants: int = 1, method: str = 'nm') -> int:
    """The most evaluations :func:`tune` runs (Nelder-Mead may stop earlier).

    'nm': ``iterations`` per start, ``1 + restarts`` starts per variant;
    'de': ``(iterations + 1)`` generations of ``8 x keys`` members, then 150
    Nelder-Mead evaluations, per variant.
    """
    if method == 'de':
        return variants * ((iterations + 1) * 8 * keys + 150)
    return variants * (1 + restarts) * iterations


def _duration(seconds: float) -> str:
    return f'about {seconds / 60:.0f} min' if seconds >= 90 else f'about {seconds:.0f} s'


def check_out(path: Path, force: bool) -> Path:
    """Refuse, before any tuning, an ``--out`` that cannot or must not be written.

    Raises
    ------
    ValueError
        ``path`` is a folder, its parent is not a folder, or it lies in the
        shipped config folder (:func:`backlash_common.vehicle.config_dir`)
        and ``force`` is not set.
    """
    out = check_file_target(path, '--out', 'NAME.yaml')
    try:
        shipped = config_dir().resolve()
    except FileNotFoundError:
        shipped = None
    if shipped is not None and not force and out.resolve().is_relative_to(shipped):
        raise ValueError(f'--out {out}: is in the shipped config folder {shipped} (what the nodes, '
                         'evaluate and the bench read by default); pass --force to overwrite it, or '
                         f'write elsewhere (default {DEFAULT_OUT.format(name="NAME")})')
    return out


def _write_atomic(out: Path, name: str, params: dict, header: str) -> Path:
    """The parameter file, whole or not at all: a temporary name beside it, then renamed."""
    tmp = out.with_name(f'.{out.name}.part-{os.getpid()}')
    try:
        write_law_params(tmp, name, params, header)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return out


def _summary(ms: Optional[dict]) -> str:
    if not ms:
        return 'no feasible run yet'
    f = functools.partial(fmt, missing='None')
    met = ms.get('limits_met')
    runs = {k: m for k, m in ms.items() if isinstance(m, dict) and m.get('kind') != 'drive'}
    text = '; '.join(f"{sc}: rise {f(m.get('rise_time'), 3)} s, contact jerk {f(m.get('contact_jerk'), 1)}, "
                     f"max jerk {f(m.get('max_jerk'), 1)} m/s^3" for sc, m in runs.items())
    d = ms.get('drive')
    if isinstance(d, dict):
        text += '; drive: worst contact jerk tip-in {} / tip-out {} m/s^3'.format(
            f(d['tip_in']['contact_jerk_max'], 1), f(d['tip_out']['contact_jerk_max'], 1))
    if met is None:
        return text
    return text + ('; all limits met' if met else '; LIMITS NOT ALL MET: ' + ', '.join(ms.get('violations', [])))


def main(argv: Optional[Sequence[str]] = None) -> int:
    single_threaded_blas()
    p = argparse.ArgumentParser(prog='python -m backlash_controller.tune', description=__doc__.split('\n')[0])
    p.add_argument('--controller', required=True, choices=sorted(CONTROLLERS))
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--out', default=None,
                   help=f'parameter file to write (default {DEFAULT_OUT}; a file under the shipped '
                        'config/ folder only with --force)')
    p.add_argument('--force', action='store_true', help='allow --out to overwrite a shipped parameter file')
    p.add_argument('--start', default=None, help='parameter file or folder to start from (default: shipped)')
    p.add_argument('--iterations', type=ITERATIONS, default=250,
                   help=f'evaluations per start ({ITERATIONS.text}). The defaults (250 x 3 starts, checks '
                        f'tip_out,drive) take about 15 min for pid and pid_comp and 30 min for the laws '
                        f'with gap_at_tip (both variants tried): {MEASURED_EVAL_S:.1f} s per evaluation '
                        "measured on the project's 2-core machine; the tool prints its own estimate "
                        'at the start')
    p.add_argument('--restarts', type=RESTARTS, default=2,
                   help=f'perturbed starts besides the file values ({RESTARTS.text})')
    p.add_argument('--scenario', default='tip_in', choices=('tip_in', 'tip_out', 'both'),
                   help='scenario(s) of the rise-time objective (both: their mean)')
    p.add_argument('--check', default='tip_out,drive',
                   help='comma-separated scenarios whose limits (not their rise times) also count: '
                        'tip_in, tip_out, drive (the estimation drive, see --drive-seed), or none; '
                        'a law tuned on tip-ins must not shunt or oscillate on tip-outs')
    p.add_argument('--check-limits', default='own', choices=('own', 'comfort'),
                   help="own: a checked scenario (each kind on the drive) keeps industrial's contact jerk "
                        "and rise time on it; comfort: the larger of its and the objective's contact jerk")
    p.add_argument('--drive-seed', type=seed_int('--drive-seed'), default=4,
                   help="seed of the 'drive' check's estimation drive (default 4: apart from make bench's 0-3)")
    p.add_argument('--method', default='nm', choices=('nm', 'de'),
                   help='nm: Nelder-Mead restarts; de: differential evolution, then Nelder-Mead')
    p.add_argument('--gap-at-tip', default='both', choices=('both', 'true', 'false'),
                   help='switching laws: gap-mode law from the tip on, off, or try both')
    p.add_argument('--estimated', action='store_true',
                   help="tune on the estimators' outputs (one shared 20 s warm-up per scenario, seed "
                        '--data-seed) instead of the true states')
    p.add_argument('--data-seed', type=seed_int('--data-seed'), default=1,
                   help='seed of the drive with --estimated (an integer within [0, 2^32-1])')
    p.add_argument('--jerk-margin', type=JERK_MARGIN, default=1.0,
                   help=f"contact-jerk limit as a fraction of industrial's (e.g. 0.9: 10 %% margin; "
                        f"{JERK_MARGIN.text})")
    p.add_argument('--alpha-checks', default='',
                   help='comma-separated true-alpha scales (e.g. 0.5,2) whose tip-in contact jerk must '
                        'stay within 1.2 x the nominal one')
    p.add_argument('--alpha-ratio', type=ALPHA_RATIO, default=1.2,
                   help=f'largest contact jerk at the --alpha-checks scales / nominal (-, {ALPHA_RATIO.text})')
    p.add_argument('--seed', type=seed_int(), default=0,
                   help='seed of the perturbed starts (an integer within [0, 2^32-1])')
    p.add_argument('--quiet', action='store_true')
    args = p.parse_args(argv)
    out = check_out(Path(args.out) if args.out else Path(DEFAULT_OUT.format(name=args.controller)),
                    args.force)
    try:
        alpha_checks = tuple(float(x) for x in args.alpha_checks.split(',') if x.strip())
    except ValueError:
        raise ValueError(f'--alpha-checks: expected numbers separated by commas, got {args.alpha_checks!r}')
    if any(not (0.1 <= x <= 10) for x in alpha_checks):
        raise ValueError(f'--alpha-checks: scales must be within [0.1, 10], got {args.alpha_checks!r}')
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

    def estimate(per_eval, n):
        if not args.quiet:
            print(f'tune {name}: one evaluation took {per_eval:.2f} s; at most {n} evaluations: '
                  f'{_duration(per_eval * n)} (Ctrl-C stops it, {out} untouched)', file=sys.stderr, flush=True)

    scenarios = ('tip_in', 'tip_out') if args.scenario == 'both' else (args.scenario,)
    checks = () if args.check.strip() == 'none' else tuple(c.strip() for c in args.check.split(',') if c.strip())
    bad = [c for c in checks if c not in CHECKS]
    if bad:
        raise ValueError(f'--check: unknown scenario {bad[0]!r} (known: {", ".join(CHECKS)}, or none)')
    variants = None
    if 'gap_at_tip' in base and args.gap_at_tip != 'both':
        variants = [{'gap_at_tip': args.gap_at_tip == 'true'}]
    params, ms, limits = tune(vehicle, name, base, args.iterations, args.restarts, args.seed, scenarios,
                              checks, progress, args.method, variants, args.estimated, args.data_seed,
                              args.jerk_margin, alpha_checks, args.alpha_ratio, args.drive_seed,
                              args.check_limits, estimate)
    flat = {}
    for sc, lv in limits.items():
        flat.update({f'{sc} {k}s': v for k, v in lv.items()} if isinstance(lv, dict) else {sc: lv})
    lim = ', '.join(f'{sc} {lv.contact_jerk:.2f}' + (f' / {lv.rise_time:.3f} s' if lv.rise_time else '')
                    for sc, lv in flat.items())
    states = f'estimated states (drive seed {args.data_seed})' if args.estimated else 'true states'
    header = (f'{name} tuned by python -m backlash_controller.tune on {Path(vfile).name}, {states},\n'
              f'objective: rise time on {", ".join(scenarios)}, limits also on {", ".join(checks) or "-"} '
              f'(--check-limits {args.check_limits}; contact jerk m/s^3 / rise time of industrial: {lim}).\n'
              f'Result: {_summary(ms)}.')
    _write_atomic(out, name, params, header)
    if not args.quiet:
        print(f'tune {name}: {_summary(ms)}; wrote {out}', file=sys.stderr)
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
