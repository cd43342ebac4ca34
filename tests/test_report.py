"""The self-contained HTML report (``python -m backlash_estimator.report``, issue 12 section 3).

Unit tests of the pieces on hand-made result folders (kind detection, the
errors naming the file and key, escaping of hostile strings, one file with
every PNG embedded byte for byte, numbers with units, the three kinds), and
a real headless-browser test: the report of a real replay opened in
Chromium over the DevTools protocol (``tests/cdp.py``) must render every
image, throw no script error and log no console error; the screenshot is
kept in ``results/test_artifacts/report_replay.png``. The checker itself is
shown to catch a broken ``data:`` image, a missing file, a script error and
a script smuggled into a report.
"""
from __future__ import annotations

import base64
import html.parser
import json
import re
from pathlib import Path

import numpy as np
import pytest

from backlash_common.cli import run_main
from backlash_common.outdir import MARKER
from backlash_estimator import report
from backlash_estimator import report_html as H
from backlash_estimator.report_input import FLEET_COLUMNS, ReportError

REPO = Path(__file__).resolve().parents[1]
ARTIFACTS = REPO / 'results' / 'test_artifacts'
HOSTILE = '<script>alert(1)</script>'


# ------------------------------------------------------------------ helpers
def _png(path: Path, label: str) -> Path:
    """A small real PNG drawn with matplotlib."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(3, 2), dpi=40)
    ax.plot([0, 1, 2, 3], [0, 1, 0, 1])
    ax.set_title(label)
    fig.savefig(path)
    plt.close(fig)
    return path


def _check(gate, level, text, value):
    return {'gate': gate, 'level': level, 'text': text, 'value': value}


def replay_summary(**over) -> dict:
    """A replay summary.json with the keys replay.py writes (values hand-picked)."""
    from backlash_estimator.replay import SUMMARY_UNITS
    s = {
        'input': '../shared/data/drive_1', 'input_kind': 'dataset', 'quality': 'ok', 'quality_reasons': [],
        'quality_checks': [
            _check('edges_engine', 'ok', '6 edges rejected and 2 re-inserted, 0.01 % of the engine edges '
                   '(limits 1 / 5 %)', 8.6e-05),
            _check('traverses', 'ok', 'the estimate rests on 10 traverses', 10)],
        'alpha_is_estimate': True, 'alpha_hat': 0.03114, 'alpha_hat_filtered': 0.031144,
        'alpha_initial_guess': 0.015, 'traverses_detected': 10,
        'alpha_uncertainty': {'alpha_hat_rad': 0.03114, 'alpha_sigma_filter_rad': 0.00209,
                              'alpha_spread_rad': 5.68e-05, 'alpha_traverses': 10,
                              'alpha_per_traverse': [{'t_s': 9.042, 'alpha_rad': 0.030847}],
                              'alpha_stiffness_shift_rad': {'k_minus_10pct': -0.00291, 'k_plus_10pct': 0.00237}},
        'rate_hz': 1000.0, 'units': SUMMARY_UNITS, 'alpha_true': 0.031, 'alpha_error': 0.0045,
        'contact_time_error_median': 0.000589, 'converged_from_t': 9.07,
    }
    s.update(over)
    return s


def make_result(folder: Path, summary: dict, pngs=('alpha.png', 'startup.png'), command='replay') -> Path:
    """A result folder: summary.json, the marker and small PNGs."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / 'summary.json').write_text(json.dumps(summary, indent=1))
    (folder / MARKER).write_text(json.dumps({'command': command, 'written_utc': '2026-12-23T10:00:00+00:00',
                                             'argv': ['replay.py', 'drive_1', '--out', str(folder)]}))
    for name in pngs:
        _png(folder / name, name)
    return folder


