"""The figures of a HIL run (:mod:`.hil`), ROS-free: the request latency on the bus, the real-time
figures of Step 4 and the agreement with the lockstep demo, with their console lines.

:class:`BusMonitor` listens on the bus (a ``can.Listener``) and times each ``TORQUE_REQUEST``
frame from the ``ECS_TORQUE`` frame it answers; :func:`realtime_figures` gathers the run's
figures (keys as ``results/bench/graph.json``); :func:`agreement` judges HIL against the range
of the lockstep reference runs, widened by :data:`TOLERANCES`.
"""
from __future__ import annotations

from typing import Optional

import numpy as np

__all__ = ['BusMonitor', 'KINDS', 'LAW_NOT_RUN_TOLERANCE', 'TOLERANCES', 'VEHICLE_NODES', 'agreement',
           'format_agreement', 'format_realtime', 'realtime_figures']

#: the nodes that run in the car (their CPU is the budget)
VEHICLE_NODES = ('can_bridge', 'engine_prefilter', 'wheel_prefilter', 'size_estimator', 'state_estimator',
                 'arbiter', 'vehicle')          # 'vehicle': the one process of --composed
#: ECS_TORQUE and TORQUE_REQUEST frame ids (config/can/backlash.dbc)
ECS_ID, REQUEST_ID = 0x110, 0x120

#: HIL vs the lockstep demo: metric -> (kind, tolerance) beyond the range the reference runs span; 'abs'
#: in the metric's unit, 'rel' a fraction of the range's nearer edge. The control metrics are judged on
#: their median per manoeuvre kind (tip-in, tip-out) over the manoeuvres the configured law ran alone in
#: HIL and in every reference run (:func:`agreement`); alpha_hat on its final value.
#: Measured (2026-12-23, 30 s demo drive, lq; BENCHMARKS.md "HIL agreement"): four lockstep reference
#: runs, each judged against the other three, lie at most 0.013 s (rise time), 0.032 s (time to
#: contact), 0.10 m/s (impact speed), 0.154 (contact jerk, relative) and 0.003 (alpha_hat, relative)
#: outside; the demo's loop with the request acting one ECS period earlier (``make demo``'s plant, a
#: real change of the actuation timing) lies 0.13-0.14 s, 0.015 s, 0.42 m/s, 0.34-0.36 and 0.01
#: outside. Each tolerance sits above the first (the lockstep demo agrees with itself) and, where the
#: metric sees a one-period change at all, below the second (that change is caught).
TOLERANCES = {
    'alpha_hat_final': ('rel', 0.05),
    'rise_time': ('abs', 0.05),             # s
    'time_to_contact': ('abs', 0.05),       # s (blind to the one-period change: 0.015 s)
    'impact_speed': ('abs', 0.2),           # m/s, wheel speed relative to the engine's at contact
    'contact_jerk': ('rel', 0.25),
}
#: manoeuvres the reference runs ran the law alone in and HIL did not (it took over later, or fell
#: back), at most: the takeover may come one manoeuvre later in real time (the lockstep references
#: of 2026-12-23 ran it in the same 11 manoeuvres, 3-13, all four)
LAW_NOT_RUN_TOLERANCE = 1
#: manoeuvre kinds the control metrics are judged per (their signs and scales differ)
KINDS = ('tip_in', 'tip_out')


