"""Regenerate BENCHMARKS.md's tables from ``results/bench/*.json``: ``make bench-tables``.

    python -m powertrain_sim.bench_tables [--bench results/bench] [--file BENCHMARKS.md] [--check]

Every block of the file between ``<!-- bench:NAME -->`` and ``<!-- /bench:NAME -->`` is replaced by
the table of ``NAME.json`` (figure, value with its unit, target, PASS/MISS) and a line saying when and
on which machine it was measured; the prose around the blocks is left as it is. A block whose JSON is
missing is left untouched and named. ``--check`` writes nothing and exits 1 when a block would change
(the file is behind the JSON). The file is replaced whole (written beside it, renamed).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import run_main

__all__ = ['render_table', 'regenerate', 'main']

_BLOCK = re.compile(r'(<!-- bench:(?P<name>[a-z_]+) -->\n)(?P<body>.*?)(<!-- /bench:(?P=name) -->)', re.S)


def _value(v, unit: str) -> str:
    if v is None:
        return 'n/a'
    if isinstance(v, bool):
        text = str(v).lower()
    elif isinstance(v, float):
        text = f'{v:.4g}'
    else:
        text = str(v)
    return f'{text} {unit}'.strip() if unit else text


def render_table(res: dict) -> str:
    """The Markdown table of one benchmark result (its ``figures``) and the machine line."""
    rows = ['| figure | measured | target | verdict |', '|---|---|---|---|']
    for f in res.get('figures', []):
        ok = '' if f.get('ok') is None else ('PASS' if f['ok'] else '**MISS**')
        name = str(f['figure']).replace('|', '\\|')
        rows.append(f"| {name} | {_value(f.get('value'), f.get('unit') or '')} | "
                    f"{(f.get('target') or '—')} | {ok} |")
    m = res.get('machine') or {}
    rows.append('')
    rows.append(f"Generated from `results/bench/{res.get('benchmark', '?')}.json`, measured {m.get('date', '?')} "
                f"on {m.get('cpu', '?')} ({m.get('cores', '?')} cores), Python {m.get('python', '?')}.")
    return '\n'.join(rows) + '\n'


def regenerate(text: str, bench_dir: Path) -> tuple:
    """(new text, names regenerated, names without a JSON file)."""
    done, missing = [], []

    def sub(m: re.Match) -> str:
        name = m.group('name')
        path = bench_dir / f'{name}.json'
        if not path.is_file():
            missing.append(name)
            return m.group(0)
        try:
            res = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f'{path}: not a benchmark result ({exc})') from None
        done.append(name)
        return m.group(1) + render_table(res) + m.group(4)
    return _BLOCK.sub(sub, text), done, missing


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; 0 done (or up to date with --check), 1 --check found a stale block, 2 bad input."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.bench_tables', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('--bench', type=Path, default=Path('results/bench'), help='folder of the JSON results')
    p.add_argument('--file', type=Path, default=Path('BENCHMARKS.md'), help='the Markdown file to update')
    p.add_argument('--check', action='store_true', help='write nothing; exit 1 if a table is out of date')
    args = p.parse_args(argv)
    if not args.file.is_file():
        raise ValueError(f'--file {args.file}: no such file')
    if not args.bench.is_dir():
        raise ValueError(f'--bench {args.bench}: no such folder (run make bench first)')
    text = args.file.read_text()
    new, done, missing = regenerate(text, args.bench)
    if not done and not missing:
        raise ValueError(f'{args.file}: no <!-- bench:NAME --> ... <!-- /bench:NAME --> block')
    if missing:
        print(f'bench_tables: no JSON for {", ".join(missing)} in {args.bench}: left as they are', file=sys.stderr)
    if args.check:
        stale = new != text
        print(f'bench_tables: {args.file} is {"out of date" if stale else "up to date"} ({", ".join(done)})')
        return 1 if stale else 0
    tmp = args.file.with_name(args.file.name + '.part')
    tmp.write_text(new)
    tmp.replace(args.file)
    print(f'bench_tables: {args.file}: regenerated {", ".join(done) or "nothing"}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
