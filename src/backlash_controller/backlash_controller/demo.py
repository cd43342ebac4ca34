"""Demo: the full closed loop through the ROS 2 graph (thesis Figs. 5.1, 5.2).

``python -m backlash_controller.demo --out results/demo`` (what ``make demo``
runs) starts plant, scenario (the driver's pedal), both pulse prefilters,
the size and state estimators and the arbiter as separate processes in
lockstep on an estimation drive of tip-ins and tip-outs, records in this
process, prints one row per manoeuvre with its control metrics (SPEC
section 5) and estimation figures, and writes

- ``OUT/summary.json`` -- the per-manoeuvre table, drive totals, settings;
- ``OUT/drive.png`` -- acceleration and a_ref, torque, alpha_hat, active
  law and mode over the whole drive;
- ``OUT/manoeuvre_<k>_<kind>.png`` -- a zoom on the first tip-in and tip-out
  the configured law ran (after alpha_hat was learnt) as thesis Fig. 5.2
  (acceleration, torque, theta_d true and estimated, mode);
- ``OUT/truth.csv``, ``OUT/ecs.csv`` and ``OUT/logs/`` (node logs).

``--realtime`` runs the same drive through ``sim_closed_loop_realtime.yaml``
(the plant paced by the wall clock, the in-vehicle nodes on their own
clock) and prints the same table plus the real-time figures (plant lag,
periods on the fallback, CPU per node, request and pulse-to-state latency,
messages lost; :mod:`.graph_bench`), also in ``summary.json``
(``realtime``). ``--composed`` runs the in-vehicle nodes in one process.

The controllers see only the estimators' outputs (pulse sensors and the
ECS), as in Fig. 5.1; the truth is recorded for the evaluation only.

``OUT`` is written whole or not at all: the graph's node logs, the CSV
files, the PNGs and ``summary.json`` go into a temporary folder beside it,
renamed onto ``OUT`` at the end; an interrupted run (Ctrl-C, SIGTERM) leaves
a previous ``OUT`` untouched, a finished one replaces it as a whole (a
second ``make demo`` needs no ``--force``). A non-empty folder no backlash
command wrote is refused unless ``--force``. When the graph fails, ``OUT``
is left as it was and the node logs go to ``OUT.failed-logs/``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import bounded_float, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import ResultDir, add_out_options, check_target

single_threaded_blas()
os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')

import numpy as np  # noqa: E402

from powertrain_sim.scenarios import make_profile  # noqa: E402

from backlash_estimator.est_metrics import contact_switches  # noqa: E402

from .laws import CONTROLLERS  # noqa: E402
from .report import fmt  # noqa: E402

__all__ = ['main', 'manoeuvre_table']

#: option ranges (argparse types; ``.text`` is the range for the help)
SECONDS = bounded_float('--seconds', 5, 3600, 's')      # a drive needs a few manoeuvres; <= 1 h
ALPHA = bounded_float('--alpha', 0, 0.5, 'rad', lo_open=True)   # 17 x the reference car's 0.029
INITIAL_ALPHA = bounded_float('--initial-alpha', 0, 0.5, 'rad', lo_open=True)
TIMEOUT = bounded_float('--timeout', 0, 86400, 's', lo_open=True)

COLUMNS = ('k', 'kind', 't0', 'a_ref', 'rise_time', 'time_to_contact', 'traverse_time', 'impact_speed',
           'contact_jerk', 'alpha_hat', 'alpha_error', 'contact_time_error', 'controller')


#: what the demo's recorder subscribes (:func:`_recorder`)
DEMO_TOPICS = ('sim/truth', 'powertrain/torque_request', 'powertrain/engine/torque', 'control/status',
               'estimation/backlash/size', 'estimation/powertrain/state')


def _recorder():
    """The Step 1 recorder plus control/status and the estimators' topics."""
    from backlash_msgs.msg import BacklashSize, ControllerStatus, PowertrainStates

    from backlash_common.ros import SENSOR_QOS, time_to_ns
    from powertrain_sim.nodes.recorder import Recorder

    class ClosedLoopRecorder(Recorder):
        TIMED = Recorder.TIMED + ('status', 'size', 'state')

        def __init__(self):
            super().__init__('demo_recorder')
            self.status, self.size, self.state = [], [], []
            self.create_subscription(ControllerStatus, 'control/status', self._on_status, SENSOR_QOS)
            self.create_subscription(BacklashSize, 'estimation/backlash/size', self._on_size, SENSOR_QOS)
            self.create_subscription(PowertrainStates, 'estimation/powertrain/state', self._on_state,
                                     SENSOR_QOS)

        def _on_status(self, m):
            self.status.append((time_to_ns(m.header.stamp), m.controller, m.mode, m.a_ref,
                                m.torque_request, m.fallback, m.decision))

        def _on_size(self, m):
            self.size.append((time_to_ns(m.header.stamp), m.alpha_hat, m.alpha_hat_filtered))

        def _on_state(self, m):
            x = m.x
            for j, t in enumerate(m.stamps_ns):
                self.state.append((int(t), m.theta_d[j], x[7 * j + 6], m.mode[j], m.alpha[j]))

        def count(self):
            return self.truth_msgs + len(self.requests) + len(self.status) + len(self.state)

    return ClosedLoopRecorder()


