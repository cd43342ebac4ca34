"""Control benchmark (``results/bench/control.json``), run by ``make bench``.

Every controller x {true, estimated states} x true alpha {0.5, 1, 2} x the
vehicle file's x {no noise, 5 % measurement noise} on the tip-in scenario
(Paper I Figs. 6-8), with the shipped tuned parameters
(``config/controllers``). Estimated runs share one 20 s warm-up drive per
(alpha, noise) under ``industrial`` (the warm-up does not depend on the
law). Figures of issue 4:

- the best active controller (switching, switching_mod, lq) with estimated
  states: rise_time at least 30 % shorter than industrial's (also estimated)
  at no larger contact_jerk;
- that controller with the true alpha at 0.5x and 2x: contact_jerk <= 1.3x
  its nominal value;
- pid_comp beats pid (shorter rise time at no larger contact jerk), and the
  switching controllers traverse faster than both (true states, Paper I).

Drives (``drives`` in the JSON): the best active controller and
``industrial`` on 30 s estimation drives (seeds 0-3: tip-ins and tip-outs
from accelerations of 0.3-1.5 m/s^2, what ``make demo`` drives), estimated
states, the estimators starting from half the true alpha as in the demo
(the law waits for alpha_hat, under ``industrial``). Figures: the worst
contact jerk over each drive's tip-ins and over its tip-outs run by the law
no larger than ``industrial``'s worst of the same kind on the same drive
(the goal: tip-ins *and* tip-outs free of shunt), the mean rise time per
kind against industrial's, and the request's chatter in steady driving
(std of the change per control period, at least 1 s after every change of
the driver's request) <= 5 Nm (2.5 % of T_m_max: no audible or visible
torque noise from state feedback on estimates).
"""
from __future__ import annotations

import contextlib
import time
from typing import Optional

from backlash_common.bench import Figure, machine_info
from backlash_common.vehicle import default_vehicle

from .closed_loop import finish_loop, prepare_loop, run_drive
from .config import load_law_params
from .laws import CONTROLLERS
from .limit import LimitTable, add_limit_columns, plot_traverses, trace
from .mpc_bench import MPC_LAWS, StepTimer, pwa_tip_in
from .report import fmt

__all__ = ['bench_control', 'bench_drives', 'ACTIVE', 'DRIVE_SEEDS', 'CHATTER_LIMIT']

ACTIVE = ('switching', 'switching_mod', 'lq')
ALPHAS = (0.5, 1.0, 2.0)
NOISES = (0.0, 0.05)
DRIVE_SEEDS = (0, 1, 2, 3)
#: largest std of the request's change per period in steady driving (Nm)
CHATTER_LIMIT = 5.0
KEYS = ('rise_time', 'contact_jerk', 'time_to_contact', 'traverse_time', 'impact_speed', 'settling_time',
        'max_jerk')


def _run_grid(vehicle, law_params, progress=None, traces: Optional[dict] = None) -> list[dict]:
    """The runs' rows (every law x states x alpha x noise).

    ``traces`` gets each law's tip-in on true states, nominal alpha, no noise; the MPC laws' rows at
    nominal alpha, no noise, get ``step_times`` (:class:`~.mpc_bench.StepTimer`).
    """
    rows = []
    for estimated in (False, True):
        for scale in ALPHAS:
            for noise in NOISES:
                t = time.monotonic()
                loop, _, t0, a_ref = prepare_loop(vehicle, estimated, scale, noise)
                nominal = scale == 1.0 and noise == 0.0
                for name in CONTROLLERS:
                    timed = name in MPC_LAWS and nominal
                    with StepTimer(name) if timed else contextlib.nullcontext() as timer:
                        res = finish_loop(loop, name, law_params, t0, a_ref)
                    row = {'controller': name, 'states': 'estimated' if estimated else 'true',
                           'alpha_scale': scale, 'noise': noise}
                    row.update({k: res.metrics.get(k) for k in KEYS})
                    row['fallback_periods'] = int(sum(1 for tt, f in zip(res.status['t'], res.status['fallback'])
                                                      if tt >= t0 and f))
                    if timed:
                        row['step_times'] = timer.summary(t0 - 0.5)
                    rows.append(row)
                    if traces is not None and not estimated and nominal:
                        traces[name] = trace(res, t0)
                if progress:
                    progress(f'{"estimated" if estimated else "true"} states, alpha x{scale}, noise {noise}: '
                             f'{time.monotonic() - t:.1f} s')
    return rows


