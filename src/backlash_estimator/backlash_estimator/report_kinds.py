"""The sections of each kind of report (:mod:`.report`): replay, control run (demo, hil), fleet batch.

Each ``build_*`` returns (html of the sections, PNGs embedded). Values come
from checked summaries (:mod:`.report_input`) and are shown through
:func:`.report_html.num` / :func:`.report_html.qty` (escaped, with units).
"""
from __future__ import annotations

import math
import os
import re
import urllib.parse
from pathlib import Path

from . import report_html as H
from .report_html import LEVELS, Html, esc, num, pct, qty
from .report_input import ReportError, load_summary, read_marker, validate_replay

__all__ = ['build_replay', 'build_fleet', 'checks_table', 'figures']


# ------------------------------------------------------------------ common pieces
def figures(folder: Path, captions: dict, default: str) -> tuple:
    """Every PNG of ``folder`` (those of ``captions`` first, in its order, then by name): (html, embedded)."""
    pngs = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() == '.png' and p.is_file())
    known = list(captions)
    pngs.sort(key=lambda p: (known.index(p.name) if p.name in known else len(known), p.name))
    parts, n = [], 0
    for p in pngs:
        caption = captions.get(p.name) or next((c for k, c in captions.items() if k.endswith('*')
                                                and p.name.startswith(k[:-1])), default)
        frag, ok = H.figure(p, caption)
        parts.append(frag)
        n += ok
    return Html(''.join(parts) or '<p class="muted">no PNG in the folder</p>'), n


def _unit(units: dict, key: str, default: str = '') -> str:
    u = units.get(key) if isinstance(units, dict) else None
    u = u if isinstance(u, str) else default
    return u if u.startswith('- (relative') else u.split(' (')[0]


def _kv_flat(d, caption: str = None, suffix_units: bool = True) -> Html:
    """A flat mapping as a table: scalars only (nested values are left to summary.json)."""
    if not isinstance(d, dict):
        return Html('')
    rows = []
    for k, v in d.items():
        if isinstance(v, (dict, list)):
            continue
        rows.append((k, qty(v, _suffix_unit(k)) if suffix_units else num(v)))
    return H.kv_table(rows, caption)


def _suffix_unit(key: str) -> str:
    for suffix, unit in (('_ms', 'ms'), ('_s', 's'), ('_hz', 'Hz'), ('_rad', 'rad'), ('_deg', 'deg'),
                         ('_us', 'us'), ('_nm', 'Nm')):
        if str(key).lower().endswith(suffix):
            return unit
    return ''

# ------------------------------------------------------------------ replay
REPLAY_CAPTIONS = {
    'alpha.png': 'alpha_hat over the drive (thesis Fig. 4.4), with the final value\'s band and the per-traverse '
                 'estimates',
    'startup.png': 'the start of the estimation (thesis Fig. 4.5)',
    'switching.png': 'the estimators\' modes against the torque request (Paper VI Fig. 4)',
    'theta_d.png': 'shaft torsion theta_d, estimated and true, around a late traverse (Paper VI Fig. 6)',
    'theta_b.png': 'position in the backlash gap theta_b, estimated and true, during a late traverse '
                   '(Paper VI Fig. 7)',
}
#: how a gate's value reads: (percentage?, unit, what it is)
GATE_VALUES = {
    'overlap': (True, '', 'common window / longest span'), 'edges_engine': (True, '', 'edges rejected or re-inserted'),
    'edges_wheel': (True, '', 'edges rejected or re-inserted'), 'gap_pattern': (True, '', 're-syncs per gap'),
    'gear_ratio': (True, '', 'ratio error'), 'ecs_speed': (False, 'x', 'ECS speed / pulse speed'),
    'traverses': (False, '', 'traverses'), 'innovations': (False, 'x', 'worst innovation ratio'),
    'alpha_range': (False, 'rad', 'alpha_hat'), 'alpha_spread': (True, '', 'spread / alpha_hat'),
    'can_frames': (True, '', 'frames missing'),
}
#: estimation metrics with truth: key, label, default unit
METRICS = (
    ('alpha_true', 'true alpha (truth.csv)', 'rad'), ('alpha_error', 'alpha_hat error at the end', '- (relative)'),
    ('traverses_to_converge', 'traverses until the error stays within 5 %', ''),
    ('theta_b_rms_error', 'theta_b RMS error over the gap episodes', '- (relative to alpha)'),
    ('contact_time_error_median', 'contact time error, median', 's'),
    ('contact_time_error_max', 'contact time error, max', 's'),
    ('contact_time_missed', 'true contacts the estimator missed', ''),
    ('traverses_to_converge_filtered', 'traverses until the low-passed alpha_hat stays within 3 %', ''),
    ('converged_from_t', 'converged from', 's'),
    ('theta_b_rms_error_converged', 'theta_b RMS error after convergence', '- (relative to alpha)'),
    ('contact_time_error_median_converged', 'contact time error after convergence, median', 's'),
    ('contact_time_error_max_converged', 'contact time error after convergence, max', 's'),
    ('n_traverses', 'traverses in the truth', ''), ('n_gap_episodes', 'gap episodes in the truth', ''),
)