def drive_overrides(args) -> dict:
    """The graph overrides of a demo drive (``args``: seconds, seed, alpha, initial_alpha, controller)."""
    return {'plant': {'duration': args.seconds, 'true_alpha': args.alpha},
            'scenario': {'seconds': args.seconds, 'seed': args.seed},
            'size_estimator': {'initial_alpha': args.initial_alpha},
            'arbiter': {'controller': args.controller}}


def run_graph(overrides: dict, timeout: float, log_dir: Path, echo: bool, config: str = 'sim_closed_loop.yaml'):
    """Run ``config`` (default sim_closed_loop.yaml) until the plant finishes; returns (recorder, exit code)."""
    from powertrain_sim.demo import record_graph
    return record_graph(config, with_recorder(config, overrides), timeout, log_dir, echo=echo,
                        recorder_factory=_recorder, progress_every=0.0 if echo else 5.0)


def with_recorder(config: str, overrides: dict) -> dict:
    """The overrides of ``config`` for a run with the demo's recorder (a copy).

    The recorder is one more subscriber of :data:`DEMO_TOPICS`: the start gates that count their
    subscribers (``wait_subscribers``, the plant's ``wait_topics`` counts) count it too, else it could
    stand in for a node DDS has not matched yet; and the plant starts once it is subscribed to
    ``control/status`` and ``sim/truth`` (else it misses the first seconds).
    """
    from powertrain_sim.graph import load_graph
    from powertrain_sim.graph_record import count_extra_subscriber
    ov = {k: dict(v) for k, v in overrides.items()}
    spec = load_graph(config, ov)
    count_extra_subscriber(spec, DEMO_TOPICS)
    for node in spec.nodes:
        if 'wait_subscribers' in node.parameters:
            ov.setdefault(node.name, {})['wait_subscribers'] = node.parameters['wait_subscribers']
    plant = next(n for n in spec.nodes if n.executable == 'plant')
    base = list(plant.parameters.get('wait_topics', []))
    ov.setdefault(plant.name, {})['wait_topics'] = base + [
        t for t in ('control/status', 'sim/truth') if not any(str(e).partition(':')[0] == t for e in base)]
    return ov


