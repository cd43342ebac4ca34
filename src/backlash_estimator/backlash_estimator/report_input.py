"""Reading and checking the result folders of :mod:`.report`.

The summaries are untrusted input: the keys the layout rests on are checked
(:func:`validate_replay`, :func:`validate_control`, :func:`read_fleet`; a
bad one raises :class:`ReportError` naming the file and key or line). Every
other value is shown through :func:`.report_html.num`, which shows a number
as a number and anything else as escaped text.
"""
from __future__ import annotations

import csv
import datetime
import io
import json
import re
from pathlib import Path

from .report_html import LEVELS

__all__ = ['ReportError', 'load_summary', 'validate_replay', 'validate_control', 'read_fleet', 'read_marker',
           'FLEET_COLUMNS', 'FLEET_QUALITY']

FLEET_COLUMNS = ('drive', 'vehicle_id', 'date', 'input', 'input_kind', 'alpha_hat', 'alpha_sigma', 'quality',
                 'quality_reasons', 'traverses', 'duration_s', 'wall_s', 'error')
#: number columns (``alpha_true``: optional, written by the batch when a drive has a truth)
_FLEET_NUMBERS = ('alpha_hat', 'alpha_sigma', 'traverses', 'duration_s', 'wall_s', 'alpha_true')
#: ``quality`` of a fleet row: a replay verdict, ``error`` (the drive could not be read) or empty
FLEET_QUALITY = LEVELS + ('error',)
_ISO = re.compile(r'\d{4}-\d{2}-\d{2}([T ]\d{2}:\d{2}(:\d{2}(\.\d+)?)?)?')
_NUMBER = (int, float)


class ReportError(ValueError):
    """A result folder the report cannot read (the message names the file, key or line)."""


def load_summary(path: Path) -> dict:
    """A summary.json as a dict; a missing, non-UTF-8 or invalid file, or a non-object, raises ReportError."""
    try:
        text = Path(path).read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ReportError(f'{path}: missing') from None
    except UnicodeDecodeError as exc:
        raise ReportError(f'{path}: not UTF-8 text (byte {exc.start})') from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ReportError(f'{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}') from None
    if not isinstance(data, dict):
        raise ReportError(f'{path}: expected a JSON object at the top, got {type(data).__name__}')
    return data


def read_marker(folder: Path) -> dict:
    """The result marker of a folder (command, written_utc, argv); {} when absent or unreadable."""
    from backlash_common.outdir import MARKER
    try:
        data = json.loads((Path(folder) / MARKER).read_text(encoding='utf-8'))
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def _what(types) -> str:
    names = {dict: 'an object', list: 'a list', str: 'a string', int: 'a number', float: 'a number',
             type(None): 'null'}
    return ' or '.join(dict.fromkeys(names[t] for t in types))


def _need(d: dict, key: str, types: tuple, path: Path, name: str = '', required: bool = True):
    """``d[key]`` checked to be of ``types`` (bool is no number); the error names ``path`` and the key."""
    name = name or key
    if key not in d:
        if required:
            raise ReportError(f'{path}: key "{name}" missing')
        return None
    v = d[key]
    if not isinstance(v, types) or (isinstance(v, bool) and bool not in types):
        shown = json.dumps(v, default=str)
        shown = shown if len(shown) <= 60 else shown[:57] + '...'
        raise ReportError(f'{path}: key "{name}": expected {_what(types)}, got {shown}')
    return v


def _need_level(d: dict, key: str, path: Path, name: str = '') -> str:
    v = _need(d, key, (str,), path, name)
    if v not in LEVELS:
        raise ReportError(f'{path}: key "{name or key}": expected one of {", ".join(LEVELS)}, got {json.dumps(v)}')
    return v


def validate_replay(s: dict, path: Path) -> None:
    """Check the keys of a replay summary the report rests on (ReportError naming the key)."""
    _need_level(s, 'quality', path)
    for j, r in enumerate(_need(s, 'quality_reasons', (list,), path)):
        _need({'r': r}, 'r', (str,), path, f'quality_reasons[{j}]')
    for j, c in enumerate(_need(s, 'quality_checks', (list,), path)):
        where = f'quality_checks[{j}]'
        _need({'c': c}, 'c', (dict,), path, where)
        _need(c, 'gate', (str,), path, where + '.gate')
        _need_level(c, 'level', path, where + '.level')
        _need(c, 'text', (str,), path, where + '.text')
        _need(c, 'value', _NUMBER + (type(None),), path, where + '.value', required=False)
    _need(s, 'alpha_uncertainty', (dict,), path)
    _need(s, 'alpha_hat', _NUMBER + (type(None),), path, required=False)
    for key in ('units', 'can_log', 'ecs_sync', 'decoder_counters', 'time_spans_s'):
        _need(s, key, (dict, type(None)), path, required=False)


def validate_control(s: dict, path: Path) -> None:
    """Check the keys of a demo / hil summary the report rests on."""
    for j, r in enumerate(_need(s, 'manoeuvres', (list,), path)):
        _need({'r': r}, 'r', (dict,), path, f'manoeuvres[{j}]')
        _need(r, 'k', (int,), path, f'manoeuvres[{j}].k')
        _need(r, 'kind', (str,), path, f'manoeuvres[{j}].kind')
    for key in ('totals', 'realtime', 'agreement', 'bus', 'reference'):
        _need(s, key, (dict, type(None)), path, required=False)
    agree = s.get('agreement') or {}
    _need(agree, 'manoeuvres_outside', (list,), path, 'agreement.manoeuvres_outside', required=False)


def read_fleet(path: Path) -> list:
    """The rows of a fleet_summary.csv (numbers as float, empty as None), checked line by line.

    Columns :data:`FLEET_COLUMNS` (``backlash_estimator.batch``), ``alpha_true``
    optional; ``date`` ISO 8601 (``YYYY-MM-DD``, or with a time) or empty.
    """
    try:
        text = Path(path).read_text(encoding='utf-8')
    except UnicodeDecodeError as exc:
        raise ReportError(f'{path}: not UTF-8 text (byte {exc.start})') from None
    reader = csv.DictReader(io.StringIO(text))
    missing = [c for c in FLEET_COLUMNS if c not in (reader.fieldnames or [])]
    if missing:
        raise ReportError(f'{path}: column{"s" * (len(missing) > 1)} {", ".join(missing)} missing from the header '
                          f'(expected {", ".join(FLEET_COLUMNS)})')
    rows = []
    for rec in reader:
        where = f'{path}: line {reader.line_num}'
        if None in rec:
            raise ReportError(f'{where}: more fields than the header has columns')
        row = {k: (v or '').strip() for k, v in rec.items()}
        for c in _FLEET_NUMBERS:
            if row.get(c, '') == '':
                row[c] = None
                continue
            try:
                row[c] = float(row[c])
            except ValueError:
                raise ReportError(f'{where}, column {c}: {row[c]!r} is not a number') from None
        if not row['drive']:
            raise ReportError(f'{where}, column drive: empty')
        if row['quality'] not in FLEET_QUALITY + ('',):
            raise ReportError(f'{where}, column quality: {row["quality"]!r} is none of {", ".join(FLEET_QUALITY)} '
                              '(error: the drive could not be read)')
        if row['date']:
            try:
                ok = _ISO.fullmatch(row['date']) and datetime.datetime.fromisoformat(row['date'])
            except ValueError:
                ok = False
            if not ok:
                raise ReportError(f'{where}, column date: {row["date"]!r} is not an ISO 8601 date (YYYY-MM-DD, '
                                  'or with a time YYYY-MM-DDTHH:MM:SS)')
        rows.append(row)
    return rows