def _limits(check: dict, config: dict) -> Html:
    """A check's thresholds: recorded (``threshold`` key, or ``(limits ...)`` in its text), else the config's."""
    if check.get('threshold') is not None:
        return num(check['threshold'])
    m = re.search(r'\(limits? ([^)]*)\)', check['text'])
    if m:
        return esc(f'degraded / invalid beyond {m.group(1)}')
    text = config.get(check['gate'])
    return Html(esc(text) + ' &dagger;') if text else esc('-')


def _config_limits() -> dict:
    """The gates' thresholds of config/quality.yaml, in words ({} when it cannot be read)."""
    try:
        from .quality import load_thresholds
        th = load_thresholds()
    except (ImportError, ValueError, OSError):
        return {}
    return {
        'overlap': f'degraded below {100 * th.overlap_degraded:g} % or under {th.min_common_s:g} s common, '
                   f'invalid below {100 * th.overlap_invalid:g} %',
        'gap_pattern': f'invalid above {100 * th.gap_resync_invalid:g} %',
        'gear_ratio': f'invalid beyond +-{100 * th.ratio_error_invalid:g} %',
        'ecs_speed': f'degraded beyond 1 +- {th.speed_gain_degraded:g}, or the clock not checked',
        'traverses': f'degraded below {th.min_traverses}, invalid at 0',
        'alpha_range': 'invalid at the lower clamp size.alpha_min',
    }


def checks_table(s: dict) -> Html:
    """Every quality check: gate, level, value, threshold, passed, what it found."""
    config = _config_limits()
    rows = []
    for c in s['quality_checks']:
        percent, unit, what = GATE_VALUES.get(c['gate'], (False, '', ''))
        value = c.get('value')
        shown = pct(value) if percent else qty(value, unit)
        if value is not None and what:
            shown = Html(f'{shown} <span class="muted">({esc(what)})</span>')
        rows.append([c['gate'], H.badge(c['level']), shown, _limits(c, config),
                     'yes' if c['level'] == 'ok' else 'no', c['text']])
    out = H.table(['check', 'level', 'value', 'threshold', 'passed', 'found'], rows)
    if '&dagger;' in out:
        out += Html('<p class="muted">&dagger; from config/quality.yaml at the time of this report: summary.json '
                    'does not record this threshold (a replay run with --quality FILE used that file\'s)</p>\n')
    return out


def _stiffness_label(key: str) -> str:
    m = re.fullmatch(r'k_(minus|plus)_(\d+)pct', str(key))
    if not m:
        return f'shift of alpha_hat ({key})'
    return f'shift of alpha_hat for a shaft stiffness k {"-" if m.group(1) == "minus" else "+"}{m.group(2)} %'