def manoeuvre_table(truth: dict, profile, status: list, size: list, state: list, i_gear: float) -> list[dict]:
    """One row per manoeuvre: control metrics, alpha_hat at its end, contact-time error."""
    from backlash_msgs.msg import PowertrainStates
    from .closed_loop import drive_metrics
    size_t = np.array([s[0] for s in size]) if size else np.zeros(0)
    size_a = np.array([s[2] for s in size]) if size else np.zeros(0)
    sw = (contact_switches([s[0] for s in state], np.asarray([s[3] for s in state]) == PowertrainStates.MODE_CONTACT)
          if state else np.zeros(0))
    alpha = float(truth['alpha'][0])
    st = {'t': np.array([s[0] for s in status]), 'controller': [s[1] for s in status]}
    rows = []
    for m in drive_metrics(truth, profile, i_gear, st):
        row = {c: m.get(c) for c in COLUMNS if c in m}
        row['a_before'] = m['a_before']
        a_hat = size_a[size_t <= m['t_end']][-1] if np.any(size_t <= m['t_end']) else None
        row['alpha_hat'] = None if a_hat is None else float(a_hat)
        row['alpha_error'] = None if a_hat is None else abs(float(a_hat) - alpha) / alpha
        tc = m.get('t_contact')
        if tc is not None and len(sw):
            after = sw[sw >= m['t_enter']] if m.get('t_enter') is not None else sw
            row['contact_time_error'] = float(abs(after[0] - tc)) if len(after) else None
        else:
            row['contact_time_error'] = None
        rows.append(row)
    return rows


def format_table(rows: list[dict]) -> str:
    head = (f'{"#":>2} {"kind":<8} {"t0 s":>6} {"a_ref":>6} {"rise s":>7} {"contact s":>9} {"trav s":>7} '
            f'{"impact":>7} {"c.jerk":>7} {"alpha^":>8} {"a.err":>6} {"ct.err ms":>9}  law')
    lines = [head, '-' * len(head)]
    for r in rows:
        cte = None if r['contact_time_error'] is None else 1e3 * r['contact_time_error']
        lines.append(f'{r["k"]:>2} {r["kind"]:<8} {r["t0"]:>6.2f} {r["a_ref"]:>6.2f} {fmt(r["rise_time"]):>7} '
                     f'{fmt(r["time_to_contact"]):>9} {fmt(r["traverse_time"]):>7} '
                     f'{fmt(r["impact_speed"], 2):>7} {fmt(r["contact_jerk"], 1):>7} '
                     f'{fmt(r["alpha_hat"], 4):>8} {fmt(r["alpha_error"] and 100 * r["alpha_error"], 1):>5}% '
                     f'{fmt(cte, 1):>9}  {r["controller"]}')
    return '\n'.join(lines)


def format_realtime(rt: dict) -> str:
    """The real-time figures of a run, as lines."""
    cores = ', '.join(f'{n} {c:.3f}' for n, c in rt['cpu_cores'].items())
    return '\n'.join([
        '\nReal time (figures of issue 9, measured from the nodes\' timing logs and the OS):',
        f'  plant behind the wall clock: max {fmt(rt["plant_lag_max_ms"], 2)} ms (p99 '
        f'{fmt(rt["plant_lag_p99_ms"], 2)} ms)',
        f'  control periods on the fallback once {"alpha_hat was learnt"}: {rt["stale_fallback_periods"]} '
        f'(takeover at {fmt(rt["takeover_s"], 2)} s)',
        f'  CPU, in-vehicle nodes together: {rt["cpu_cores_vehicle"]:.3f} cores; per process: {cores}',
        f'  ECS sample -> torque request: p50 {fmt(rt["request_latency_p50_ms"], 2)} ms, p99 '
        f'{fmt(rt["request_latency_p99_ms"], 2)} ms, max {fmt(rt["request_latency_max_ms"], 2)} ms; '
        f'{rt["late_requests"]} late',
        f'  pulse batch -> state estimate: p50 {fmt(rt.get("pulse_to_state_latency_p50_ms"), 2)} ms, p99 '
        f'{fmt(rt.get("pulse_to_state_latency_p99_ms"), 2)} ms',
        f'  messages lost: {rt["lost_messages"]}'])