def control_summary(**over) -> dict:
    """A demo summary.json (keys of backlash_controller.demo): two manoeuvres, totals, no real time."""
    from backlash_controller.demo import COLUMNS
    rows = [dict.fromkeys(COLUMNS), dict.fromkeys(COLUMNS)]
    rows[0].update(k=0, kind='tip_in', t0=1.0, a_ref=0.7, rise_time=0.39, time_to_contact=0.355,
                   traverse_time=0.21, impact_speed=0.6193, contact_jerk=33.05, alpha_hat=0.02051,
                   alpha_error=0.2929, contact_time_error=0.042, controller='industrial')
    rows[1].update(k=1, kind='tip_out', t0=3.46, a_ref=-0.31, rise_time=None, controller='lq')
    s = {'controller': 'lq', 'inputs': 'estimated', 'seconds': 30.0, 'seed': 0, 'alpha_true': 0.029,
         'alpha_initial_guess': 0.0145, 'alpha_hat_final': 0.028933, 'manoeuvres': rows,
         'totals': {'tip_in': {'manoeuvres': 5, 'contact_jerk_max': 30.36, 'contact_jerk_mean': 27.45,
                               'rise_time_mean': 0.2284, 'rise_time_max': 0.2812, 'not_risen': 0},
                    'request_chatter': 0.945},
         'control_periods': 3000, 'fallback_periods': 611, 'wall_time_s': 66.4, 'mode': 'lockstep',
         'realtime': None}
    s.update(over)
    return s


def hil_blocks() -> dict:
    """The ``realtime`` and ``agreement`` blocks of a HIL summary (keys of hil.realtime_figures, hil.agreement)."""
    realtime = {'plant_lag_max_ms': 1.5, 'plant_lag_p99_ms': 0.8, 'stale_fallback_periods': 0, 'takeover_s': 6.11,
                'cpu_cores': {'can_bridge': 0.12, 'arbiter': 0.05}, 'cpu_cores_vehicle': 0.17,
                'request_latency_p50_ms': 2.25, 'request_latency_p99_ms': 4.5, 'request_latency_max_ms': 6.0,
                'requests_matched': 2990, 'requests_unmatched': 0, 'lost_messages': 0,
                'lost_by_topic': {'control/status': 0}}
    agreement = {'manoeuvres_compared': [3, 4], 'reference_runs': 2, 'statistic': 'median per manoeuvre kind',
                 'alpha_hat_final': {'kind': 'rel', 'tolerance': 0.05, 'max_excess': 0.0, 'reference_spread': 1e-4,
                                     'ok': True, 'compared': 1},
                 'rise_time': {'kind': 'abs', 'tolerance': 0.05, 'max_excess': 0.12, 'reference_spread': 0.02,
                               'ok': False, 'compared': 2,
                               'per_kind': {'tip_in': {'hil': 0.35, 'reference_min': 0.22, 'reference_max': 0.23,
                                                       'excess': 0.12, 'manoeuvres': 2}}},
                 'manoeuvres_outside': [{'k': 4, 't0': 9.69, 'kind': 'tip_in', 'metric': 'rise_time', 'hil': 0.35,
                                         'reference_range': [0.22, 0.23], 'excess': 0.12}],
                 'ok': False}
    return {'realtime': realtime, 'agreement': agreement, 'bus': {'kind': 'virtual', 'interface': 'virtual'}}


class _Tables(html.parser.HTMLParser):
    """Every table of a page as a list of rows of cell texts (header row included)."""

    def __init__(self):
        super().__init__()
        self.tables, self._row, self._cell = [], None, None

    def handle_starttag(self, tag, attrs):
        if tag == 'table':
            self.tables.append([])
        elif tag == 'tr':
            self._row = []
        elif tag in ('td', 'th'):
            self._cell = ''

    def handle_endtag(self, tag):
        if tag in ('td', 'th') and self._row is not None:
            self._row.append(self._cell.strip())
            self._cell = None
        elif tag == 'tr' and self._row is not None:
            self.tables[-1].append(self._row)
            self._row = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data


def tables(text: str) -> list:
    p = _Tables()
    p.feed(text)
    return p.tables


def table_with(text: str, first_header: str) -> list:
    """The rows (without the header) of the table whose first header cell is ``first_header``."""
    found = [t for t in tables(text) if t and t[0] and t[0][0] == first_header]
    assert found, f'no table headed {first_header!r}'
    return found[0][1:]


def build(folder: Path) -> str:
    return report.build_report(folder)[0]