def _alpha_section(s: dict, units: dict) -> Html:
    """alpha_hat with its uncertainty (or NO ESTIMATE), the truth when present, the per-traverse estimates."""
    u = s['alpha_uncertainty']
    a = s.get('alpha_hat')
    unit = _unit(units, 'alpha_hat', 'rad')
    if a is None or s.get('alpha_is_estimate') is False:
        head = Html(f'<p class="alpha warn" id="alpha">NO ESTIMATE: the size estimator never estimated both contact '
                    f'sides ({num(s.get("traverses_detected"))} traverses); the filter still holds the initial '
                    f'guess {qty(s.get("alpha_initial_guess"), "rad", 5)}, which is not an estimate.</p>\n')
    else:
        head = Html(f'<p class="alpha" id="alpha">&alpha;&#770; = <b>{qty(a, unit, 5)}</b> = '
                    f'{num(math.degrees(a), 4)} deg &plusmn; {qty(u.get("alpha_sigma_filter_rad"), "rad", 3)} '
                    '(filter &sigma;)</p>\n')
    spread = u.get('alpha_spread_rad')
    rel = (Html(f'{qty(spread, "rad", 3)} ({pct(spread / a, 2)} of alpha_hat)')
           if isinstance(spread, (int, float)) and isinstance(a, (int, float)) and a else qty(spread, 'rad', 3))
    rows = [('alpha_hat: half the backlash gap, load side', qty(a, unit, 5) if a is not None else 'no estimate'),
            ('alpha_hat low-passed', qty(s.get('alpha_hat_filtered'), _unit(units, 'alpha_hat_filtered', 'rad'), 5)),
            ('filter sigma', qty(u.get('alpha_sigma_filter_rad'), 'rad', 3)),
            ('spread of the per-traverse estimates', rel if spread is not None else 'too few traverses'),
            ('traverses the estimate rests on', num(u.get('alpha_traverses', s.get('traverses_detected'))))]
    shifts = u.get('alpha_stiffness_shift_rad')
    if isinstance(shifts, dict):
        rows += [(_stiffness_label(k), qty(v, 'rad', 3)) for k, v in shifts.items()]
    rows.append(('initial guess', qty(s.get('alpha_initial_guess'), _unit(units, 'alpha_initial_guess', 'rad'), 5)))
    body = head + H.kv_table(rows)
    per = u.get('alpha_per_traverse')
    if isinstance(per, list) and per:
        body += H.table(['traverse', 't [s]', 'alpha_hat [rad]'],
                        [[j + 1, num(p.get('t_s'), 5), num(p.get('alpha_rad'), 5)] if isinstance(p, dict)
                         else [j + 1, num(p), ''] for j, p in enumerate(per)],
                        caption='alpha_hat after each traverse', numeric=(0, 1, 2))
    return H.section('Backlash size', Html(body), 'alpha-section')


def _metrics_section(s: dict, units: dict) -> Html:
    """The SPEC section 5 estimation metrics (a data set with truth.csv)."""
    rows = [[label, qty(s[key], _unit(units, key, unit))] for key, label, unit in METRICS if key in s]
    if not rows:
        return H.section('Estimation metrics', Html('<p class="muted">no truth in the input: no estimation '
                                                     'metrics</p>\n'), 'metrics')
    return H.section('Estimation metrics (against the truth)', H.table(['metric', 'value'], rows, numeric=(1,)),
                     'metrics')


def _ecs_text(sync) -> Html:
    if not isinstance(sync, dict):
        return esc('not aligned (no engine_speed in ecs.csv, or --no-ecs-sync)')
    state = 'applied' if sync.get('applied') else f'not applied: {sync.get("reason")}'
    return Html(f'offset {qty(sync.get("offset_s"), "s")}, {esc(state)}; ECS speed {num(sync.get("speed_gain"))} '
                f'x the pulse speed, residual RMS {qty(sync.get("residual_rms_rad_s"), "rad/s", 3)}')


