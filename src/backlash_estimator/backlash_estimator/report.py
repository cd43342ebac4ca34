"""Self-contained HTML report of a result folder, to open or e-mail.

    python -m backlash_estimator.report RESULTS_DIR [--out FILE] [--force]

RESULTS_DIR is one of (the kind is told from its files):

- a **replay** folder (``python -m backlash_estimator.replay INPUT --out DIR``):
  ``summary.json`` with ``quality_checks``; the report shows the verdict
  (ok green, degraded amber, invalid red) with its reasons, alpha_hat with
  its uncertainty, every quality check, the estimation metrics (with
  truth), the input and decode, and every PNG;
- a **control run** (``make demo``, ``make hil``): ``summary.json`` with
  ``manoeuvres``; the per-manoeuvre table, the per-drive totals and, for
  HIL, the real-time figures and the agreement with the lockstep reference;
- a **fleet batch**: ``fleet_summary.csv`` (one row per drive),
  ``alpha_trend.png`` and ``drives/<drive>/`` replay folders; the per-drive
  table, the counts per verdict, the trend and a short section per drive.

The report is one HTML file (default ``RESULTS_DIR/report.html``): CSS
inline, every PNG embedded as a ``data:image/png;base64`` URI, no script, no
network, no other file. It is written to ``FILE.part`` and renamed, so a
half-written report never exists; a FILE that this tool did not write is
refused unless ``--force``. Every string read from the folder is escaped.

Exit codes: 0 written (whatever the verdict it reports); 2 bad input (not a
folder, not a result folder, a missing or malformed ``summary.json`` or
``fleet_summary.csv``: the file, key or line is named; nothing written);
1 internal error.
"""
from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import run_main
from backlash_common.outdir import atomic_write

from . import report_html as H
from .report_input import ReportError, load_summary, read_fleet, read_marker, validate_control, validate_replay
from .report_control import build_control
from .report_kinds import build_fleet, build_replay

__all__ = ['detect_kind', 'build_report', 'check_out', 'main', 'cli', 'ReportError', 'PACKAGES']

FLEET_CSV = 'fleet_summary.csv'
#: packages whose versions the header shows
PACKAGES = ('backlash_common', 'backlash_msgs', 'powertrain_sim', 'backlash_estimator', 'backlash_controller')
KIND_TEXT = {'replay': 'replay of a recorded drive (backlash_estimator.replay)',
             'demo': 'closed-loop control run (backlash_controller.demo)',
             'hil': 'closed-loop control run on CAN (backlash_controller.hil)',
             'fleet': 'fleet batch of replayed drives'}


def detect_kind(folder: Path) -> tuple:
    """The kind of a result folder and its summary: (``'replay' | 'demo' | 'hil' | 'fleet'``, dict or None).

    Raises
    ------
    FileNotFoundError, NotADirectoryError
        ``folder`` does not exist or is not a folder.
    ReportError
        No summary.json / fleet_summary.csv, a malformed summary.json, or a
        summary of no known kind (the message names the file and key).
    """
    folder = Path(folder)
    if not folder.exists():
        raise FileNotFoundError(f'{folder}: no such folder (RESULTS_DIR is a result folder)')
    if not folder.is_dir():
        raise NotADirectoryError(f'{folder}: not a folder (RESULTS_DIR is a result folder, e.g. the --out '
                                 'of replay or demo)')
    if (folder / FLEET_CSV).is_file():
        return 'fleet', None
    path = folder / 'summary.json'
    if not path.is_file():
        raise ReportError(f'{folder}: not a result folder the report knows: no summary.json (replay, demo, '
                          f'hil) and no {FLEET_CSV} (fleet batch)')
    summary = load_summary(path)
    if 'manoeuvres' in summary:
        hil = 'agreement' in summary or 'bus' in summary or read_marker(folder).get('command') == 'hil'
        return ('hil' if hil else 'demo'), summary
    if 'quality_checks' in summary or 'quality' in summary:
        return 'replay', summary
    raise ReportError(f'{path}: neither key "quality_checks" (a replay) nor key "manoeuvres" (demo, hil): '
                      'not a summary the report knows')


def package_versions() -> str:
    """``name version`` of each backlash package (``not installed`` when it is not)."""
    from importlib import metadata
    out = []
    for name in PACKAGES:
        try:
            out.append(f'{name} {metadata.version(name)}')
        except metadata.PackageNotFoundError:
            out.append(f'{name} not installed')
    return ', '.join(out)


def build_report(folder: Path, out: Optional[Path] = None) -> tuple:
    """The report of ``folder`` as text: (html, kind, images embedded).

    ``out`` (the file the report will be) makes the links to the drives'
    own reports of a fleet batch relative to it.
    """
    folder = Path(folder)
    kind, summary = detect_kind(folder)
    out = Path(out) if out is not None else folder / 'report.html'
    if kind == 'replay':
        validate_replay(summary, folder / 'summary.json')
        body, images = build_replay(folder, summary)
    elif kind in ('demo', 'hil'):
        validate_control(summary, folder / 'summary.json')
        body, images = build_control(folder, summary)
    else:
        body, images = build_fleet(folder, read_fleet(folder / FLEET_CSV), out)
    marker = read_marker(folder)
    written = ' '.join(str(x) for x in (marker.get('command'), marker.get('written_utc')) if x)
    header = [('tool', 'python -m backlash_estimator.report'), ('results', str(folder.resolve())),
              ('kind', KIND_TEXT[kind]),
              ('generated (UTC)', datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')),
              ('packages', package_versions())]
    if written:
        header.append(('results written by', written))
    title = f'backlash {kind} report: {folder.resolve().name}'
    return H.page(title, header, body), kind, images


def _is_ours(path: Path) -> bool:
    try:
        with open(path, 'rb') as f:
            head = f.read(4096)
    except OSError:
        return False
    return f'<meta name="generator" content="{H.GENERATOR}">'.encode() in head


def check_out(out: Path, force: bool) -> Path:
    """Refuse an output that is a folder, or a file this tool did not write (without ``force``)."""
    if out.is_dir():
        raise ReportError(f'--out {out}: is a folder; give the report file (e.g. {out / "report.html"})')
    if out.exists() and not force and not _is_ours(out):
        raise ReportError(f'--out {out}: exists and is not a report this tool wrote; choose another file or '
                          'pass --force to replace it')
    if out.parent.exists() and not out.parent.is_dir():
        raise ReportError(f'--out {out}: parent {out.parent} is not a folder')
    return out


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m backlash_estimator.report', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('results_dir', type=Path, metavar='RESULTS_DIR',
                   help='a replay, demo, hil or fleet result folder')
    p.add_argument('--out', type=Path, default=None, help='the HTML file (default RESULTS_DIR/report.html)')
    p.add_argument('--force', action='store_true', help='replace --out even if this tool did not write it')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    out = check_out(args.out if args.out is not None else args.results_dir / 'report.html', args.force)
    text, kind, images = build_report(args.results_dir, out)
    atomic_write(out, text)
    print(f'wrote {out}: {kind} report, {images} images embedded, {len(text.encode()) / 1024:.0f} KiB')
    return 0


def cli() -> None:
    """Console script ``report``: :func:`main` with the exit codes of :func:`backlash_common.cli.run_main`."""
    sys.exit(run_main(main))


if __name__ == '__main__':
    cli()