class BusMonitor:
    """A listener on the bus: ECS_TORQUE -> TORQUE_REQUEST latency from the frames' bus stamps.

    The bridge sends the request answering ECS sample k with the sample's
    AliveCounter (the arbiter's ``TorqueRequest.counter`` is the bridge's ECS
    counter, which continues the frames' AliveCounter): the request is
    matched to the latest ECS frame with that counter, within 16 periods.
    """

    def __init__(self, period: float = 0.01):
        self.window = 16 * period
        self.ecs: dict = {}            # AliveCounter -> bus stamp (s) of the latest ECS frame with it
        self.latency_ms: list = []
        self.frames = 0
        self.by_id: dict = {}          # arbitration id -> frames
        self.counts = {'ecs_frames': 0, 'request_frames': 0, 'requests_unmatched': 0}

    def __call__(self, msg) -> None:
        """``can.Listener`` interface (a plain callable is accepted by ``can.Notifier``)."""
        self.on_message_received(msg)

    def on_message_received(self, msg) -> None:
        """One frame (on the Notifier's thread)."""
        self.frames += 1
        ident = msg.arbitration_id
        self.by_id[ident] = self.by_id.get(ident, 0) + 1
        if ident not in (ECS_ID, REQUEST_ID) or len(msg.data) < 7:
            return
        counter = msg.data[6] & 0x0F        # AliveCounter, bits 48-51
        if ident == ECS_ID:
            self.counts['ecs_frames'] += 1
            self.ecs[counter] = msg.timestamp
            return
        self.counts['request_frames'] += 1
        t0 = self.ecs.get(counter)
        if t0 is None or not 0.0 <= msg.timestamp - t0 < self.window:
            self.counts['requests_unmatched'] += 1
            return
        self.latency_ms.append((msg.timestamp - t0) * 1e3)

    def figures(self) -> dict:
        """``request_latency_p50_ms``, ``_p99_ms``, ``_max_ms`` (None before any) and the counts."""
        lat = np.asarray(self.latency_ms)
        out = dict(self.counts)
        out['requests_matched'] = int(len(lat))
        for key, q in (('p50', 50), ('p99', 99)):
            out[f'request_latency_{key}_ms'] = float(np.percentile(lat, q)) if len(lat) else None
        out['request_latency_max_ms'] = float(lat.max()) if len(lat) else None
        return out


def _excess(h: float, lo: float, hi: float, kind: str) -> float:
    """How far ``h`` lies outside ``[lo, hi]``: in the metric's unit ('abs') or as a fraction of the
    nearer edge's magnitude ('rel'); 0 inside."""
    below, above = max(lo - h, 0.0), max(h - hi, 0.0)
    if kind == 'rel':
        below = below / abs(lo) if below and lo else below
        above = above / abs(hi) if above and hi else above
    return float(max(below, above))


def _values(rows: list, metric: str, kind: str, ks: list) -> list:
    by_k = {r['k']: r for r in rows}
    out = [by_k[k].get(metric) for k in ks if by_k[k].get('kind') == kind]
    return [v for v in out if v is not None]