def _plots(out: Path, truth, rec, rows, law: str) -> list[Path]:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    paths = []
    st = rec.status
    st_t = np.array([s[0] for s in st])
    u = np.array([s[4] for s in st])
    a_ref = np.array([s[3] for s in st])
    gap = np.array([1.0 if s[2] == 'backlash' else 0.0 for s in st])
    fb = np.array([1.0 if s[5] else 0.0 for s in st])
    size_t = np.array([s[0] for s in rec.size])
    fig, ax = plt.subplots(4, 1, figsize=(11, 9), sharex=True)
    ax[0].plot(truth['t'], truth['accel'], lw=0.8, label='chassis acceleration')
    ax[0].step(st_t, a_ref, where='post', lw=0.8, label='a_ref (pedal map)')
    ax[0].set_ylabel('a [m/s$^2$]')
    ax[0].legend(loc='upper right', fontsize=8)
    ax[1].step(st_t, u, where='post', lw=0.8, label='request u (arbiter)')
    ax[1].plot(truth['t'], truth['t_m'], lw=0.8, label='delivered T_m')
    ax[1].set_ylabel('torque [Nm]')
    ax[1].legend(loc='upper right', fontsize=8)
    # truth wide and light underneath, so that it stays visible under the estimates
    ax[2].axhline(float(truth['alpha'][0]), color='0.6', lw=4, alpha=0.5, zorder=1, label='true alpha')
    if len(size_t):
        ax[2].plot(size_t, [s[1] for s in rec.size], lw=0.6, zorder=3, label='alpha_hat')
        ax[2].plot(size_t, [s[2] for s in rec.size], lw=1.0, zorder=3, label='alpha_hat filtered')
    ax[2].set_ylabel('alpha (half gap, load side) [rad]')
    ax[2].legend(loc='lower right', fontsize=8)
    ax[3].step(st_t, gap, where='post', lw=0.8, label='backlash mode')
    ax[3].step(st_t, 0.5 * fb, where='post', lw=0.8, label='fallback (industrial)')
    ax[3].set_ylabel('mode [0/1]')
    ax[3].set_xlabel('time [s]')
    ax[3].legend(loc='upper right', fontsize=8)
    t_all = truth['t']
    fig.suptitle(f'Closed loop through the ROS 2 graph, the whole drive {t_all[0]:.1f}-{t_all[-1]:.1f} s: '
                 f'{law} on estimated states only (thesis Fig. 5.1)')
    fig.tight_layout()
    p = out / 'drive.png'
    fig.savefig(p, dpi=100)
    plt.close(fig)
    paths.append(p)
    state_t = np.array([s[0] for s in rec.state])
    state_td = np.array([s[1] for s in rec.state])
    for kind in ('tip_in', 'tip_out'):
        # the first manoeuvre of the kind the configured law ran alone (else the first of the kind)
        r = next((r for r in rows if r['kind'] == kind and r['controller'] == law), None) or next(
            (r for r in rows if r['kind'] == kind), None)
        if r is None:
            continue
        lo, hi = r['t0'] - 0.2, r['t0'] + 0.9
        sel = (truth['t'] >= lo) & (truth['t'] <= hi)
        ss = (st_t >= lo) & (st_t <= hi)
        es = (state_t >= lo) & (state_t <= hi)
        fig, ax = plt.subplots(4, 1, figsize=(8, 8.5), sharex=True,
                               gridspec_kw={'height_ratios': [1, 1, 1.2, 0.7]})
        t = truth['t'][sel] - r['t0']
        ax[0].plot(t, truth['accel'][sel], label='chassis acceleration')
        ax[0].step(st_t[ss] - r['t0'], a_ref[ss], where='post', ls='--', label='a_ref')
        ax[0].set_ylabel('a [m/s$^2$]')
        ax[0].legend(fontsize=8)
        ax[1].step(st_t[ss] - r['t0'], u[ss], where='post', label='request u')
        ax[1].plot(t, truth['t_m'][sel], '--', label='delivered T_m')
        ax[1].set_ylabel('torque [Nm]')
        ax[1].legend(fontsize=8)
        # truth wide and light underneath, the estimate thin on top
        ax[2].plot(t, truth['theta_d'][sel], color='0.6', lw=4, alpha=0.6, label='theta_d true')
        ax[2].plot(state_t[es] - r['t0'], state_td[es], 'k-', lw=0.9, label='theta_d estimated')
        ax[2].plot(t, truth['theta_b'][sel], color='tab:green', lw=1, label='theta_b true')
        a = float(truth['alpha'][0])
        for y in (-a, a):
            ax[2].axhline(y, color='grey', lw=0.5)
        ax[2].set_ylabel('angle [rad]')
        ax[2].legend(fontsize=8)
        err = state_td[es] - np.interp(state_t[es], truth['t'], truth['theta_d'])
        ax[3].plot(state_t[es] - r['t0'], 1e3 * err, 'k-', lw=0.8)
        ax[3].axhline(0.0, color='grey', lw=0.5)
        ax[3].set_ylabel('theta_d error [mrad]')
        ax[3].set_xlabel(f'time after the {kind.replace("_", "-")} [s] (t0 = {r["t0"]:.2f} s)')
        fig.suptitle(f'{kind.replace("_", "-")} #{r["k"]} with {r["controller"]}, {lo:.2f}-{hi:.2f} s: rise '
                     f'{fmt(r["rise_time"])} s, contact jerk {fmt(r["contact_jerk"], 1)} m/s$^3$ '
                     '(cf. thesis Fig. 5.2)', fontsize=10)
        fig.tight_layout()
        p = out / f'manoeuvre_{r["k"]}_{kind}.png'
        fig.savefig(p, dpi=100)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog='python -m backlash_controller.demo', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_out_options(p, 'results/demo')
    p.add_argument('--controller', default='lq', choices=sorted(CONTROLLERS))
    p.add_argument('--seconds', type=SECONDS, default=30.0, help=f'simulated time ({SECONDS.text})')
    p.add_argument('--seed', type=seed_int(), default=0,
                   help='seed of the drive (an integer within [0, 2^32-1])')
    p.add_argument('--alpha', type=ALPHA, default=0.029, help=f'true half gap of the plant ({ALPHA.text})')
    p.add_argument('--initial-alpha', type=INITIAL_ALPHA, default=0.0145,
                   help=f"the size estimator's initial guess ({INITIAL_ALPHA.text})")
    p.add_argument('--timeout', type=TIMEOUT, default=600.0, help=f'wall-time limit ({TIMEOUT.text})')
    p.add_argument('--echo', action='store_true', help='echo the node logs')
    p.add_argument('--realtime', action='store_true',
                   help='run the graph in real time (sim_closed_loop_realtime.yaml) and measure it')
    p.add_argument('--composed', action='store_true',
                   help='with --realtime: the in-vehicle nodes in one process')
    args = p.parse_args(argv)
    out: Path = check_target(args.out, args.force)   # before the graph is started
    from powertrain_sim.demo import GraphFailed
    try:
        with ResultDir(out, command='demo', force=args.force) as tmp:
            pngs = _run(args, tmp, out)
    except GraphFailed as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return exc.code
    print(f'\nwrote {out / "summary.json"}, ' + ', '.join(str(out / p.name) for p in pngs))
    return 0