# ------------------------------------------------------------------ kind detection and errors
def test_kind_is_told_from_the_files(tmp_path):
    assert report.detect_kind(make_result(tmp_path / 'r', replay_summary(), pngs=()))[0] == 'replay'
    assert report.detect_kind(make_result(tmp_path / 'd', control_summary(), (), 'demo'))[0] == 'demo'
    assert report.detect_kind(make_result(tmp_path / 'h', control_summary(**hil_blocks()), (), 'hil'))[0] == 'hil'
    # a hil folder is told by its agreement even without the marker
    h2 = make_result(tmp_path / 'h2', control_summary(**hil_blocks()), (), 'demo')
    assert report.detect_kind(h2)[0] == 'hil'
    fleet = tmp_path / 'f'
    fleet.mkdir()
    (fleet / 'fleet_summary.csv').write_text(','.join(FLEET_COLUMNS) + '\n')
    assert report.detect_kind(fleet) == ('fleet', None)


def test_folders_of_no_known_kind_are_named(tmp_path):
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(ReportError, match=r'empty: not a result folder .*summary\.json.*fleet_summary\.csv'):
        report.detect_kind(empty)
    other = make_result(tmp_path / 'other', {'controller': 'lq'}, ())
    with pytest.raises(ReportError, match=r'other/summary\.json: neither key "quality_checks".*"manoeuvres"'):
        report.detect_kind(other)
    afile = tmp_path / 'afile'
    afile.write_text('x')
    with pytest.raises(NotADirectoryError, match='afile: not a folder'):
        report.detect_kind(afile)
    with pytest.raises(FileNotFoundError, match='nowhere: no such folder'):
        report.detect_kind(tmp_path / 'nowhere')


@pytest.mark.parametrize('mutate, message', [
    (lambda s: s['quality_checks'][1].update(level='maybe'),
     r'key "quality_checks\[1\]\.level": expected one of ok, degraded, invalid, got "maybe"'),
    (lambda s: s.pop('quality_reasons'), r'key "quality_reasons" missing'),
    (lambda s: s.update(quality_reasons='overlap'), r'key "quality_reasons": expected a list, got "overlap"'),
    (lambda s: s.update(alpha_hat='0.03'), r'key "alpha_hat": expected a number or null, got "0.03"'),
    (lambda s: s.update(alpha_uncertainty=[1]), r'key "alpha_uncertainty": expected an object'),
    (lambda s: s['quality_checks'][0].pop('text'), r'key "quality_checks\[0\]\.text" missing'),
])
def test_malformed_replay_summary_names_file_and_key(tmp_path, mutate, message):
    s = replay_summary()
    mutate(s)
    folder = make_result(tmp_path / 'r', s, pngs=())
    with pytest.raises(ReportError, match=re.escape(str(folder / 'summary.json')) + ': ' + message):
        build(folder)


def test_malformed_control_summary_names_the_row(tmp_path):
    s = control_summary()
    s['manoeuvres'][1]['k'] = 'one'
    folder = make_result(tmp_path / 'd', s, (), 'demo')
    with pytest.raises(ReportError, match=r'key "manoeuvres\[1\]\.k": expected a number, got "one"'):
        build(folder)


def test_invalid_json_is_named_with_line_and_column(tmp_path):
    folder = make_result(tmp_path / 'r', replay_summary(), pngs=())
    (folder / 'summary.json').write_text('{"quality": "ok",\n "quality_reasons": [,]}')
    with pytest.raises(ReportError, match=r'summary\.json: not valid JSON: .* line 2 column'):
        build(folder)
    (folder / 'summary.json').write_text('[1, 2]')
    with pytest.raises(ReportError, match=r'summary\.json: expected a JSON object at the top, got list'):
        build(folder)


def test_cli_exit_codes_and_nothing_written_on_bad_input(tmp_path, capsys):
    s = replay_summary()
    s['quality'] = 'fine'
    bad = make_result(tmp_path / 'bad', s, pngs=())
    assert run_main(report.main, [str(bad)]) == 2
    err = capsys.readouterr().err
    assert 'bad/summary.json: key "quality": expected one of ok, degraded, invalid, got "fine"' in err
    assert 'Traceback' not in err
    assert not (bad / 'report.html').exists() and not list(bad.glob('*.part'))
    assert run_main(report.main, [str(tmp_path / 'missing')]) == 2
    good = make_result(tmp_path / 'good', replay_summary(), pngs=('alpha.png',))
    assert run_main(report.main, [str(good)]) == 0
    out = capsys.readouterr().out
    assert f'wrote {good / "report.html"}: replay report, 1 images embedded' in out
    assert (good / 'report.html').read_text().startswith('<!DOCTYPE html>')
    assert not list(good.glob('*.part'))