def agreement(hil_rows: list, ref_runs: list, hil_alpha: Optional[float], ref_alphas: list,
              law: str) -> dict:
    """Per metric of :data:`TOLERANCES`: how far HIL lies outside the lockstep runs' own range.

    The closed loop bifurcates at single manoeuvres, in lockstep as in HIL: over the five
    references of 2026-12-21 one tip-out's rise time spanned 0.147-0.332 s and its impact speed
    0.40-1.01 m/s; a tip-in whose first push after contact peaks 2 % under 0.9 a_ref rises 0.3 s
    later (the rise time's threshold). One manoeuvre's value is therefore no verdict on the loop:
    each control metric is judged on its **median per manoeuvre kind** over the manoeuvres compared
    (those the configured ``law`` ran alone in HIL and in every reference run, same index k),
    against ``[min, max]`` of the reference runs' medians, widened by the tolerance. A loop that is
    systematically slower, harder or later (the request one period late doubles the impact speed)
    moves the median; one bifurcated manoeuvre is listed in ``manoeuvres_outside`` (the manoeuvres
    outside the per-manoeuvre range by more than the tolerance), not judged.

    Parameters
    ----------
    hil_rows : list of dict
        The HIL run's manoeuvre rows (``demo.manoeuvre_table``).
    ref_runs : list of list of dict
        The rows of each reference run (one list per run).
    hil_alpha : float or None
        HIL's final alpha_hat (rad).
    ref_alphas : list of float or None
        Each reference run's final alpha_hat (rad).
    law : str
        The configured law.

    Returns
    -------
    dict
        ``manoeuvres_compared``, ``reference_runs``, ``statistic``; per metric ``{kind, tolerance,
        max_excess, reference_spread, ok, compared, per_kind}`` (``max_excess``: beyond the band,
        the figure judged, the worse kind; ``reference_spread``: the widest band of the reference
        medians, in the metric's unit; ``per_kind``: ``{hil, reference_min, reference_max,
        excess, manoeuvres}`` per kind), ``manoeuvres_outside``, ``law_not_run`` (the manoeuvres every
        reference ran the law in and HIL did not, judged against :data:`LAW_NOT_RUN_TOLERANCE`) and
        ``ok`` over all.
    """
    refs = [{r['k']: r for r in rows if r.get('controller') == law} for rows in ref_runs]
    rows = [r for r in hil_rows if r.get('controller') == law and refs and all(r['k'] in ref for ref in refs)]
    ks = [r['k'] for r in rows]
    out = {'manoeuvres_compared': ks, 'reference_runs': len(refs),
           'statistic': 'median per manoeuvre kind (alpha_hat: final value)'}
    outside = []
    for metric, (kind, tol) in TOLERANCES.items():
        entry = {'kind': kind, 'tolerance': tol, 'max_excess': None, 'reference_spread': None, 'ok': None,
                 'compared': 0}
        out[metric] = entry
        if metric == 'alpha_hat_final':
            alphas = [a for a in ref_alphas if a is not None]
            if hil_alpha is not None and alphas:
                entry.update(max_excess=_excess(hil_alpha, min(alphas), max(alphas), kind),
                             reference_spread=float(max(alphas) - min(alphas)), compared=1)
                entry['ok'] = entry['max_excess'] <= tol
            continue
        per_kind = {}
        for mk in KINDS:
            h = _values(rows, metric, mk, ks)
            medians = [_values(list(ref.values()), metric, mk, ks) for ref in refs]
            if not h or not all(medians):
                continue
            meds = [float(np.median(m)) for m in medians]
            hm = float(np.median(h))
            per_kind[mk] = {'hil': hm, 'reference_min': min(meds), 'reference_max': max(meds),
                            'excess': _excess(hm, min(meds), max(meds), kind), 'manoeuvres': len(h)}
        for r in rows:
            v = r.get(metric)
            vals = [ref[r['k']].get(metric) for ref in refs]
            if v is None or any(x is None for x in vals):
                continue
            e = _excess(v, min(vals), max(vals), kind)
            if e > tol:
                outside.append({'k': r['k'], 't0': r.get('t0'), 'kind': r.get('kind'), 'metric': metric,
                                'hil': v, 'reference_range': [min(vals), max(vals)], 'excess': e})
        if per_kind:
            worst = max(p['excess'] for p in per_kind.values())
            entry.update(max_excess=worst, ok=worst <= tol, compared=len(per_kind), per_kind=per_kind,
                         reference_spread=max(p['reference_max'] - p['reference_min'] for p in per_kind.values()))
    out['manoeuvres_outside'] = outside
    # the law must have run where every reference ran it: a loop too slow to let it take over (or one
    # that fell back) compares no control metric at all, and that is a disagreement, not a pass
    common = set.intersection(*(set(ref) for ref in refs)) if refs else set()
    hil_law = {r['k'] for r in hil_rows if r.get('controller') == law}
    not_run = sorted(common - hil_law)
    out['law_not_run'] = {'manoeuvres': not_run, 'tolerance': LAW_NOT_RUN_TOLERANCE,
                          'ok': len(not_run) <= LAW_NOT_RUN_TOLERANCE}
    out['ok'] = all(v['ok'] is not False for k, v in out.items() if isinstance(v, dict))
    return out


def realtime_figures(run: dict, stats: dict, seconds: float, law: str, warmup: float = 5.0) -> dict:
    """The Step 4 figures of a HIL run (keys as ``results/bench/graph.json``)."""
    from .rt_figures import fallback_after_takeover
    obs, meter = run['obs'], run['meter']
    f = {'plant_lag_max_ms': stats.get('lag_ms_max'), 'plant_lag_p99_ms': stats.get('lag_ms_p99')}
    periods, takeover, reasons = fallback_after_takeover(obs.status_rows(), law)
    f.update({'stale_fallback_periods': periods, 'takeover_s': takeover,
              'fallback_decisions_after_takeover': reasons[:50], 'control_periods': len(obs.status)})
    window = f'simulated {warmup:g}-{seconds - 0.5:g} s'
    try:
        cores, wall = meter.cores(warmup, seconds - 0.5)
    except ValueError:
        # the graph's view of the drive never got past the warm-up (a machine too slow for real time:
        # seen in CI, 2026-12-23): the whole run, warm-up included, said so
        try:
            cores, wall = meter.cores(-float('inf'), float('inf'))
            window = 'the whole run (the graph never got past the warm-up)'
        except ValueError:
            cores, wall, window = {}, 0.0, None
    f['cpu_cores'] = cores
    f['cpu_window'] = window
    # (one process, --bus virtual: the vehicle side and the nodes are not told apart)
    f['cpu_cores_vehicle'] = None if 'hil_process' in cores else sum(
        c for n, c in cores.items() if n in VEHICLE_NODES)
    f['cpu_window_wall_s'] = wall
    f.update(run['monitor'].figures())
    losses = obs.losses()
    f['lost_by_topic'] = losses
    f['lost_messages'] = int(sum(losses.values()))
    bridge = obs.diag.get('can_bridge', {})
    f['bridge'] = {k: v for k, v in bridge.items()}
    # every node's last /diagnostics (level, message, values): what a user reads first when a figure is off
    f['diagnostics'] = {n: {'level': obs.diag_level.get(n), 'message': obs.diag_message.get(n),
                            'values': obs.diag.get(n)} for n in sorted(obs.diag) if n != 'can_bridge'}
    f['plant_frames'] = {k: v for k, v in stats.items() if k.startswith(('sent_', 'frames_', 'requests_'))}
    # ECS periods the vehicle side ran on the driver's own demand (no request within its timeout)
    f['ecs_fallback_periods'] = stats.get('fallback_periods')
    f['ecs_periods'] = stats.get('ecs_periods')
    return f


