"""The sections of a control-run report (:mod:`.report`): ``make demo`` and ``make hil`` folders.

Keys as written by ``backlash_controller.demo`` and ``backlash_controller.hil``
(``manoeuvres``, ``totals``, ``alpha_hat_final``; HIL also ``realtime``,
``agreement``, ``bus``, ``reference``); units as SPEC section 5.
"""
from __future__ import annotations

from pathlib import Path

from . import report_html as H
from .report_html import Html, esc, num, pct, qty
from .report_kinds import _kv_flat, _suffix_unit, figures

__all__ = ['build_control', 'MANOEUVRE_COLUMNS']

#: per-manoeuvre table: key, header, scale of the value shown (None: as it is)
MANOEUVRE_COLUMNS = (
    ('k', '#', None), ('kind', 'kind', None), ('t0', 't0 [s]', 1.0), ('a_ref', 'a_ref [m/s²]', 1.0),
    ('rise_time', 'rise time [s]', 1.0), ('time_to_contact', 'time to contact [s]', 1.0),
    ('traverse_time', 'traverse [s]', 1.0), ('impact_speed', 'impact speed [rad/s]', 1.0),
    ('contact_jerk', 'contact jerk [m/s³]', 1.0), ('alpha_hat', 'alpha_hat [rad]', 1.0),
    ('alpha_error', 'alpha_hat error [%]', 100.0), ('contact_time_error', 'contact time error [ms]', 1e3),
    ('controller', 'law', None),
)
#: units of the metrics the HIL agreement judges
METRIC_UNITS = {'alpha_hat_final': 'rad', 'rise_time': 's', 'time_to_contact': 's', 'impact_speed': 'rad/s',
                'contact_jerk': 'm/s³'}
CAPTIONS = {'drive.png': 'the whole drive: acceleration and its reference, torque request and delivered torque, '
                         'alpha_hat against the true alpha, backlash mode and fallback',
            'manoeuvre_*': 'one manoeuvre in detail: acceleration, torque, shaft torsion and gap position '
                           '(estimated and true), torsion error'}


def _cell(value, scale):
    if scale is None or not isinstance(value, (int, float)) or isinstance(value, bool):
        return num(value)
    return num(value * scale, 4)


def _overview(s: dict) -> Html:
    a, true = s.get('alpha_hat_final'), s.get('alpha_true')
    err = None
    if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in (a, true)) and true:
        err = Html(f'{qty(a, "rad", 5)} ({pct(abs(a - true) / true, 3)} from the true value)')
    rng, lim = s.get('torque_request_range'), s.get('torque_limits')
    bus = s.get('bus') if isinstance(s.get('bus'), dict) else {}
    ref = s.get('reference') if isinstance(s.get('reference'), dict) else {}

    def span(v):
        return Html(f'{num(v[0])} .. {num(v[1])} Nm') if isinstance(v, list) and len(v) == 2 else None
    rows = [('controller', s.get('controller')), ('inputs', s.get('inputs')), ('mode', s.get('mode')),
            ('simulated', qty(s.get('seconds'), 's')), ('seed', num(s.get('seed'))),
            ('true alpha', qty(true, 'rad', 5)),
            ('initial guess of alpha', qty(s.get('alpha_initial_guess'), 'rad', 5)),
            ('final alpha_hat', err if err is not None else qty(a, 'rad', 5)),
            ('control periods', num(s.get('control_periods'))),
            ('periods on the fallback', num(s.get('fallback_periods'))),
            ('torque request range', span(rng)), ('torque limits', span(lim)),
            ('wall time', qty(s.get('wall_time_s'), 's', 3))]
    if bus:
        rows += [('bus', ' '.join(str(bus.get(k)) for k in ('kind', 'interface', 'channel') if bus.get(k))),
                 ('frames seen by the monitor', num(bus.get('frames_seen_by_monitor'))),
                 ('in-vehicle processes', s.get('in_vehicle_processes'))]
    if ref:
        rows.append(('lockstep reference', Html(f'{num(ref.get("runs"))} runs, {esc(ref.get("mode"))}')))
    return H.section('Run', H.kv_table([(k, v) for k, v in rows if v is not None and v != '']), 'run')


def _totals(s: dict) -> Html:
    t = s.get('totals')
    if not isinstance(t, dict):
        return Html('')
    rows = [[kind, num(d.get('manoeuvres')), num(d.get('contact_jerk_max'), 4), num(d.get('contact_jerk_mean'), 4),
             num(d.get('rise_time_mean'), 4), num(d.get('rise_time_max'), 4), num(d.get('not_risen'))]
            for kind, d in t.items() if isinstance(d, dict)]
    body = H.table(['kind', 'manoeuvres (law alone)', 'contact jerk max [m/s³]', 'contact jerk mean [m/s³]',
                    'rise time mean [s]', 'rise time max [s]', 'not risen'], rows, numeric=(1, 2, 3, 4, 5, 6))
    if 'request_chatter' in t:
        body += Html(f'<p>request chatter in steady driving: {qty(t["request_chatter"], "Nm per period", 3)}</p>\n')
    return H.section('Per-drive totals', body, 'totals')