def test_out_file_rules(tmp_path, capsys):
    good = make_result(tmp_path / 'good', replay_summary(), pngs=())
    foreign = tmp_path / 'notes.html'
    foreign.write_text('my notes')
    assert run_main(report.main, [str(good), '--out', str(foreign)]) == 2
    assert 'notes.html: exists and is not a report this tool wrote' in capsys.readouterr().err
    assert foreign.read_text() == 'my notes'
    assert run_main(report.main, [str(good), '--out', str(foreign), '--force']) == 0
    assert H.GENERATOR in foreign.read_text()
    # its own report is replaced without --force
    assert run_main(report.main, [str(good), '--out', str(foreign)]) == 0
    assert run_main(report.main, [str(good), '--out', str(tmp_path)]) == 2
    assert 'is a folder; give the report file' in capsys.readouterr().err
    assert run_main(report.main, [str(good), '--out', str(tmp_path / 'new' / 'r.html')]) == 0
    assert (tmp_path / 'new' / 'r.html').is_file()


# ------------------------------------------------------------------ content
def test_hostile_strings_are_escaped(tmp_path):
    s = replay_summary(quality='degraded', quality_reasons=[f'overlap: {HOSTILE}'],
                       input=f'"><img src=x onerror=alert(2)>{HOSTILE}')
    s['quality_checks'][0].update(level='degraded', text=HOSTILE, gate='<b>gate</b>')
    folder = make_result(tmp_path / 'r', s, pngs=('alpha.png',))
    text = build(folder)
    assert '<script' not in text.lower()
    assert '<b>gate</b>' not in text and '&lt;b&gt;gate&lt;/b&gt;' in text
    assert '<img src=x' not in text
    assert text.count('<img ') == 1                        # only the embedded PNG
    assert '<li>overlap: &lt;script&gt;alert(1)&lt;/script&gt;</li>' in text
    assert '&quot;&gt;&lt;img src=x onerror=alert(2)&gt;' in text


def test_report_is_one_file_with_every_png_embedded_byte_for_byte(tmp_path):
    pngs = ('alpha.png', 'startup.png', 'switching.png', 'extra_plot.png')
    folder = make_result(tmp_path / 'r', replay_summary(), pngs=pngs)
    text, kind, images = report.build_report(folder)
    assert (kind, images) == ('replay', 4)
    srcs = re.findall(r'<img src="([^"]*)"', text)
    assert len(srcs) == 4
    assert all(src.startswith('data:image/png;base64,') for src in srcs)
    embedded = [base64.b64decode(src.split(',', 1)[1]) for src in srcs]
    # the known figures first, in their order, then the others by name
    assert embedded == [(folder / n).read_bytes() for n in pngs]
    for ref in ('src="http', "src='http", 'src="file:', 'href="http', 'href="file:', 'url(', '<link', '<script'):
        assert ref not in text
    assert "default-src 'none'; img-src data:" in text     # the CSP forbids anything else
    assert '@media print' in text


def test_a_png_that_is_not_a_png_is_named_not_embedded(tmp_path):
    folder = make_result(tmp_path / 'r', replay_summary(), pngs=('alpha.png',))
    (folder / 'startup.png').write_bytes(b'GIF89a not a png')
    text, _, images = report.build_report(folder)
    assert images == 1 and text.count('<img ') == 1
    assert 'startup.png: not a PNG image (16 bytes without the PNG signature): not shown' in text


@pytest.mark.parametrize('level', ['ok', 'degraded', 'invalid'])
def test_verdict_is_coloured_with_its_reasons(tmp_path, level):
    reasons = [] if level == 'ok' else ['alpha_spread: per-traverse estimates spread 20 %', 'traverses: 2 traverses']
    folder = make_result(tmp_path / level, replay_summary(quality=level, quality_reasons=reasons), pngs=())
    text = build(folder)
    m = re.search(r'<div id="verdict" class="verdict lvl-(\w+)"><span class="word">(\w+)</span>(.*?)</div>\n', text)
    assert m and m.group(1) == level and m.group(2) == level.upper()
    assert re.findall(r'<li>(.*?)</li>', m.group(3)) == reasons
    if level == 'ok':
        assert 'every quality check passed' in m.group(3)
    assert H.VERDICT_WORDS[level] in m.group(3)