def format_realtime(f: dict) -> str:
    """The real-time figures as lines."""
    from .report import fmt
    cores = ', '.join(f'{n} {c:.3f}' for n, c in sorted(f['cpu_cores'].items()))
    return '\n'.join([
        '\nReal time on the bus:',
        f'  vehicle side behind the wall clock: max {fmt(f["plant_lag_max_ms"], 2)} ms '
        f'(p99 {fmt(f["plant_lag_p99_ms"], 2)} ms)',
        f'  control periods on the fallback once the law took over: {f["stale_fallback_periods"]} '
        f'(takeover at {fmt(f["takeover_s"], 2)} s)',
        f'  CPU, in-vehicle nodes together: {fmt(f["cpu_cores_vehicle"], 3)} cores; per process: {cores}',
        f'  ECS_TORQUE -> TORQUE_REQUEST on the bus: p50 {fmt(f["request_latency_p50_ms"], 2)} ms, p99 '
        f'{fmt(f["request_latency_p99_ms"], 2)} ms, max {fmt(f["request_latency_max_ms"], 2)} ms '
        f'({f["requests_matched"]} matched, {f["requests_unmatched"]} unmatched)',
        f'  ECS periods on the driver\'s own demand (no request within the ECS timeout): '
        f'{f.get("ecs_fallback_periods")} of {f.get("ecs_periods")}',
        f'  messages lost: {f["lost_messages"]}'])


def format_agreement(a: dict) -> str:
    """The comparison with the lockstep demo as lines."""
    from .report import fmt
    lines = [f'\nAgreement with the lockstep demo ({a["reference_runs"]} reference runs; manoeuvres '
             f'{a["manoeuvres_compared"]}; control metrics: their median per manoeuvre kind): how far HIL '
             'lies outside the range of the reference runs']
    for metric, (kind, tol) in TOLERANCES.items():
        v = a[metric]
        unit = ' (relative)' if kind == 'rel' else ''
        state = 'n/a' if v['ok'] is None else ('ok' if v['ok'] else 'OUTSIDE')
        lines.append(f'  {metric:<16} beyond the range {fmt(v["max_excess"], 4)}{unit}, tolerance {tol:g}: '
                     f'{state}   (widest range of the reference runs: {fmt(v["reference_spread"], 4)})')
    nr = a.get('law_not_run')
    if nr is not None:
        lines.append(f'  law not run where every reference ran it: {len(nr["manoeuvres"])} manoeuvres '
                     f'{nr["manoeuvres"]}, tolerance {nr["tolerance"]}: {"ok" if nr["ok"] else "OUTSIDE"}')
    for m in a.get('manoeuvres_outside', []):
        lo, hi = m['reference_range']
        lines.append(f'  note: manoeuvre {m["k"]} ({m["kind"]} at {fmt(m["t0"], 2)} s) {m["metric"]} '
                     f'{fmt(m["hil"], 4)} outside the references\' {fmt(lo, 4)}..{fmt(hi, 4)} '
                     f'by {fmt(m["excess"], 4)} (not judged alone: one manoeuvre)')
    return '\n'.join(lines)
