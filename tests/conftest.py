"""Shared fixtures of the tests.

The tests run against the installed packages (venv, colcon: ``make test``).
Only when that import fails (plain source checkout without the workspace
sourced) are the source folders of the ROS-free packages put on ``sys.path``.

Shared data sets (recorded drives with truth, not in the repository) are
found by :func:`shared_data`: in ``../shared/data`` beside the repository
root, or in the folder that ``BACKLASH_SHARED_DATA`` names. A missing data
set skips its tests locally and fails them in CI (``CI`` set, e.g. ``CI=true``).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

#: root of the repository (this file is tests/conftest.py)
REPO_ROOT = Path(__file__).resolve().parent.parent

# Tiny matrices: a threaded BLAS only adds spinning threads (see cli.py).
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

try:
    import backlash_common.vehicle  # noqa: F401
except ImportError:
    _SRC = REPO_ROOT / 'src'
    for _pkg in ('backlash_common', 'powertrain_sim', 'backlash_estimator', 'backlash_controller'):
        sys.path.insert(0, str(_SRC / _pkg))

import pytest  # noqa: E402

from backlash_common.vehicle import default_vehicle  # noqa: E402


@pytest.fixture(autouse=True)
def _clean_zombie_dds_shm():
    """Before each test: remove the Fast DDS shared-memory files of processes that died (a test that
    SIGKILLs a node leaves them; :mod:`backlash_common.dds_shm`). Each test, not each module: the
    graph tests of a module reuse its few DDS domains, and the next graph on a domain would open the
    ports a killed process left (a fresh-clone run of 2026-12-24: a graph on a reused domain of
    test_restart learnt nothing in 120 s -- suspected, not proven). Between tests no process of the
    tests is starting, so no file being created can be taken for a zombie (a live one holds its lock)."""
    from backlash_common.dds_shm import clean_zombies
    clean_zombies()
    yield


def shared_data_root() -> Path:
    """Folder of the shared data sets: ``$BACKLASH_SHARED_DATA``, else ``../shared/data`` from the repo root."""
    env = os.environ.get('BACKLASH_SHARED_DATA', '')
    return Path(env).expanduser() if env else REPO_ROOT.parent / 'shared' / 'data'


def in_ci() -> bool:
    """True when the environment variable ``CI`` is set (and not '', '0', 'false' or 'no')."""
    return os.environ.get('CI', '').strip().lower() not in ('', '0', 'false', 'no')


def shared_data(name: str, *files: str) -> Path:
    """Folder of the shared data set ``name`` (with ``files`` in it), for a test or fixture.

    Missing: the calling test is skipped, with the path looked at as the
    reason -- or, in CI, fails, so that a CI run never passes on skipped data.
    """
    path = shared_data_root() / name
    missing = [f for f in files if not (path / f).is_file()] if path.is_dir() else [None]
    if missing:
        what = f'{path} (shared data set {name!r})' if missing == [None] else \
            f'{", ".join(missing)} in {path}'
        reason = f'missing {what}; set BACKLASH_SHARED_DATA to the folder holding {name}/'
        if in_ci():
            pytest.fail(f'CI: {reason}', pytrace=False)
        pytest.skip(reason)
    return path


@pytest.fixture(scope='session')
def external_drive_a() -> Path:
    """The independent drive with truth (shared data set ``external_drive_a``; see :func:`shared_data`)."""
    return shared_data('external_drive_a', 'vehicle.yaml', 'engine_pulses.csv', 'wheel_pulses.csv',
                       'ecs.csv', 'truth.csv')


@pytest.fixture(scope='session')
def ref_vehicle():
    """The reference car of SPEC section 1 (config/vehicles/reference_car.yaml)."""
    return default_vehicle()


@pytest.fixture(scope='session')
def ref_yaml_text():
    """Text of the reference vehicle file."""
    from backlash_common.vehicle import reference_vehicle_path
    return reference_vehicle_path().read_text()


@pytest.fixture(scope='session')
def tip_in_sim(ref_vehicle):
    """A 1.5 s open-loop tip-in (t0 = 0.3 s) with per-tooth errors on both sensors (seeds 11, 12)."""
    from backlash_common.road import RoadParams
    from powertrain_sim.scenarios import OpenLoopTorque, tip_in
    from powertrain_sim.sensors import ToothWheelConfig
    from powertrain_sim.simulate import simulate
    v = ref_vehicle
    driver = OpenLoopTorque(v, RoadParams(), tip_in(t0=0.3, duration=1.5))
    return v, simulate(v, lambda t, s: driver(t), 1.5,
                       engine_sensor=ToothWheelConfig(position_error_std=1e-3 / 3, seed=11),
                       wheel_sensor=ToothWheelConfig(position_error_std=1e-3, seed=12))


@pytest.fixture
def small_dataset(tmp_path):
    """A hand-written raw data set: 5 edges per sensor, 4 ECS rows, 3 truth rows, the reference vehicle."""
    import shutil

    from backlash_common.dataset_format import TRUTH_COLUMNS
    from backlash_common.vehicle import reference_vehicle_path
    folder = tmp_path / 'small'
    folder.mkdir()
    (folder / 'engine_pulses.csv').write_text('t\n0.001\n0.002\n0.003\n0.004\n0.005\n')
    (folder / 'wheel_pulses.csv').write_text('t\n0.010\n0.020\n0.030\n0.040\n0.050\n')
    (folder / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_speed\n'
                                    '0.00,1.0,0.5,200.0\n0.01,2.0,1.5,201.0\n'
                                    '0.02,3.0,2.5,202.0\n0.03,4.0,3.5,203.0\n')
    (folder / 'truth.csv').write_text(','.join(TRUTH_COLUMNS) + '\n' + '\n'.join(
        ','.join(str(v) for v in [0.001 * (k + 1), 1, 2, 3, 4, 5, -0.029, 7, 0.029])
        for k in range(3)) + '\n')
    shutil.copy(reference_vehicle_path(), folder / 'vehicle.yaml')
    return folder