def test_replay_numbers_carry_their_units(tmp_path):
    text = build(make_result(tmp_path / 'r', replay_summary(), pngs=()))
    # 0.03114 rad = 1.784 deg (180/pi * 0.03114 = 1.78419); sigma 0.00209 rad
    assert '&alpha;&#770; = <b>0.03114 rad</b> = 1.784 deg &plusmn; 0.00209 rad' in text
    metrics = dict(table_with(text, 'metric'))
    assert metrics['true alpha (truth.csv)'] == '0.031 rad'
    assert metrics['alpha_hat error at the end'] == '0.45 %'             # 0.0045, relative
    assert metrics['contact time error, median'] == '0.589 ms'            # 0.000589 s
    assert metrics['converged from'] == '9.07 s'
    alpha = dict(r for r in tables(text)[0] if len(r) == 2)
    assert alpha['spread of the per-traverse estimates'] == '5.68e-05 rad (0.18 % of alpha_hat)'   # 5.68e-5/0.03114
    assert alpha['shift of alpha_hat for a shaft stiffness k -10 %'] == '-0.00291 rad'
    assert alpha['shift of alpha_hat for a shaft stiffness k +10 %'] == '0.00237 rad'


def test_quality_checks_table(tmp_path):
    s = replay_summary(quality='degraded', quality_reasons=['traverses: the estimate rests on 2 traverses'])
    s['quality_checks'][1].update(level='degraded', text='the estimate rests on 2 traverses (fewer than 3)', value=2)
    rows = table_with(build(make_result(tmp_path / 'r', s, pngs=())), 'check')
    assert [r[0] for r in rows] == ['edges_engine', 'traverses']
    gate, level, value, threshold, passed, found = rows[0]
    assert (level, value, passed) == ('OK', '0.0086 % (edges rejected or re-inserted)', 'yes')
    assert threshold == 'degraded / invalid beyond 1 / 5 %'                 # the limits the check recorded
    gate, level, value, threshold, passed, found = rows[1]
    assert (level, value, passed) == ('DEGRADED', '2 (traverses)', 'no')
    assert threshold == 'degraded below 3, invalid at 0 \u2020'           # config/quality.yaml, marked
    assert found == 'the estimate rests on 2 traverses (fewer than 3)'


def test_no_estimate_is_said_so(tmp_path):
    s = replay_summary(alpha_hat=None, alpha_is_estimate=False, traverses_detected=0, quality='invalid',
                       quality_reasons=['traverses: no traverse estimated from both contact sides'])
    text = build(make_result(tmp_path / 'r', s, pngs=()))
    assert 'NO ESTIMATE: the size estimator never estimated both contact sides (0 traverses); the filter still ' \
           'holds the initial guess 0.015 rad, which is not an estimate.' in text
    assert 'class="verdict lvl-invalid"' in text


def test_can_log_replay_shows_the_decode(tmp_path):
    can = {'file': 'drive.blf', 'dbc': 'backlash.dbc', 'frames': 120000, 'time_origin_s': 1766484000.0,
           'decode': {'accepted_ENGINE_PULSES': 50000, 'rejected_bad_crc': 3}, 'problems': [HOSTILE],
           'rejected_frames': [{'frame': 17, 'id': '0x101', 't_s': 0.017, 'reason': 'bad_crc'}],
           'stamped_share': {'engine': 0.62, 'wheel': 1.0}, 'edges': {'engine': 80000, 'wheel': 6000}}
    text = build(make_result(tmp_path / 'r', replay_summary(input_kind='can_log', can_log=can), pngs=()))
    assert '<h2>CAN log decode</h2>' in text
    assert ['17', '0x101', '0.017', 'bad_crc'] in table_with(text, 'frame')
    assert '80000 (62 % stamped)' in text
    assert '<li>&lt;script&gt;alert(1)&lt;/script&gt;</li>' in text