def bench_drives(vehicle, law_params, law: str, seeds=DRIVE_SEEDS, progress=None) -> list[dict]:
    """``law`` and ``industrial`` on estimation drives; one summary per (law, seed)."""
    out = []
    guess = vehicle.replace(alpha=0.5 * vehicle.alpha)    # as make demo: alpha_hat starts at half
    for seed in seeds:
        for name in (law, 'industrial'):
            t = time.monotonic()
            res = run_drive(guess, name, law_params, estimated=True, alpha_scale=2.0, seed=seed)
            out.append({'controller': name, 'seed': seed, 'summary': res.summary,
                        'manoeuvres': [{k: r.get(k) for k in ('k', 'kind', 't0', 'a_before', 'a_ref',
                                                              'rise_time', 'contact_jerk', 'impact_speed',
                                                              'traverse_time', 'controller')}
                                       for r in res.manoeuvres]})
            if progress:
                progress(f'drive seed {seed}, {name}: {time.monotonic() - t:.1f} s')
    return out


def format_drives(drives: list[dict]) -> str:
    """One line per (law, seed): worst contact jerk and mean rise time per kind, chatter."""
    f = fmt
    head = (f'{"controller":<14} {"seed":>4} {"tip-ins":>7} {"worst jerk":>10} {"mean rise":>9} '
            f'{"tip-outs":>8} {"worst jerk":>10} {"mean rise":>9} {"chatter Nm":>10}')
    lines = [head, '-' * len(head)]
    for d in drives:
        s, i, o = d['summary'], d['summary']['tip_in'], d['summary']['tip_out']
        lines.append(f'{d["controller"]:<14} {d["seed"]:>4} {i["manoeuvres"]:>7} {f(i["contact_jerk_max"], 1):>10} '
                     f'{f(i["rise_time_mean"]):>9} {o["manoeuvres"]:>8} {f(o["contact_jerk_max"], 1):>10} '
                     f'{f(o["rise_time_mean"]):>9} {f(s.get("request_chatter"), 2):>10}')
    return '\n'.join(lines)


def _drive_figures(drives: list[dict], law: str) -> list:
    figs = []
    by = {(d['controller'], d['seed']): d['summary'] for d in drives}
    seeds = sorted({d['seed'] for d in drives})
    for kind in ('tip_in', 'tip_out'):
        worse, rat, txt = [], [], []
        for seed in seeds:
            a, b = by[(law, seed)][kind], by[('industrial', seed)][kind]
            ja, jb = a['contact_jerk_max'], b['contact_jerk_max']
            ok = ja is not None and jb is not None and ja <= jb and a['not_risen'] == 0 and a['manoeuvres'] > 0
            worse.append(not ok)
            txt.append(f'{"-" if ja is None else f"{ja:.1f}"}/{"-" if jb is None else f"{jb:.1f}"}')
            if a['rise_time_mean'] and b['rise_time_mean']:
                rat.append(a['rise_time_mean'] / b['rise_time_mean'])
        figs.append(Figure(f'drives (estimated): {law} worst {kind} contact jerk / industrial\'s, seeds '
                           f'{",".join(map(str, seeds))} (m/s^3)', ' '.join(txt),
                           f'{law} <= industrial on every drive', not any(worse)))
        figs.append(Figure(f'drives (estimated): {law} mean {kind} rise_time / industrial\'s (per drive)',
                           ' '.join(f'{r:.2f}' for r in rat), None, None))
    ch = [by[(law, seed)].get('request_chatter') for seed in seeds]
    figs.append(Figure(f'drives (estimated): {law} request chatter in steady driving (Nm per period)',
                       ' '.join('-' if c is None else f'{c:.2f}' for c in ch), f'<= {CHATTER_LIMIT:g}',
                       all(c is not None and c <= CHATTER_LIMIT for c in ch)))
    return figs


def format_grid(rows: list[dict]) -> str:
    """The runs as a table (one line per controller x states x alpha x noise)."""
    f = fmt
    head = (f'{"controller":<14} {"states":<9} {"alpha":>5} {"noise":>5} {"rise s":>7} {"c.jerk":>7} '
            f'{"contact s":>9} {"trav s":>7} {"impact":>7} {"settle s":>8} {"max jerk":>8} {"ttc/lim":>7} '
            f'{"rise/lim":>8}')
    lines = [head, '-' * len(head)]
    for r in rows:
        lines.append(f'{r["controller"]:<14} {r["states"]:<9} {r["alpha_scale"]:>4}x {r["noise"]:>5.2f} '
                     f'{f(r["rise_time"]):>7} {f(r["contact_jerk"], 1):>7} {f(r["time_to_contact"]):>9} '
                     f'{f(r["traverse_time"]):>7} {f(r["impact_speed"], 2):>7} {f(r["settling_time"]):>8} '
                     f'{f(r["max_jerk"], 1):>8} {f(r.get("time_to_contact_over_limit"), 2):>7} '
                     f'{f(r.get("rise_time_over_limit"), 2):>8}')
    return '\n'.join(lines)