def _run(args, tmp: Path, out: Path) -> list[Path]:
    """The graph run, the table and every file, into the temporary folder ``tmp``; the PNGs."""
    from powertrain_sim.demo import GraphFailed, failed_logs
    overrides = drive_overrides(args)
    procs = ('the in-vehicle nodes in one process' if args.composed and args.realtime
             else 'arbiter as 7 processes')
    print(f'demo: closed loop ({args.controller} on estimated states) through the ROS 2 graph: plant, '
          f'scenario, 2 prefilters, size and state estimators, {procs}, {args.seconds:.0f} s estimation '
          f'drive {"in real time" if args.realtime else "in lockstep"} ...', flush=True)
    wall = time.monotonic()
    rt = None
    if args.realtime:
        from .graph_bench import measure_realtime
        rt, rec, _, code = measure_realtime(overrides, args.seconds, log_dir=tmp / 'logs',
                                            recorder_factory=_recorder, echo=args.echo,
                                            composed=args.composed, law=args.controller)
    else:
        rec, code = run_graph(overrides, args.timeout, tmp / 'logs', echo=args.echo)
    wall = time.monotonic() - wall
    truth = rec.truth_arrays()
    n = len(truth['t'])
    if code != 0 or n == 0 or not rec.status:
        raise GraphFailed(f'the graph failed (exit code {code}, {n} truth samples, {len(rec.status)} status '
                          f'messages); ' + failed_logs(tmp / 'logs', out))
    rec.out_dir = str(tmp)
    rec.save()
    from backlash_common.vehicle import default_vehicle
    v = default_vehicle()
    profile = make_profile('estimation_drive', args.seconds, seed=args.seed)
    rows = manoeuvre_table(truth, profile, rec.status, rec.size, rec.state, v.i)
    pngs = _plots(tmp, truth, rec, rows, args.controller)
    fallback_periods = sum(1 for s in rec.status if s[5])
    u = np.array([s[4] for s in rec.status])
    from .closed_loop import drive_summary
    totals = drive_summary(rows, {'t': np.array([s[0] for s in rec.status]), 'u': u}, profile,
                           law=args.controller)
    summary = {
        'controller': args.controller, 'inputs': 'estimated', 'seconds': args.seconds, 'seed': args.seed,
        'alpha_true': args.alpha, 'alpha_initial_guess': args.initial_alpha,
        'alpha_hat_final': rec.size[-1][2] if rec.size else None,
        'manoeuvres': rows, 'totals': totals, 'control_periods': len(rec.status), 'fallback_periods': fallback_periods,
        'torque_request_range': [float(u.min()), float(u.max())],
        'torque_limits': [v.u_min, v.T_m_max], 'truth_samples': n, 'wall_time_s': wall,
        'decisions': [(s[0], s[6]) for s in rec.status if s[6]][:200],
        'mode': 'realtime' if args.realtime else 'lockstep', 'realtime': rt,
    }
    (tmp / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    print('\nPer manoeuvre (control: SPEC section 5 from the truth; estimation: alpha_hat at the end of '
          'the manoeuvre, contact-time error of the state estimator):')
    print(format_table(rows))
    ti, to = totals['tip_in'], totals['tip_out']
    print(f'\n  {args.controller} ran {ti["manoeuvres"]} tip-ins and {to["manoeuvres"]} tip-outs alone: worst contact '
          f'jerk {fmt(ti["contact_jerk_max"], 1)} / {fmt(to["contact_jerk_max"], 1)} m/s^3, mean rise time '
          f'{fmt(ti["rise_time_mean"])} / {fmt(to["rise_time_mean"])} s; request chatter in steady driving '
          f'{fmt(totals.get("request_chatter"), 2)} Nm per period')
    print(f'  {len(rec.status)} control periods, {fallback_periods} on the fallback; torque request '
          f'within [{u.min():.1f}, {u.max():.1f}] Nm (limits [{v.u_min:.0f}, {v.T_m_max:.0f}]); '
          f'{wall:.1f} s wall for {args.seconds:.0f} s simulated')
    if rt is not None:
        print(format_realtime(rt))
    return pngs


if __name__ == '__main__':
    sys.exit(run_main(main))