def _manoeuvres(s: dict) -> Html:
    rows = [[_cell(r.get(k), scale) for k, _, scale in MANOEUVRE_COLUMNS] for r in s['manoeuvres']]
    return H.section('Per manoeuvre', H.table([h for _, h, _ in MANOEUVRE_COLUMNS], rows,
                                               numeric=tuple(range(2, 12))), 'manoeuvres')


def _realtime(rt) -> Html:
    if not isinstance(rt, dict):
        return Html('')
    rows = []
    for k, v in rt.items():
        if isinstance(v, (dict, list)):
            continue
        unit = 'cores' if k == 'cpu_cores_vehicle' else _suffix_unit(k)
        rows.append((k, qty(v, unit, 4)))
    body = H.kv_table(rows)
    if isinstance(rt.get('cpu_cores'), dict):
        body += H.table(['process', 'CPU [cores]'], [[n, num(c, 3)] for n, c in rt['cpu_cores'].items()],
                        caption='CPU per process', numeric=(1,))
    for key, caption in (('lost_by_topic', 'messages lost per topic'), ('bridge', 'CAN bridge'),
                         ('plant_frames', 'frames of the vehicle side')):
        body += _kv_flat(rt.get(key), caption, suffix_units=False)
    diag = rt.get('diagnostics')
    if isinstance(diag, dict) and diag:
        body += H.table(['node', 'level', 'message'], [[n, num(d.get('level')), num(d.get('message'))]
                                                       for n, d in diag.items() if isinstance(d, dict)],
                        caption='last /diagnostics of each node')
    return H.section('Real time', body, 'realtime')


def _agreement_verdict(a: dict) -> Html:
    bad = [f'{m}: {num(v.get("max_excess"))} beyond the range of the reference runs, tolerance '
           f'{num(v.get("tolerance"))}' for m, v in a.items() if isinstance(v, dict) and v.get('ok') is False]
    ok = a.get('ok') is True
    return H.verdict_block('ok' if ok else 'invalid', bad, anchor='agreement-verdict',
                           word='HIL AGREES' if ok else 'HIL DISAGREES',
                           words='with the lockstep reference runs',
                           none_text='every metric within the tolerance of the reference runs\' range')


def _agreement(a) -> Html:
    if not isinstance(a, dict):
        return Html('')

    def in_unit(metric, kind, v):
        return pct(v) if kind == 'rel' else qty(v, METRIC_UNITS.get(metric, ''))
    rows, per = [], []
    for m, v in a.items():
        if not isinstance(v, dict) or 'ok' not in v:
            continue
        kind = v.get('kind')
        state = H.badge('error', 'n/a') if v['ok'] is None else H.badge('ok') if v['ok'] else \
            H.badge('invalid', 'OUTSIDE')
        rows.append([m, kind, in_unit(m, kind, v.get('tolerance')), in_unit(m, kind, v.get('max_excess')),
                     qty(v.get('reference_spread'), METRIC_UNITS.get(m, '')), num(v.get('compared')), state])
        for mk, p in (v.get('per_kind') or {}).items() if isinstance(v.get('per_kind'), dict) else ():
            if isinstance(p, dict):
                per.append([m, mk, num(p.get('hil')), num(p.get('reference_min')), num(p.get('reference_max')),
                            in_unit(m, kind, p.get('excess')), num(p.get('manoeuvres'))])
    body = Html(f'<p>{num(a.get("reference_runs"))} lockstep reference runs; manoeuvres compared: '
                f'{num(a.get("manoeuvres_compared"))}; statistic: {esc(a.get("statistic", "-"))}</p>\n')
    body += H.table(['metric', 'tolerance kind', 'tolerance', 'beyond the range', 'widest reference range',
                     'kinds compared', 'verdict'], rows)
    if per:
        body += H.table(['metric', 'kind', 'HIL median', 'reference min', 'reference max', 'beyond', 'manoeuvres'],
                        per, caption='per manoeuvre kind', numeric=(2, 3, 4, 5, 6))
    outside = [m for m in a.get('manoeuvres_outside') or [] if isinstance(m, dict)]
    if outside:
        body += H.table(['#', 'kind', 't0 [s]', 'metric', 'HIL', 'reference range', 'beyond'],
                        [[num(m.get('k')), m.get('kind'), num(m.get('t0')), m.get('metric'), num(m.get('hil')),
                          num(m.get('reference_range')), num(m.get('excess'))] for m in outside],
                        caption='single manoeuvres outside the reference range (listed, not judged)')
    return H.section('Agreement with the lockstep reference', body, 'agreement')


def build_control(folder: Path, s: dict) -> tuple:
    """The sections of a demo or hil folder: (html, PNGs embedded)."""
    parts = []
    if isinstance(s.get('agreement'), dict):
        parts.append(_agreement_verdict(s['agreement']))
    parts += [_overview(s), _totals(s), _manoeuvres(s), _realtime(s.get('realtime')), _agreement(s.get('agreement'))]
    figs, n = figures(folder, CAPTIONS, 'figure of the run')
    parts.append(H.section('Figures', figs, 'figures'))
    return Html(''.join(parts)), n