def _input_section(folder: Path, s: dict) -> Html:
    """What was replayed, when, by which version; rates, ECS clock, spans, decoder and filter figures."""
    marker = read_marker(folder)
    argv = marker.get('argv')
    version = s.get('tool_version') or s.get('version') or s.get('versions')
    rows = [('input', s.get('input')), ('input kind', s.get('input_kind')),
            ('replayed (result written, UTC)', marker.get('written_utc') or 'not recorded'),
            ('command line', ' '.join(str(x) for x in argv) if isinstance(argv, list) else None),
            ('tool version', num(version) if version is not None else 'not recorded in summary.json'),
            ('samples', num(s.get('samples'))),
            ('state estimator rate', qty(s.get('rate_hz'), 'Hz')),
            ('size estimator rate', qty(s.get('size_rate_hz'), 'Hz')), ('prefilter', num(s.get('prefilter'))),
            ('ECS clock', _ecs_text(s.get('ecs_sync')) if 'ecs_clock' not in s else s.get('ecs_clock')),
            ('standstills', num(s.get('standstills'))), ('direction', s.get('direction')),
            ('wall time', qty(s.get('wall_time_s'), 's', 3)),
            ('speed', Html(f'{num(s.get("speed_vs_realtime"), 3)} x real time') if 'speed_vs_realtime' in s else None)]
    body = H.kv_table([(k, v) for k, v in rows if v is not None and (not isinstance(v, str) or v)])
    spans = s.get('time_spans_s')
    if isinstance(spans, dict) and spans:
        body += H.table(['stream', 'first [s]', 'last [s]'],
                        [[k, num(v[0], 6), num(v[1], 6)] if isinstance(v, list) and len(v) == 2 else [k, num(v), '']
                         for k, v in spans.items()], caption='time spans (after the clock alignment)',
                        numeric=(1, 2))
    inn = s.get('innovations')
    if isinstance(inn, dict):
        size = inn.get('size') if isinstance(inn.get('size'), dict) else {}
        rows = [['size estimator', num(size.get('n')), num(size.get('nis_ratio'), 3)]]
        rows += [[f'state estimator in {m}', num(d.get('n')), num(d.get('nis_ratio'), 3)]
                 for m, d in (inn.get('state') or {}).items() if isinstance(d, dict)]
        body += H.table(['filter', 'updates', 'innovations / expected'], rows, caption='innovations', numeric=(1, 2))
    body += _kv_flat(s.get('decoder_counters'), 'decoder counters', suffix_units=False)
    return H.section('Input', Html(body), 'input')


def _can_section(log: dict, pattern) -> Html:
    """The decode of a CAN log: frames, rejects, stamped share, tooth pattern."""
    share = log.get('stamped_share') if isinstance(log.get('stamped_share'), dict) else {}
    edges = log.get('edges') if isinstance(log.get('edges'), dict) else {}
    rows = [('log', log.get('file')), ('DBC', log.get('dbc')), ('frames', num(log.get('frames'))),
            ('time origin', qty(log.get('time_origin_s'), 's', 12)),
            ('stamps going backwards', num(log.get('timestamps_backwards'))),
            ('ECS samples', num(log.get('ecs_samples'))), ('decode wall time', qty(log.get('decode_wall_s'), 's', 3))]
    rows += [(f'{k} edges', Html(f'{num(v)} ({pct(share.get(k), 3)} stamped)')) for k, v in edges.items()]
    if isinstance(pattern, dict):
        rows += [(f'{k} tooth pattern', d.get('text')) for k, d in pattern.items() if isinstance(d, dict)]
    body = H.kv_table(rows) + _kv_flat(log.get('decode'), 'decode counters', suffix_units=False)
    problems = log.get('problems')
    if isinstance(problems, list) and problems:
        body += Html('<p>problems:</p><ul>' + ''.join(f'<li>{esc(p)}</li>' for p in problems) + '</ul>\n')
    rej = log.get('rejected_frames')
    if isinstance(rej, list) and rej:
        body += H.table(['frame', 'id', 't [s]', 'reason'],
                        [[num(r.get('frame')), num(r.get('id')), num(r.get('t_s'), 9), num(r.get('reason'))]
                         for r in rej[:20] if isinstance(r, dict)],
                        caption=f'rejected frames (first {min(len(rej), 20)} of those recorded)')
    return H.section('CAN log decode', Html(body), 'can-log')


def build_replay(folder: Path, s: dict) -> tuple:
    """The sections of a replay folder: (html, PNGs embedded)."""
    units = s.get('units') or {}
    parts = [H.verdict_block(s['quality'], s['quality_reasons']), _alpha_section(s, units),
             H.section('Quality checks', checks_table(s), 'checks'), _metrics_section(s, units),
             _input_section(folder, s)]
    if isinstance(s.get('can_log'), dict):
        parts.append(_can_section(s['can_log'], s.get('tooth_pattern')))
    figs, n = figures(folder, REPLAY_CAPTIONS, 'figure of the replay')
    parts.append(H.section('Figures', figs, 'figures'))
    return Html(''.join(parts)), n