def test_control_report_tables(tmp_path):
    from backlash_estimator.report_control import MANOEUVRE_COLUMNS
    from backlash_controller.demo import COLUMNS
    assert [c[0] for c in MANOEUVRE_COLUMNS] == list(COLUMNS)           # every column of demo's table
    folder = make_result(tmp_path / 'demo', control_summary(), ('drive.png', 'manoeuvre_0_tip_in.png'), 'demo')
    text, kind, images = report.build_report(folder)
    assert (kind, images) == ('demo', 2)
    rows = table_with(text, '#')
    # alpha_error 0.2929 -> 29.29 %, contact_time_error 0.042 s -> 42 ms; the missing rise time is '-'
    assert rows[0] == ['0', 'tip_in', '1', '0.7', '0.39', '0.355', '0.21', '0.6193', '33.05', '0.02051', '29.29',
                       '42', 'industrial']
    assert rows[1][:5] == ['1', 'tip_out', '3.46', '-0.31', '-']
    totals = table_with(text, 'kind')
    assert totals == [['tip_in', '5', '30.36', '27.45', '0.2284', '0.2812', '0']]
    assert 'request chatter in steady driving: 0.945 Nm per period' in text
    # 0.028933 vs 0.029: 0.231 % off
    assert '0.028933 rad (0.231 % from the true value)' in text
    assert 'Real time' not in text and 'agreement-verdict' not in text
    assert 'one manoeuvre in detail' in text                             # the caption of manoeuvre_*.png


def test_hil_report_realtime_and_agreement(tmp_path):
    folder = make_result(tmp_path / 'hil', control_summary(**hil_blocks()), ('drive.png',), 'hil')
    text = build(folder)
    m = re.search(r'<div id="agreement-verdict" class="verdict lvl-invalid"><span class="word">HIL DISAGREES'
                  r'</span>.*?<ul>(.*?)</ul>', text)
    assert m and re.findall(r'<li>(.*?)</li>', m.group(1)) == [
        'rise_time: 0.12 beyond the range of the reference runs, tolerance 0.05']
    rt = dict(r for t in tables(text) for r in t if len(r) == 2)
    assert rt['plant_lag_max_ms'] == '1.5 ms' and rt['takeover_s'] == '6.11 s'
    assert rt['cpu_cores_vehicle'] == '0.17 cores'
    assert ['can_bridge', '0.12'] in table_with(text, 'process')
    agree = {r[0]: r for r in table_with(text, 'metric') if len(r) == 7 and r[1] in ('rel', 'abs')}
    assert agree['rise_time'][2:] == ['50 ms', '120 ms', '20 ms', '2', 'OUTSIDE']
    assert agree['alpha_hat_final'][2:4] == ['5 %', '0 %'] and agree['alpha_hat_final'][-1] == 'OK'
    assert ['4', 'tip_in', '9.69', 'rise_time', '0.35', '[0.22, 0.23]', '0.12'] in table_with_all(text, '#')
    hb = hil_blocks()
    hb['agreement']['ok'] = True
    hb['agreement']['rise_time'].update(ok=True, max_excess=0.0)
    text = build(make_result(tmp_path / 'hil2', control_summary(**hb), (), 'hil'))
    assert re.search(r'class="verdict lvl-ok"><span class="word">HIL AGREES</span>', text)


def table_with_all(text: str, first_header: str) -> list:
    """The rows of every table whose first header cell is ``first_header``."""
    return [r for t in tables(text) if t and t[0] and t[0][0] == first_header for r in t[1:]]


