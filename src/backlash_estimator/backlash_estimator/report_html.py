"""HTML building blocks of the self-contained report (:mod:`.report`).

Plain string building, no template engine. Every value that comes from a
result folder is untrusted: it is escaped (:func:`esc`) unless it is an
:class:`Html` fragment built here. The page carries no script, its CSS is
inline and its images are ``data:image/png;base64`` URIs; a
Content-Security-Policy forbids anything else (no network, no file).
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Iterable, Optional, Sequence

__all__ = ['Html', 'esc', 'num', 'qty', 'pct', 'badge', 'verdict_block', 'table', 'kv_table', 'section',
           'figure', 'page', 'GENERATOR', 'PNG_SIGNATURE', 'LEVELS']

#: ``<meta name="generator">`` of every report: marks a file this tool may overwrite
GENERATOR = 'backlash_estimator.report'
PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
LEVELS = ('ok', 'degraded', 'invalid')

CSS = """
:root { --ok: #1e7b34; --degraded: #b36200; --invalid: #b00020; --grey: #5f6368; }
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto;
       max-width: 1200px; padding: 0 1em; color: #202124; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
header dl { display: grid; grid-template-columns: max-content auto; gap: 0.1em 1em; margin: 0.5em 0; }
header dt { font-weight: 600; } header dd { margin: 0; font-family: ui-monospace, monospace; }
table { border-collapse: collapse; margin: 0.6em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.55em; text-align: left; vertical-align: top; }
th { background: #f1f3f4; } td.n { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
caption { text-align: left; font-weight: 600; padding: 0.2em 0; }
.badge { display: inline-block; padding: 0.05em 0.5em; border-radius: 0.3em; color: #fff; font-weight: 700;
         background: var(--grey); }
.lvl-ok { background: var(--ok); } .lvl-degraded { background: var(--degraded); }
.lvl-invalid { background: var(--invalid); }
.verdict { color: #fff; padding: 0.8em 1.2em; border-radius: 0.4em; margin: 1em 0; }
.verdict .word { font-size: 1.8em; font-weight: 800; letter-spacing: 0.05em; }
.verdict ul { margin: 0.4em 0 0 0; }
.alpha { font-size: 1.4em; } .warn { color: var(--invalid); font-weight: 600; } .muted { color: var(--grey); }
figure { margin: 1em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: var(--grey); }
@media print {
  body { max-width: none; margin: 0; font-size: 10pt; }
  * { -webkit-print-color-adjust: exact; print-color-adjust: exact; }
  table { page-break-inside: auto; width: 100%; } thead { display: table-header-group; }
  tr, figure, .verdict { page-break-inside: avoid; break-inside: avoid; }
  h2 { page-break-after: avoid; break-after: avoid; } a { color: inherit; text-decoration: none; }
}
"""

#: no script, no network, no file: only inline style and data: images
CSP = "default-src 'none'; img-src data:; style-src 'unsafe-inline'"


class Html(str):
    """An HTML fragment built here (not escaped again)."""


def esc(value) -> Html:
    """``value`` as escaped text (an :class:`Html` fragment passes unchanged)."""
    if isinstance(value, Html):
        return value
    return Html(html.escape(str(value), quote=True))


def num(value, digits: int = 4, missing: str = '-') -> Html:
    """A number to ``digits`` significant digits; ``missing`` for None; anything else as escaped text.

    Integers stay integers, booleans are ``yes``/``no``; a list or mapping
    (not a number, a malformed summary) is shown as compact JSON.
    """
    if value is None:
        return esc(missing)
    if isinstance(value, bool):
        return esc('yes' if value else 'no')
    if isinstance(value, int):
        return esc(str(value))
    if isinstance(value, float):
        if not math.isfinite(value):
            return esc(str(value))
        return esc(f'{value:.{digits}g}')
    if isinstance(value, (list, dict)):
        return esc(json.dumps(value, default=str)[:300])
    return esc(value)


def pct(value, digits: int = 3) -> Html:
    """A fraction (-) as a percentage (``0.0045`` -> ``0.45 %``)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return Html(num(100.0 * value, digits) + ' %')
    return num(value)


def qty(value, unit: Optional[str] = '', digits: int = 4) -> Html:
    """A number with its unit; a unit ``-`` (or ``- (relative...)``) gives a percentage, ``s`` below 1 s ms."""
    unit = (unit or '').strip()
    real = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not real:
        return num(value, digits)
    if unit.startswith('- (relative'):
        return pct(value, digits)
    if unit == 's' and isinstance(value, float) and abs(value) < 1.0:
        return Html(num(1e3 * value, digits) + ' ms')
    return Html(num(value, digits) + (' ' + esc(unit) if unit and unit != '-' else ''))


def badge(level, text: Optional[str] = None) -> Html:
    """A coloured word: ok green, degraded amber, invalid red, anything else grey."""
    cls = f' lvl-{level}' if level in LEVELS else ''
    return Html(f'<span class="badge{cls}">{esc(text if text is not None else str(level).upper())}</span>')


#: what each verdict means for the user
VERDICT_WORDS = {'ok': 'the estimate can be used', 'degraded': 'the estimate can be used with care (see the reasons)',
                 'invalid': 'the estimate must not be used'}


def verdict_block(level: str, reasons: Sequence, words: Optional[str] = None, anchor: Optional[str] = 'verdict',
                  none_text: str = 'every quality check passed', word: Optional[str] = None) -> Html:
    """The verdict, large and coloured (``word``, default the level), with its reasons as a list."""
    ident = f' id="{esc(anchor)}"' if anchor else ''
    cls = f'lvl-{level}' if level in LEVELS else ''
    words = VERDICT_WORDS.get(level, '') if words is None else words
    items = ''.join(f'<li>{esc(r)}</li>' for r in reasons)
    detail = f'<ul>{items}</ul>' if items else f'<div>{esc(none_text)}</div>'
    return Html(f'<div{ident} class="verdict {cls}"><span class="word">{esc(word or str(level).upper())}</span>'
                f'{" &mdash; " + esc(words) if words else ""}{detail}</div>\n')


def table(headers: Sequence, rows: Iterable[Sequence], caption: Optional[str] = None,
          numeric: Sequence[int] = ()) -> Html:
    """A table; cells are escaped unless :class:`Html`; column indices in ``numeric`` align right."""
    head = ''.join(f'<th scope="col">{esc(h)}</th>' for h in headers)
    body = []
    for row in rows:
        cells = ''.join(f'<td class="n">{esc(c)}</td>' if j in numeric else f'<td>{esc(c)}</td>'
                        for j, c in enumerate(row))
        body.append(f'<tr>{cells}</tr>')
    cap = f'<caption>{esc(caption)}</caption>' if caption else ''
    return Html(f'<table>{cap}<thead><tr>{head}</tr></thead><tbody>{"".join(body)}</tbody></table>\n')


def kv_table(rows: Iterable[Sequence], caption: Optional[str] = None) -> Html:
    """A two-column table (label, value); rows whose value is None are left out."""
    rows = [(k, v) for k, v in rows if v is not None]
    if not rows:
        return Html('')
    body = ''.join(f'<tr><th scope="row">{esc(k)}</th><td>{esc(v)}</td></tr>' for k, v in rows)
    cap = f'<caption>{esc(caption)}</caption>' if caption else ''
    return Html(f'<table>{cap}<tbody>{body}</tbody></table>\n')


def section(title: str, body: str, anchor: Optional[str] = None) -> Html:
    """``<section>`` with an ``<h2>`` title (``anchor``: its id, safe characters only)."""
    ident = f' id="{esc(anchor)}"' if anchor else ''
    return Html(f'<section{ident}><h2>{esc(title)}</h2>\n{body}</section>\n')


def figure(path: Path, caption: str) -> tuple:
    """A PNG embedded as a ``data:`` URI with its caption: (html, embedded?).

    A file that is not a PNG (no PNG signature) or cannot be read is not
    embedded: a warning naming it stands in its place.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        return Html(f'<p class="warn">{esc(path.name)}: cannot be read ({esc(exc.strerror or exc)}): '
                    'not shown</p>\n'), False
    if not data.startswith(PNG_SIGNATURE):
        return Html(f'<p class="warn">{esc(path.name)}: not a PNG image ({len(data)} bytes without the PNG '
                    'signature): not shown</p>\n'), False
    uri = 'data:image/png;base64,' + base64.b64encode(data).decode('ascii')
    return Html(f'<figure><img src="{uri}" alt="{esc(path.name)}">'
                f'<figcaption><b>{esc(path.name)}</b>: {esc(caption)}</figcaption></figure>\n'), True


def page(title: str, header: Sequence, body: str) -> str:
    """The whole document: ``<h1>`` title, a definition list of (label, value) and the body."""
    items = ''.join(f'<dt>{esc(k)}</dt><dd>{esc(v)}</dd>' for k, v in header)
    return ('<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">\n'
            f'<meta http-equiv="Content-Security-Policy" content="{CSP}">\n'
            f'<meta name="generator" content="{GENERATOR}">\n'
            '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f'<title>{esc(title)}</title>\n<style>{CSS}</style></head>\n<body>\n'
            f'<header><h1>{esc(title)}</h1><dl>{items}</dl></header>\n<main>\n{body}</main>\n</body></html>\n')
