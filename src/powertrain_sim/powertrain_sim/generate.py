"""Generate a raw pulse data set (SPEC.md section 3) from the simulator.

Example::

    python -m powertrain_sim.generate data/drive1 --scenario estimation_drive \\
        --seconds 60 --seed 1 --tooth-error 0.0015

The plant runs open loop (feed-forward torque requests for the scenario's
acceleration profile). ``--alpha`` sets the TRUE half gap of the plant; the
``vehicle.yaml`` written holds the vehicle file's values, its ``alpha``
being only the estimator's initial guess (``--guess-alpha`` overrides it).
The same arguments and seed give byte-identical files.

``OUT_DIR`` is written whole or not at all: the data set goes into a
temporary folder beside it, renamed onto it when complete; an interrupted
run (Ctrl-C, SIGTERM) leaves a previous data set there untouched, and a
new one replaces an older one as a whole. A folder that no backlash
command wrote is refused unless ``--force``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Optional, Sequence

from backlash_common.cli import Progress, bounded_float, run_main, seed_int, single_threaded_blas
from backlash_common.outdir import check_target

single_threaded_blas()

from .dataset import DatasetWriter  # noqa: E402
from .plant import PlantConfig  # noqa: E402
from backlash_common.road import RoadParams  # noqa: E402
from .scenarios import SCENARIOS, OpenLoopTorque, check_drivable, make_profile  # noqa: E402
from .sensors import EcsConfig, ToothWheelConfig  # noqa: E402
from .simulate import simulate  # noqa: E402
from backlash_common.vehicle import load_vehicle, reference_vehicle_path  # noqa: E402


#: simulated seconds per chunk written (memory per chunk: the truth, edges and ECS log of 10 s)
CHUNK_SECONDS = 10.0

#: option ranges (argparse types; ``.text`` is the range for the help)
SECONDS = bounded_float('--seconds', 0, 3600, 's', lo_open=True)
ALPHA = bounded_float('--alpha', 0, 0.5, 'rad')                     # 17 x the reference car's 0.029
GUESS_ALPHA = bounded_float('--guess-alpha', 0, 0.5, 'rad')
TOOTH_ERROR = bounded_float('--tooth-error', 0, 0.01, 'rad')        # < 10 % of a pitch (0.11-0.13 rad)
ENGINE_TOOTH_ERROR = bounded_float('--engine-tooth-error', 0, 0.01, 'rad')
JITTER = bounded_float('--jitter', 0, 1e-3, 's')                    # edges 0.5-8 ms apart at 5 m/s
ECS_CLOCK_OFFSET = bounded_float('--ecs-clock-offset', -1, 1, 's')
ECS_JITTER = bounded_float('--ecs-jitter', 0, 5e-3, 's')            # half the 10 ms ECS period
ECS_TORQUE_GAIN = bounded_float('--ecs-torque-gain', 0.5, 2)
ECS_TORQUE_OFFSET = bounded_float('--ecs-torque-offset', -100, 100, 'Nm')   # half of T_m_max
ECS_TORQUE_NOISE = bounded_float('--ecs-torque-noise', 0, 50, 'Nm')
ROAD_RANDOM_WALK = bounded_float('--road-random-walk', 0, 1e4, 'Nm^2/s')   # 100 x the estimator's model


def build_parser() -> argparse.ArgumentParser:
    """Command-line interface."""
    p = argparse.ArgumentParser(prog='python -m powertrain_sim.generate', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument('out_dir', type=Path, metavar='OUT_DIR',
                   help='folder to write the data set into (replaced as a whole)')
    p.add_argument('--force', action='store_true',
                   help='replace OUT_DIR even if it is a non-empty folder no backlash command wrote')
    p.add_argument('--scenario', choices=SCENARIOS, default='estimation_drive')
    p.add_argument('--seconds', type=SECONDS, default=None,
                   help=f'simulated time (s, {SECONDS.text}); default 60 for estimation_drive, 4 otherwise')
    p.add_argument('--seed', type=seed_int(), default=0,
                   help='seed of the drive, sensor errors and noise (an integer within [0, 2^32-1])')
    p.add_argument('--vehicle', type=Path, default=None, help='vehicle parameter file (default: reference car)')
    p.add_argument('--alpha', type=ALPHA, default=None,
                   help=f'TRUE half backlash gap of the plant ({ALPHA.text}); default the vehicle file\'s')
    p.add_argument('--guess-alpha', type=GUESS_ALPHA, default=None,
                   help=f'alpha written to vehicle.yaml as the estimator\'s initial guess ({GUESS_ALPHA.text})')
    p.add_argument('--tooth-error', type=TOOTH_ERROR, default=0.0,
                   help=f'std of the fixed per-tooth position error of the wheel sensor ({TOOTH_ERROR.text})')
    p.add_argument('--engine-tooth-error', type=ENGINE_TOOTH_ERROR, default=None,
                   help=f'the same for the engine sensor ({ENGINE_TOOTH_ERROR.text}); default a third of '
                        '--tooth-error')
    p.add_argument('--jitter', type=JITTER, default=0.0, help=f'edge time jitter std ({JITTER.text})')
    p.add_argument('--ecs-clock-offset', type=ECS_CLOCK_OFFSET, default=0.0,
                   help=f'ECS clock offset ({ECS_CLOCK_OFFSET.text})')
    p.add_argument('--ecs-jitter', type=ECS_JITTER, default=0.0,
                   help=f'ECS stamp jitter std ({ECS_JITTER.text})')
    p.add_argument('--ecs-torque-gain', type=ECS_TORQUE_GAIN, default=1.0,
                   help=f'gain error of the ECS torque (-, {ECS_TORQUE_GAIN.text})')
    p.add_argument('--ecs-torque-offset', type=ECS_TORQUE_OFFSET, default=0.0,
                   help=f'offset of the ECS torque ({ECS_TORQUE_OFFSET.text})')
    p.add_argument('--ecs-torque-noise', type=ECS_TORQUE_NOISE, default=0.0,
                   help=f'noise std of the ECS torque ({ECS_TORQUE_NOISE.text})')
    p.add_argument('--road-random-walk', type=ROAD_RANDOM_WALK, default=0.0,
                   help=f'intensity of the random-walk road torque ({ROAD_RANDOM_WALK.text})')
    p.add_argument('--backlash-model', choices=('physical', 'deadzone', 'deadzone_damped'),
                   default='physical')
    p.add_argument('--no-truth', action='store_true', help='do not write truth.csv')
    p.add_argument('--quiet', action='store_true', help='no progress output')
    return p


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point; returns the exit code."""
    args = build_parser().parse_args(argv)
    check_target(args.out_dir, args.force, 'OUT_DIR')   # before minutes of simulation
    vehicle_path = args.vehicle or reference_vehicle_path()
    file_vehicle = load_vehicle(vehicle_path)
    true_vehicle = file_vehicle if args.alpha is None else file_vehicle.replace(alpha=args.alpha)
    written = file_vehicle if args.guess_alpha is None else file_vehicle.replace(alpha=args.guess_alpha)
    profile = make_profile(args.scenario, args.seconds, seed=args.seed)
    check_drivable(profile, file_vehicle)       # (--scenario, --seconds: before minutes of simulation)
    road = RoadParams(random_walk_intensity=args.road_random_walk)
    plant_cfg = PlantConfig(backlash_model=args.backlash_model, road=road)
    engine_err = args.tooth_error / 3 if args.engine_tooth_error is None else args.engine_tooth_error
    driver = OpenLoopTorque(file_vehicle, RoadParams(), profile)
    progress = None if args.quiet else Progress(profile.duration, 'simulating')
    if not args.quiet:
        print(f'generate: simulating {profile.duration:g} s ({args.scenario}, seed {args.seed}) for '
              f'{args.out_dir} ...', file=sys.stderr, flush=True)
    # the drive streams into the data set's files chunk by chunk (CHUNK_SECONDS of simulated time): the
    # memory does not grow with --seconds; the files are byte-identical to one chunk's
    with DatasetWriter(args.out_dir, written, truth=not args.no_truth, force=args.force, option='OUT_DIR') as w:
        simulate(
            true_vehicle, lambda t, s: driver(t), profile.duration, progress=progress,
            sink=lambda rec: w.write(rec.engine_edges_ns, rec.wheel_edges_ns, rec.ecs,
                                     None if args.no_truth else rec.truth),
            chunk_seconds=CHUNK_SECONDS, plant_config=plant_cfg,
            engine_sensor=ToothWheelConfig(engine_err, args.jitter, seed=args.seed * 7 + 1),
            wheel_sensor=ToothWheelConfig(args.tooth_error, args.jitter, seed=args.seed * 7 + 2),
            ecs=EcsConfig(torque_gain=args.ecs_torque_gain, torque_offset=args.ecs_torque_offset,
                          torque_noise_std=args.ecs_torque_noise, clock_offset=args.ecs_clock_offset,
                          stamp_jitter_std=args.ecs_jitter, seed=args.seed * 7 + 3),
            v0=profile.v0, a0=profile.accels[0], seed=args.seed * 7 + 4)
        if progress is not None:
            progress(profile.duration)   # the final line
        w.meta = {
            'scenario': args.scenario, 'seconds': profile.duration, 'seed': args.seed,
            'vehicle_file': str(vehicle_path), 'alpha_true': true_vehicle.alpha,
            'alpha_guess': written.alpha, 'tooth_error': args.tooth_error,
            'engine_tooth_error': engine_err, 'jitter': args.jitter,
            'manoeuvres': [m.__dict__ for m in profile.manoeuvres],
            'engine_edges': w.counts['engine_edges'], 'wheel_edges': w.counts['wheel_edges'],
        }
    if not args.quiet:
        print(f'wrote {args.out_dir}: {w.counts["engine_edges"]} engine edges, {w.counts["wheel_edges"]} '
              f'wheel edges, {w.counts["ecs_samples"]} ECS samples, {len(profile.manoeuvres)} manoeuvres')
    return 0


if __name__ == '__main__':
    sys.exit(run_main(main))