# ------------------------------------------------------------------ fleet
def _fleet(tmp_path: Path, rows: list) -> Path:
    folder = tmp_path / 'fleet'
    folder.mkdir()
    import csv
    with open(folder / 'fleet_summary.csv', 'w', newline='') as f:
        w = csv.DictWriter(f, FLEET_COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({c: r.get(c, '') for c in FLEET_COLUMNS})
    _png(folder / 'alpha_trend.png', 'alpha trend')
    return folder


FLEET_ROWS = [
    {'drive': 'd1', 'vehicle_id': 'car-7', 'date': '2026-12-01', 'input': 'in/d1', 'input_kind': 'dataset',
     'alpha_hat': '0.03114', 'alpha_sigma': '0.00209', 'quality': 'ok', 'traverses': '10', 'duration_s': '40',
     'wall_s': '19.0'},
    {'drive': 'd2', 'vehicle_id': 'car-7', 'date': '2026-12-02', 'input': 'in/d2', 'input_kind': 'can_log',
     'alpha_hat': '0.02', 'alpha_sigma': '0.01', 'quality': 'invalid', 'quality_reasons': HOSTILE,
     'traverses': '0', 'duration_s': '12', 'wall_s': '5'},
    {'drive': '../d3', 'vehicle_id': 'car-8', 'date': '', 'input': 'in/d3', 'input_kind': 'dataset',
     'error': 'in/d3/ecs.csv: row 4, column t: not a number'},
]


def test_fleet_report(tmp_path):
    folder = _fleet(tmp_path, FLEET_ROWS)
    make_result(folder / 'drives' / 'd1', replay_summary(), pngs=('alpha.png',))
    (folder / 'drives' / 'd1' / 'report.html').write_text('<html></html>')
    text, kind, images = report.build_report(folder)
    assert (kind, images) == ('fleet', 1)                    # the trend only; the drives' PNGs stay in their reports
    counts = re.search(r'<p id="counts">(.*?)</p>', text).group(1)
    assert re.sub(r'<[^>]+>', '', counts) == '3 drives: OK 1 DEGRADED 0 INVALID 1 NOT READ 1'
    rows = table_with(text, 'drive')
    assert [r[0] for r in rows] == ['d1', 'd2', '../d3']
    assert [r[6] for r in rows] == ['OK', 'INVALID', 'NOT READ']
    assert rows[0][4:6] == ['0.03114', '0.00209'] and rows[2][1] == '-'
    assert rows[2][-1] == 'in/d3/ecs.csv: row 4, column t: not a number'
    assert '&lt;script&gt;' in text and '<script' not in text
    # d1 has a sub-folder: linked to its section, which links its own report; ../d3 is no plain name
    assert '<a href="#drive-0">d1</a>' in text and '<section id="drive-0">' in text
    assert '<a href="drives/d1/report.html">its own report</a>' in text
    assert 'drive-2' not in text and 'drive-1"' not in text
    assert 'class="badge lvl-invalid">INVALID' in text


@pytest.mark.parametrize('cell, message', [
    ({'alpha_hat': 'abc'}, r'line 2, column alpha_hat: \'abc\' is not a number'),
    ({'date': '01.12.2026'}, r'line 2, column date: \'01.12.2026\' is not an ISO 8601 date \(YYYY-MM-DD'),
    ({'date': '2026-13-01'}, r'line 2, column date: .* is not an ISO 8601 date'),
    ({'quality': 'great'}, r'line 2, column quality: \'great\' is none of ok, degraded, invalid'),
    ({'drive': ''}, r'line 2, column drive: empty'),
])
def test_fleet_csv_errors_name_line_and_column(tmp_path, cell, message):
    row = dict(FLEET_ROWS[0], **cell)
    folder = _fleet(tmp_path, [row])
    with pytest.raises(ReportError, match=r'fleet_summary\.csv: ' + message):
        build(folder)


def test_fleet_csv_missing_column_is_named(tmp_path):
    folder = tmp_path / 'fleet'
    folder.mkdir()
    (folder / 'fleet_summary.csv').write_text('drive,date,alpha_hat\nd1,,0.03\n')
    with pytest.raises(ReportError, match=r'fleet_summary\.csv: columns vehicle_id, input, .*, error missing '
                                          r'from the header'):
        build(folder)


def test_fleet_drive_with_a_broken_summary_is_flagged_not_fatal(tmp_path):
    folder = _fleet(tmp_path, FLEET_ROWS[:1])
    d = make_result(folder / 'drives' / 'd1', replay_summary(), pngs=())
    (d / 'summary.json').write_text('{')
    text = build(folder)
    assert re.search(r'<p class="warn">[^<]*drives/d1/summary\.json: not valid JSON', text)


# ------------------------------------------------------------------ the browser
from cdp import CHROMIUM, Chromium, page_problems  # noqa: E402

needs_chromium = pytest.mark.skipif(not Path(CHROMIUM).is_file(),
                                    reason=f'{CHROMIUM} absent (apt-get install chromium): no browser test')


@pytest.fixture(scope='module')
def real_replay(tmp_path_factory):
    """A real replay folder: an 8 s generated drive replayed (about 10 s; verdict degraded: a short drive)."""
    from backlash_estimator import replay
    from powertrain_sim import generate
    base = tmp_path_factory.mktemp('report')
    assert generate.main([str(base / 'drive'), '--seconds', '8', '--seed', '3', '--guess-alpha', '0.0145',
                          '--quiet']) == 0
    assert replay.main([str(base / 'drive'), '--out', str(base / 'replay'), '--quiet']) == 0
    return base / 'replay'


@pytest.fixture(scope='module')
def browser():
    with Chromium() as b:
        yield b


def test_report_of_a_real_replay(real_replay):
    s = json.loads((real_replay / 'summary.json').read_text())
    text, kind, images = report.build_report(real_replay)
    assert kind == 'replay' and images == len(list(real_replay.glob('*.png'))) == 5
    assert f'class="verdict lvl-{s["quality"]}"' in text
    # every check of the replay is a row of the table, with its level
    rows = table_with(text, 'check')
    assert [(r[0], r[1]) for r in rows] == [(c['gate'], c['level'].upper()) for c in s['quality_checks']]
    assert re.findall(r'<li>(.*?)</li>', text.split('</div>')[0].split('id="verdict"')[1]) == \
        [H.esc(r) for r in s['quality_reasons']]


@needs_chromium
def test_report_renders_in_chromium(real_replay, browser):
    out = real_replay / 'report.html'
    assert run_main(report.main, [str(real_replay)]) == 0
    page = browser.open_page()
    page.navigate(out.as_uri())
    n_png = len(list(real_replay.glob('*.png')))
    assert page_problems(page, expected_images=n_png) == []
    assert page.evaluate('document.images.length') == n_png == 5
    level = json.loads((real_replay / 'summary.json').read_text())['quality']
    colour = {'ok': 'rgb(30, 123, 52)', 'degraded': 'rgb(179, 98, 0)', 'invalid': 'rgb(176, 0, 32)'}[level]
    assert page.evaluate("getComputedStyle(document.getElementById('verdict')).backgroundColor") == colour
    shot = page.screenshot(ARTIFACTS / 'report_replay.png')
    from PIL import Image
    with Image.open(shot) as im:
        assert im.format == 'PNG' and im.width >= 800 and im.height >= 2000     # the whole page, figures included
        pixels = np.asarray(im.convert('RGB').resize((im.width // 8, im.height // 8))).reshape(-1, 3)
    assert shot.stat().st_size > 50_000
    share_not_white = float(np.mean(pixels.min(axis=1) < 235))
    assert share_not_white > 0.05, f'screenshot nearly blank ({100 * share_not_white:.1f} % not white)'
    assert len(np.unique(pixels, axis=0)) > 100


@needs_chromium
def test_checker_catches_broken_pages(tmp_path, browser):
    bad = tmp_path / 'bad.html'
    bad.write_text('<!DOCTYPE html><html><body><img src="data:image/png;base64,iVBORw0KGgoAAAA=">'
                   '<img src="missing.png"><script>console.error("oops"); throw new Error("boom")</script>'
                   '</body></html>')
    page = browser.open_page()
    page.navigate(bad.as_uri())
    problems = page_problems(page, expected_images=3)
    assert any(p.startswith('image 0 (data:image/png;base64,') and 'naturalWidth=0' in p for p in problems)
    assert any(p.startswith('image 1 (file://') for p in problems)
    assert '2 images on the page, expected 3' in problems
    assert 'console.error: oops' in problems
    assert any(p.startswith('exception: Error: boom') for p in problems)
    assert any('missing.png' in p for p in problems if p.startswith(('log ', 'resource fetched')))


@needs_chromium
def test_checker_catches_a_corrupt_image_and_a_smuggled_script_in_a_report(tmp_path, browser):
    folder = make_result(tmp_path / 'r', replay_summary(), pngs=('alpha.png', 'startup.png'))
    text = build(folder)
    # one embedded image cut short, and a script put in past the escaping: the CSP must stop it
    src = re.findall(r'data:image/png;base64,([^"]*)', text)[1]
    broken = text.replace(src, src[:40]).replace('</main>', '<script>document.title = "ran"</script></main>')
    (tmp_path / 'broken.html').write_text(broken)
    page = browser.open_page()
    page.navigate((tmp_path / 'broken.html').as_uri())
    problems = page_problems(page, expected_images=2)
    assert [p for p in problems if p.startswith('image ')] == [
        f'image 1 (data:image/png;base64,{src[:18]}...) not loaded: complete=True, naturalWidth=0']
    assert page.evaluate('document.title') != 'ran'
    assert any('Content Security Policy' in p for p in problems), problems
