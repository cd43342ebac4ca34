"""Generate a fleet of drives whose backlash grows with wear (thesis chapter 5: component wear).

Example::

    python -m powertrain_sim.fleet data/fleet --vehicles 4 --drives 6 --seconds 20 --seed 1

writes, for every vehicle ``vehNNN`` and each of its drives, a raw pulse data
set (SPEC section 3, made by :func:`powertrain_sim.generate.main`, the same
path as ``python -m powertrain_sim.generate``) with a ``drive.yaml``
(:mod:`backlash_common.drive_meta`: ``vehicle_id``, ``date``, ``alpha_true``,
``odometer_km``)::

    OUT/fleet.yaml                      the vehicles, their wear parameters, the drives
    OUT/veh001/2025-01-19_1/            data set + drive.yaml
    OUT/veh001/2025-05-02_2/ ...

Wear model (documented in ``fleet.yaml`` too)
---------------------------------------------
Vehicle ``i`` has its own initial half gap and wear rate, and its backlash
grows linearly in calendar time::

    alpha0_i   = alpha_ref * (1 + spread * clip(z_i, -2, 2)),   z_i ~ N(0, 1)
    rate_i     = growth * u_i,                                  u_i ~ U(0.5, 1.5)   (rad/year)
    alpha_true = alpha0_i + rate_i * days / 365.25

``alpha_ref`` is the vehicle file's alpha (the reference car's 0.029 rad),
``days`` the drive's day after ``--start-date``. Drive ``j`` (0-based) of
``M`` falls on a random day of the ``j``-th of ``M`` equal bins of
``--span-days``, so the dates (and with them alpha_true) increase strictly
when ``--span-days`` >= ``M``. The odometer runs at a per-vehicle
``km_per_day`` ~ U(20, 80) from ``odometer0`` ~ U(0, 20000) km. Each drive is
the ``estimation_drive`` scenario with its own seed (from ``--seed``, the
vehicle and the drive number); the ``vehicle.yaml`` of every drive is the
vehicle file (its alpha the estimator's initial guess, the nominal value).

The same arguments give byte-identical data sets, ``drive.yaml`` and
``fleet.yaml`` (the ``.backlash-result.json`` markers hold the time
written). ``OUT`` is written whole or not at all (a temporary folder beside
it, renamed at the end); a folder that no backlash command wrote is
refused unless ``--force``.
"""
from __future__ import annotations

import argparse
import datetime
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import Progress, bounded_float, bounded_int, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import ResultDir, check_target

single_threaded_blas()

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from backlash_common.drive_meta import ALPHA_RANGE, DRIVE_META_FILE, DriveMeta, drive_meta_text  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402

from . import generate  # noqa: E402

__all__ = ['plan_fleet', 'main', 'cli', 'FLEET_FILE']

#: the fleet's index file in OUT
FLEET_FILE = 'fleet.yaml'
DAYS_PER_YEAR = 365.25

VEHICLES = bounded_int('--vehicles', 1, 1000)
DRIVES = bounded_int('--drives', 1, 1000)
SECONDS = bounded_float('--seconds', 5, 3600, 's')
GROWTH = bounded_float('--growth', 0, 0.1, 'rad/year')
SPREAD = bounded_float('--spread', 0, 0.4)
SPAN_DAYS = bounded_int('--span-days', 0, 3650, 'days')
TOOTH_ERROR = bounded_float('--tooth-error', 0, 0.01, 'rad')


def _date_arg(text: str) -> datetime.date:
    try:
        d = datetime.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'--start-date must be an ISO 8601 date YYYY-MM-DD, got {text!r}') from None
    if not 1990 <= d.year <= 2090:
        raise argparse.ArgumentTypeError(f'--start-date: year {d.year} outside [1990, 2090]')
    return d


