"""Shared fixtures of the tests.

The tests run against the installed packages (venv, colcon: ``make test``).
Only when that import fails (plain source checkout without the workspace
sourced) are the source folders of the ROS-free packages put on ``sys.path``.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

# Tiny matrices: a threaded BLAS only adds spinning threads (see cli.py).
for _var in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'):
    os.environ.setdefault(_var, '1')

try:
    import backlash_common.vehicle  # noqa: F401
except ImportError:
    _SRC = Path(__file__).resolve().parent.parent / 'src'
    for _pkg in ('backlash_common', 'powertrain_sim', 'backlash_estimator', 'backlash_controller'):
        sys.path.insert(0, str(_SRC / _pkg))

import pytest  # noqa: E402

from backlash_common.vehicle import default_vehicle  # noqa: E402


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
