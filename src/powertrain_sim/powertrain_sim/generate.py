"""Generate a raw pulse data set (SPEC.md section 3) from the simulator.

Example::

    python -m powertrain_sim.generate data/drive1 --scenario estimation_drive \\
        --seconds 60 --seed 1 --tooth-error 0.0015

The plant runs open loop (feed-forward torque requests for the scenario's
acceleration profile). ``--alpha`` sets the TRUE half gap of the plant; the
``vehicle.yaml`` written holds the vehicle file's values, its ``alpha``
being only the estimator's initial guess (``--guess-alpha`` overrides it).
The same arguments and seed give byte-identical files.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import Progress, run_main, single_threaded_blas

single_threaded_blas()

from .dataset import write_dataset  # noqa: E402
from .plant import PlantConfig  # noqa: E402
from backlash_common.road import RoadParams  # noqa: E402
from .scenarios import SCENARIOS, OpenLoopTorque, make_profile  # noqa: E402
from .sensors import EcsConfig, ToothWheelConfig  # noqa: E402
from .simulate import simulate  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402


def _nonneg(name):
    def parse(text):
        value = float(text)
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(f'{name} must be a finite number >= 0, got {text!r}')
        return value
    return parse


def _positive(name):
    def parse(text):
        value = float(text)
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f'{name} must be a finite number > 0, got {text!r}')
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.generate', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('out_dir', type=Path, help='folder to write the data set into')
    p.add_argument('--scenario', choices=SCENARIOS, default='estimation_drive')
    p.add_argument('--seconds', type=_positive('--seconds'), default=None,
                   help='simulated time (s); default 60 for estimation_drive, 4 otherwise')
    p.add_argument('--seed', type=int, default=0, help='seed of the drive, sensor errors and noise')
    p.add_argument('--vehicle', type=Path, default=None, help='vehicle parameter file (default: reference car)')
    p.add_argument('--alpha', type=_nonneg('--alpha'), default=None,
                   help='TRUE half backlash gap of the plant (rad); default the vehicle file\'s')
    p.add_argument('--guess-alpha', type=_nonneg('--guess-alpha'), default=None,
                   help='alpha written to vehicle.yaml as the estimator\'s initial guess (rad)')
    p.add_argument('--tooth-error', type=_nonneg('--tooth-error'), default=0.0,
                   help='std of the fixed per-tooth position error of the wheel sensor (rad)')
    p.add_argument('--engine-tooth-error', type=_nonneg('--engine-tooth-error'), default=None,
                   help='the same for the engine sensor (rad); default a third of --tooth-error')
    p.add_argument('--jitter', type=_nonneg('--jitter'), default=0.0, help='edge time jitter std (s)')
    p.add_argument('--ecs-clock-offset', type=float, default=0.0, help='ECS clock offset (s)')
    p.add_argument('--ecs-jitter', type=_nonneg('--ecs-jitter'), default=0.0, help='ECS stamp jitter std (s)')
    p.add_argument('--ecs-torque-gain', type=float, default=1.0, help='gain error of the ECS torque (-)')
    p.add_argument('--ecs-torque-offset', type=float, default=0.0, help='offset of the ECS torque (Nm)')
    p.add_argument('--ecs-torque-noise', type=_nonneg('--ecs-torque-noise'), default=0.0,
                   help='noise std of the ECS torque (Nm)')
    p.add_argument('--road-random-walk', type=_nonneg('--road-random-walk'), default=0.0,
                   help='intensity of the random-walk road torque (Nm^2/s)')
    p.add_argument('--backlash-model', choices=('physical', 'deadzone', 'deadzone_damped'),
                   default='physical')
    p.add_argument('--no-truth', action='store_true', help='do not write truth.csv')
    p.add_argument('--quiet', action='store_true', help='no progress output')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    vehicle_path = args.vehicle or reference_vehicle_path()
    file_vehicle = load_vehicle(vehicle_path)
    true_vehicle = file_vehicle if args.alpha is None else file_vehicle.replace(alpha=args.alpha)
    written = file_vehicle if args.guess_alpha is None else file_vehicle.replace(alpha=args.guess_alpha)
    profile = make_profile(args.scenario, args.seconds, seed=args.seed)
    road = RoadParams(random_walk_intensity=args.road_random_walk)
    plant_cfg = PlantConfig(backlash_model=args.backlash_model, road=road)
    engine_err = args.tooth_error / 3 if args.engine_tooth_error is None else args.engine_tooth_error
    driver = OpenLoopTorque(file_vehicle, RoadParams(), profile)
    progress = None if args.quiet else Progress(profile.duration, 'simulating')
    rec = simulate(
        true_vehicle, lambda t, s: driver(t), profile.duration, progress=progress,
        plant_config=plant_cfg,
        engine_sensor=ToothWheelConfig(engine_err, args.jitter, seed=args.seed * 7 + 1),
        wheel_sensor=ToothWheelConfig(args.tooth_error, args.jitter, seed=args.seed * 7 + 2),
        ecs=EcsConfig(torque_gain=args.ecs_torque_gain, torque_offset=args.ecs_torque_offset,
                      torque_noise_std=args.ecs_torque_noise, clock_offset=args.ecs_clock_offset,
                      stamp_jitter_std=args.ecs_jitter, seed=args.seed * 7 + 3),
        v0=profile.v0, a0=profile.accels[0], seed=args.seed * 7 + 4)
    write_dataset(args.out_dir, rec.engine_edges_ns, rec.wheel_edges_ns, rec.ecs, written,
                  None if args.no_truth else rec.truth)
    meta = {
        'scenario': args.scenario, 'seconds': profile.duration, 'seed': args.seed,
        'vehicle_file': str(vehicle_path), 'alpha_true': true_vehicle.alpha,
        'alpha_guess': written.alpha, 'tooth_error': args.tooth_error,
        'engine_tooth_error': engine_err, 'jitter': args.jitter,
        'manoeuvres': [m.__dict__ for m in profile.manoeuvres],
        'engine_edges': int(len(rec.engine_edges_ns)), 'wheel_edges': int(len(rec.wheel_edges_ns)),
    }
    (args.out_dir / 'generation.json').write_text(json.dumps(meta, indent=2) + '\n')
    if not args.quiet:
        print(f'wrote {args.out_dir}: {meta["engine_edges"]} engine edges, {meta["wheel_edges"]} '
              f'wheel edges, {len(rec.ecs["t"])} ECS samples, {len(profile.manoeuvres)} manoeuvres')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