def plan_fleet(vehicles: int, drives: int, seed: int, alpha_ref: float, growth: float = 0.005,
               spread: float = 0.10, span_days: int = 365,
               start_date: datetime.date = datetime.date(2025, 1, 1)) -> list:
    """The vehicles, their wear parameters and their drives (no simulation).

    Parameters
    ----------
    vehicles, drives : int
        Number of vehicles and of drives per vehicle.
    seed : int
        Seed of everything random (wear parameters, dates, drive seeds).
    alpha_ref : float
        Nominal half gap (rad) the vehicles spread around.
    growth : float
        Mean wear rate (rad/year).
    spread : float
        Relative std (-) of the vehicles' initial half gap.
    span_days : int
        Days the drives of a vehicle spread over.
    start_date : datetime.date
        Day 0.

    Returns
    -------
    list of dict
        Per vehicle: ``vehicle_id``, ``alpha0`` (rad), ``rate_rad_per_year``,
        ``odometer0_km``, ``km_per_day`` and ``drives`` (each ``path``,
        ``date``, ``day``, ``alpha_true`` (rad), ``odometer_km``, ``seed``).

    Raises
    ------
    ValueError
        A drive's alpha_true would leave (0, 0.5] rad (naming the options).
    """
    out = []
    width = span_days / drives
    for i in range(vehicles):
        rng = np.random.default_rng([seed, i, 0xF1EE7])
        z = float(np.clip(rng.standard_normal(), -2.0, 2.0))
        alpha0 = alpha_ref * (1.0 + spread * z)
        rate = growth * float(rng.uniform(0.5, 1.5))
        odo0 = round(float(rng.uniform(0.0, 20000.0)), 1)
        km_day = round(float(rng.uniform(20.0, 80.0)), 2)
        vid = f'veh{i + 1:03d}'
        rows = []
        for j in range(drives):
            day = int(np.floor(j * width + float(rng.uniform(0.0, 1.0)) * width))
            day = min(day, span_days)
            date = start_date + datetime.timedelta(days=day)
            alpha = alpha0 + rate * day / DAYS_PER_YEAR
            if not ALPHA_RANGE[0] < alpha <= ALPHA_RANGE[1]:
                raise ValueError(f'{vid} drive {j + 1}: alpha_true {alpha:.4g} rad leaves (0, 0.5] rad; '
                                 'lower --growth, --span-days or --spread')
            dseed = int(np.random.SeedSequence([seed, i, j]).generate_state(1)[0])
            rows.append({'path': f'{vid}/{date.isoformat()}_{j + 1}', 'date': date.isoformat(), 'day': day,
                         'alpha_true': float(alpha), 'odometer_km': round(odo0 + km_day * day, 1),
                         'seed': dseed})
        out.append({'vehicle_id': vid, 'alpha0': float(alpha0), 'rate_rad_per_year': rate,
                    'odometer0_km': odo0, 'km_per_day': km_day, 'drives': rows})
    return out


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.fleet', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('out', type=Path, metavar='OUT', help='fleet folder to write (replaced as a whole)')
    p.add_argument('--vehicles', type=VEHICLES, default=2, help=f'number of vehicles ({VEHICLES.text}; default 2)')
    p.add_argument('--drives', type=DRIVES, default=3, help=f'drives per vehicle ({DRIVES.text}; default 3)')
    p.add_argument('--seconds', type=SECONDS, default=20.0,
                   help=f'length of each drive ({SECONDS.text}; default 20 s of estimation_drive)')
    p.add_argument('--seed', type=seed_int(), default=0, help='seed of the fleet (an integer within [0, 2^32-1])')
    p.add_argument('--growth', type=GROWTH, default=0.005,
                   help=f'mean wear rate of alpha ({GROWTH.text}; default 0.005, about 17 %% of 0.029 rad a year)')
    p.add_argument('--spread', type=SPREAD, default=0.10,
                   help=f'relative std of the vehicles\' initial alpha ({SPREAD.text}; default 0.10)')
    p.add_argument('--span-days', type=SPAN_DAYS, default=365,
                   help=f'days the drives of a vehicle spread over ({SPAN_DAYS.text}; default 365)')
    p.add_argument('--start-date', type=_date_arg, default=datetime.date(2025, 1, 1),
                   help='day 0 of the wear model, YYYY-MM-DD (default 2025-01-01)')
    p.add_argument('--tooth-error', type=TOOTH_ERROR, default=0.0015,
                   help=f'per-tooth position error std of the wheel sensor ({TOOTH_ERROR.text}; default 0.0015; '
                        'the engine\'s is a third of it)')
    p.add_argument('--vehicle', type=Path, default=None, help='vehicle parameter file (default: reference car)')
    p.add_argument('--force', action='store_true',
                   help='replace OUT even if it is a non-empty folder no backlash command wrote')
    p.add_argument('--quiet', action='store_true', help='no progress output')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    check_target(args.out, args.force, 'OUT')
    vehicle_path = args.vehicle or reference_vehicle_path()
    nominal = load_vehicle(vehicle_path)
    plan = plan_fleet(args.vehicles, args.drives, args.seed, nominal.alpha, args.growth, args.spread,
                      args.span_days, args.start_date)
    total = args.vehicles * args.drives
    prog = None if args.quiet else Progress(total, 'generating', unit='drives')
    if not args.quiet:
        print(f'fleet: {args.vehicles} vehicles x {args.drives} drives of {args.seconds:g} s into {args.out} ...',
              file=sys.stderr, flush=True)
    done = 0
    with ResultDir(args.out, command='fleet', force=args.force, option='OUT') as tmp:
        for veh in plan:
            for d in veh['drives']:
                folder = tmp / d['path']
                argv_gen = [str(folder), '--scenario', 'estimation_drive', '--seconds', repr(args.seconds),
                            '--seed', str(d['seed']), '--alpha', repr(d['alpha_true']),
                            '--tooth-error', repr(args.tooth_error), '--vehicle', str(vehicle_path), '--quiet']
                if generate.main(argv_gen) != 0:
                    raise RuntimeError(f'generating {d["path"]} failed')
                meta = DriveMeta(veh['vehicle_id'], datetime.date.fromisoformat(d['date']), d['alpha_true'],
                                 d['odometer_km'])
                (folder / DRIVE_META_FILE).write_text(drive_meta_text(meta))
                done += 1
                if prog is not None:
                    prog(done)
        index = {
            'generator': 'powertrain_sim.fleet', 'seed': args.seed, 'scenario': 'estimation_drive',
            'seconds': args.seconds, 'tooth_error': args.tooth_error, 'vehicle_file': str(vehicle_path),
            'start_date': args.start_date.isoformat(), 'span_days': args.span_days,
            'wear_model': {
                'alpha_true': 'alpha0 + rate_rad_per_year * day / 365.25 (linear in calendar time)',
                'alpha0': 'alpha_ref * (1 + spread * clip(z, -2, 2)), z ~ N(0, 1)',
                'rate_rad_per_year': 'growth * u, u ~ U(0.5, 1.5)',
                'alpha_ref': nominal.alpha, 'spread': args.spread, 'growth_rad_per_year': args.growth},
            'vehicles': plan,
        }
        (tmp / FLEET_FILE).write_text(yaml.safe_dump(index, sort_keys=False))
    if not args.quiet:
        print(f'wrote {args.out}: {total} drives of {args.vehicles} vehicles, {FLEET_FILE}')
    return 0


def cli() -> None:
    """Console script ``fleet``: :func:`main` under :func:`backlash_common.cli.run_main` (exit codes)."""
    raise SystemExit(run_main(main))


if __name__ == '__main__':
    sys.exit(run_main(main))