# ------------------------------------------------------------------ fleet
def _drive_folder(folder: Path, name: str):
    """``folder/drives/<name>`` when it is a folder and ``name`` a plain name (no path), else None."""
    if not name or name in ('.', '..') or '/' in name or '\\' in name or '\0' in name:
        return None
    d = folder / 'drives' / name
    return d if d.is_dir() else None


def _drive_section(k: int, row: dict, d, out: Path) -> Html:
    """The short section of one drive: verdict, alpha_hat, checks (from drives/<drive>/summary.json)."""
    parts = []
    own = d / 'report.html' if d is not None else None
    if own is not None and own.is_file():
        href = urllib.parse.quote(os.path.relpath(own, out.parent).replace(os.sep, '/'))
        parts.append(f'<p><a href="{esc(href)}">its own report</a></p>')
    try:
        s = load_summary(d / 'summary.json')
        validate_replay(s, d / 'summary.json')
    except ReportError as exc:
        parts.append(f'<p class="warn">{esc(exc)}</p>')
        return H.section(f'Drive {row["drive"]}', Html(''.join(parts)), f'drive-{k}')
    parts.append(H.verdict_block(s['quality'], s['quality_reasons'], anchor=None))
    a = s.get('alpha_hat')
    u = s['alpha_uncertainty']
    parts.append(H.kv_table([('alpha_hat', qty(a, 'rad', 5) if a is not None else 'no estimate'),
                             ('filter sigma', qty(u.get('alpha_sigma_filter_rad'), 'rad', 3)),
                             ('traverses', num(s.get('traverses_detected'))), ('input', s.get('input'))]))
    parts.append(checks_table(s))
    return H.section(f'Drive {row["drive"]}', Html(''.join(parts)), f'drive-{k}')


def build_fleet(folder: Path, rows: list, out: Path) -> tuple:
    """The sections of a fleet batch: counts, trend, per-drive table and sections; (html, images)."""
    counts = {lvl: sum(1 for r in rows if not r['error'] and r['quality'] == lvl) for lvl in LEVELS}
    unread = sum(1 for r in rows if r['error'] or not r['quality'])
    summary = ' '.join(f'{H.badge(lvl)} {counts[lvl]}' for lvl in LEVELS)
    summary += f' {H.badge("error", "NOT READ")} {unread}'
    parts = [H.section('Verdicts', Html(f'<p id="counts">{len(rows)} drives: {summary}</p>'), 'verdicts')]
    table_rows, sections = [], []
    for k, r in enumerate(rows):
        d = _drive_folder(folder, r['drive'])
        name = Html(f'<a href="#drive-{k}">{esc(r["drive"])}</a>') if d is not None else esc(r['drive'])
        verdict = H.badge('error', 'NOT READ') if r['error'] or not r['quality'] else H.badge(r['quality'])
        table_rows.append([name, r['date'] or '-', r['vehicle_id'], r['input_kind'],
                           num(r['alpha_hat'], 5), num(r['alpha_sigma'], 3), verdict, num(r['traverses']),
                           num(r['duration_s'], 4), num(r['wall_s'], 3), r['error'] or r['quality_reasons']])
        if d is not None:
            sections.append(_drive_section(k, r, d, out))
    parts.append(H.section('Drives', H.table(
        ['drive', 'date', 'vehicle', 'input', 'alpha_hat [rad]', 'sigma [rad]', 'verdict', 'traverses',
         'duration [s]', 'wall [s]', 'reasons / error'], table_rows, numeric=(4, 5, 7, 8, 9)), 'drives'))
    figs, n = figures(folder, {'alpha_trend.png': 'alpha_hat of each drive over the dates, with its sigma'},
                      'figure of the batch')
    parts.append(H.section('Trend', figs, 'trend'))
    parts.extend(sections)
    return Html(''.join(parts)), n