def plot_grid(rows: list[dict], path) -> None:
    """rise_time against contact_jerk of every law (nominal alpha, no noise), true and estimated."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for j, states in enumerate(('true', 'estimated')):
        for r in rows:
            if r['states'] != states or r['noise'] != 0.0 or r['rise_time'] is None:
                continue
            mk = {0.5: 'v', 1.0: 'o', 2.0: '^'}[r['alpha_scale']]
            ax[j].scatter(r['contact_jerk'], r['rise_time'], marker=mk,
                          color=f'C{list(CONTROLLERS).index(r["controller"])}',
                          label=r['controller'] if r['alpha_scale'] == 1.0 else None)
        ax[j].set_title(f'{states} states (markers: alpha x0.5 v, x1 o, x2 ^)')
        ax[j].set_xlabel('contact jerk [m/s$^3$]')
        ax[j].grid(alpha=0.3)
    ax[0].set_ylabel('rise time [s]')
    ax[1].legend(fontsize=8)
    fig.suptitle('Tip-in: rise time vs contact jerk (Paper I criteria), reference car')
    fig.tight_layout()
    from pathlib import Path
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _mpc_figures(v, law_params, rows: list[dict], say) -> dict:
    """The MPC laws on Paper III's model (thesis Fig. 5) and their compute per control step (timed in the
    grid's nominal tip-ins, ``rows``)."""
    out: dict = {'pwa': {}}       # the step times are in the runs' rows
    figs = []
    for name in MPC_LAWS:
        _, _, f = pwa_tip_in(v, name, (law_params or {}).get(name))
        out['pwa'][name] = f
        ta, tc = f['t_almost_contact'], f['t_accel']
        ok = (ta is not None and tc is not None and abs(ta - 0.17) <= 0.2 * 0.17 and abs(tc - 0.28) <= 0.2 * 0.28)
        figs.append(Figure(f'{name} on the Paper III model: almost-contact set / a >= 1.5 m/s^2 (s)',
                           f'{fmt(ta)} / {fmt(tc)}', '0.17 / 0.28 s within 20 % (approach B)' if name == 'mpc_b'
                           else None, ok if name == 'mpc_b' else None))
        for states in ('true', 'estimated'):
            st = _find(rows, name, states)['step_times']
            say(f'{name} ({states} states): update p99 {fmt(st["all"]["p99_ms"], 2)} ms, '
                f'on its MPC periods {fmt(st["mpc"]["p99_ms"], 2)} ms')
            p99 = st['mpc']['p99_ms']
            figs.append(Figure(f'{name} compute per control step, {states} states: p99 of all / of the MPC periods '
                               f'(max)', f'{fmt(st["all"]["p99_ms"], 2)} / {fmt(p99, 2)} '
                               f'({fmt(st["mpc"]["max_ms"], 2)}) ms', 'MPC periods p99 <= 5 ms',
                               p99 is not None and p99 <= 5.0))
    out['figures'] = figs
    return out


def _limit_figures(rows: list[dict], limits: LimitTable) -> list:
    """Distance to the limit per law (nominal alpha, no noise), true and estimated states."""
    figs = []
    for name in CONTROLLERS:
        parts = []
        for states in ('true', 'estimated'):
            r = _find(rows, name, states)
            tl, rl = r.get('time_to_contact_over_limit'), r.get('rise_time_over_limit')
            parts.append(f'{states} {fmt(tl, 2)} / {fmt(rl, 2)}')
        figs.append(Figure(f'{name}: time_to_contact / limit, rise_time / limit (at its contact jerk)',
                           ', '.join(parts), None, None))
    figs.append(Figure(f'optimal traverses solved for the limit ({len(limits.solved)})', limits.solve_time,
                       None, None, 's'))
    return figs


def _find(rows, name, states='true', scale=1.0, noise=0.0):
    for r in rows:
        if (r['controller'], r['states'], r['alpha_scale'], r['noise']) == (name, states, scale, noise):
            return r
    raise KeyError(name)


