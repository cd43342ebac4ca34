"""Open-loop optimal backlash traverse (thesis Paper II) from the command line.

    python -m backlash_controller.ocp --variant soft|jerk|no_oscillation --out FILE.json
           [--vehicle FILE] [--a-final A] [--with-delay] [--jerk-level J | --impact-speed W]
           [--plot PNG] [--csv FILE]

Solves the minimum-time traverse from the steady retardation of SPEC section
6 (a = -0.5 m/s^2 at 5 m/s, negative contact) to a = A (default 1.5 m/s^2)
on a coarse and then a fine collocation mesh (progress lines on stderr) and
writes:

- the JSON: the variant and settings, the SPEC section 5 figures that apply
  (t_enter, t_contact, traverse_time, time_to_contact, impact_speed,
  contact_jerk, rise_time, max_jerk; definitions in
  :mod:`backlash_controller.ocp.result`), total_time, response_time, the phase
  durations, the state at contact and at the end, IPOPT's status, iterations,
  solve_time_s, the meshes, the max collocation defect and the re-integration
  error, and the trajectory of the final mesh's collocation points as columns
  (``trajectory``: ~220 points, ~60 kB, small enough to keep in the JSON);
- ``--csv``: the same trajectory as CSV, with the derived columns;
- ``--plot``: the five panels of Paper II Fig. 2.

Everything is written whole or not at all, after the solve: temporary names
beside the targets, renamed at the end; a failure leaves earlier files
untouched.

Exit codes: 0 done; 2 bad input (option, vehicle file, or an infeasible
request - a_final beyond what T_m_max holds at steady state - named with its
numbers; nothing written); 1 IPOPT found no solution (its status printed;
nothing written).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import EXIT_INTERNAL, bounded_float, run_main
from backlash_common.outdir import check_file_target, write_files
from backlash_common.vehicle import load_vehicle, reference_vehicle_path

from .problem import JERK_ACCEPTED, VARIANTS
from .traverse import OcpSolverError, solve_traverse

__all__ = ['main']

A_FINAL = bounded_float('--a-final', 0, None, 'm/s^2', lo_open=True)
JERK = bounded_float('--jerk-level', 0, None, 'm/s^3', lo_open=True)
IMPACT = bounded_float('--impact-speed', 0, None, 'rad/s', lo_open=True)


def _progress(variant: str):
    def say(line: str) -> None:
        print(f'ocp {variant}: {line}', file=sys.stderr, flush=True)
    return say


def main(argv: Optional[Sequence[str]] = None) -> int:
    p = argparse.ArgumentParser(prog='python -m backlash_controller.ocp', description=__doc__.split('\n')[0])
    p.add_argument('--variant', required=True, choices=VARIANTS,
                   help='soft: contact at zero relative speed (Paper II Fig. 2); jerk: the Paper I jerk level at '
                        'contact (Fig. 3); no_oscillation: soft and ending in steady acceleration (Fig. 4)')
    p.add_argument('--vehicle', default=None, help='vehicle file (default: the reference car)')
    p.add_argument('--a-final', type=A_FINAL, default=1.5, help=f'final chassis acceleration ({A_FINAL.text})')
    p.add_argument('--with-delay', action='store_true',
                   help='add the engine delay L_e (a time shift of the request: the plant answers from L_e on)')
    g = p.add_mutually_exclusive_group()
    g.add_argument('--jerk-level', type=JERK, default=None,
                   help=f'--variant jerk: bound on da/dt just after contact ({JERK.text}; default {JERK_ACCEPTED:g})')
    g.add_argument('--impact-speed', type=IMPACT, default=None,
                   help=f'--variant jerk: bound on the impact speed instead of the jerk ({IMPACT.text})')
    p.add_argument('--out', required=True, help='JSON file to write (not a folder)')
    p.add_argument('--plot', default=None, help='PNG of the traverse (Paper II Fig. 2 panels)')
    p.add_argument('--csv', default=None, help='CSV of the trajectory (collocation points)')
    args = p.parse_args(argv)
    if args.variant != 'jerk' and (args.jerk_level is not None or args.impact_speed is not None):
        raise ValueError(f'--jerk-level and --impact-speed apply to --variant jerk only, not {args.variant}')
    targets = [('--out', check_file_target(args.out, '--out'))]
    for opt, val in (('--plot', args.plot), ('--csv', args.csv)):
        if val:
            targets.append((opt, check_file_target(val, opt)))
    seen = {}
    for opt, path in targets:
        key = path.resolve()
        if key in seen:
            raise ValueError(f'{opt} {path}: the same file as {seen[key]}')
        seen[key] = opt
    vehicle = load_vehicle(args.vehicle or reference_vehicle_path())
    try:
        res = solve_traverse(vehicle, args.variant, args.a_final, args.with_delay,
                             jerk_level=JERK_ACCEPTED if args.jerk_level is None else args.jerk_level,
                             impact_speed=args.impact_speed, progress=_progress(args.variant))
    except OcpSolverError as exc:
        print(f'error: {exc}', file=sys.stderr)
        return EXIT_INTERNAL
    summary = res.summary()
    summary['settings']['vehicle_file'] = str(args.vehicle) if args.vehicle else 'reference_car (default)'
    out = dict(targets)

    def write_json(tmp: Path) -> None:
        tmp.write_text(json.dumps(summary, indent=1) + '\n')

    def write_plot(tmp: Path) -> None:
        from .plot import plot_traverse
        plot_traverse(res, tmp)

    files = [(out['--out'], write_json)]
    if '--plot' in out:
        files.append((out['--plot'], write_plot))
    if '--csv' in out:
        files.append((out['--csv'], lambda tmp: tmp.write_text(res.csv_text())))
    write_files(files)
    f = res.figures
    print(f'ocp {args.variant}: gap {f["t_enter"]:.4f}-{f["t_contact"]:.4f} s (traverse {f["traverse_time"]:.4f} s, '
          f'impact {f["impact_speed"]:.3f} rad/s), a = {args.a_final:g} m/s^2 at {f["total_time"]:.4f} s; '
          f'IPOPT {res.status}, {res.solve_time_s:.2f} s, max defect {res.max_defect:.2g}; wrote '
          f'{", ".join(str(p) for p, _ in files)}')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