def bench_control(progress=None, out_dir='results/bench') -> dict:
    """Run the control benchmark; returns the JSON-ready result.

    ``out_dir``: folder of ``control.png`` (``powertrain_sim.bench`` passes
    its temporary result folder, renamed onto ``--out`` at the end).
    """
    import sys
    v = default_vehicle()
    law_params = load_law_params()
    say = progress or (lambda msg: print(f'bench control: {msg}', file=sys.stderr, flush=True))
    t_all = time.monotonic()
    traces: dict = {}
    rows = _run_grid(v, law_params, say, traces)
    wall = time.monotonic() - t_all
    limits = LimitTable(v, 1.5, say)
    add_limit_columns(rows, limits)
    print(format_grid(rows), flush=True)
    for png, draw in ((f'{out_dir}/control.png', lambda p: plot_grid(rows, p)),
                      (f'{out_dir}/limit.png', lambda p: plot_traverses(traces, limits, p, rows))):
        try:
            draw(png)
        except OSError as exc:   # a read-only working directory: the JSON still holds everything
            say(f'could not write {png} ({exc})')
    figs = []
    ind = _find(rows, 'industrial', 'estimated')
    ok_rows = [(_find(rows, n, 'estimated'), n) for n in ACTIVE]
    feasible = [(r['rise_time'], n) for r, n in ok_rows if r['rise_time'] is not None
                and r['contact_jerk'] is not None and ind['contact_jerk'] is not None
                and r['contact_jerk'] <= ind['contact_jerk']]
    best = min(feasible)[1] if feasible else min(
        ((r['rise_time'] or 9.0), n) for r, n in ok_rows)[1]
    b = _find(rows, best, 'estimated')
    ratio = (b['rise_time'] / ind['rise_time']) if b['rise_time'] and ind['rise_time'] else None
    figs += [
        Figure('industrial (estimated states): rise_time / contact_jerk',
               f"{ind['rise_time']:.3f} s / {ind['contact_jerk']:.1f} m/s^3", None, None),
        Figure(f'best active controller: {best} (estimated states): rise_time / contact_jerk',
               f"{b['rise_time']:.3f} s / {b['contact_jerk']:.1f} m/s^3" if b['rise_time'] else None,
               'contact_jerk <= industrial', bool(feasible)),
        Figure(f'{best} rise_time / industrial rise_time (estimated states)', ratio, '<= 0.70',
               ratio is not None and ratio <= 0.70 and bool(feasible)),
    ]
    for scale in (0.5, 2.0):
        r = _find(rows, best, 'estimated', scale)
        q = (r['contact_jerk'] / b['contact_jerk']) if r['contact_jerk'] and b['contact_jerk'] else None
        figs.append(Figure(f'{best} contact_jerk at alpha x{scale} / nominal (estimated states)', q,
                           '<= 1.3', q is not None and q <= 1.3))
    pid, pc = _find(rows, 'pid'), _find(rows, 'pid_comp')
    beats = (pc['rise_time'] is not None and pid['rise_time'] is not None and pc['rise_time'] < pid['rise_time']
             and pc['contact_jerk'] <= pid['contact_jerk'] * 1.05)
    figs.append(Figure('pid_comp vs pid (true states): rise_time', f"{pc['rise_time']:.3f} s vs "
                       f"{pid['rise_time']:.3f} s (jerk {pc['contact_jerk']:.1f} vs {pid['contact_jerk']:.1f})",
                       'pid_comp faster at no larger jerk (+5 %)', beats))
    lin = min(pid['traverse_time'] or 9, pc['traverse_time'] or 9)
    for n in ('switching', 'switching_mod'):
        r = _find(rows, n)
        figs.append(Figure(f'{n} traverse_time vs pid / pid_comp (true states)', r['traverse_time'],
                           f'< {lin:.3f} s', r['traverse_time'] is not None and r['traverse_time'] < lin, 's'))
    figs.append(Figure(f'control benchmark wall time ({len(rows)} runs)', wall, None, None, 's'))
    figs += _limit_figures(rows, limits)
    mpc = _mpc_figures(v, law_params, rows, say)
    figs += mpc.pop('figures')
    t_d = time.monotonic()
    drives = bench_drives(v, law_params, best, progress=say)
    print(format_drives(drives), flush=True)
    figs += _drive_figures(drives, best)
    figs.append(Figure(f'drive benchmark wall time ({len(drives)} drives of 30 s)', time.monotonic() - t_d,
                       None, None, 's'))
    return {'benchmark': 'control', 'machine': machine_info(), 'runs': rows, 'best_active': best,
            'drives': drives, 'mpc': mpc, 'figures': figs}
