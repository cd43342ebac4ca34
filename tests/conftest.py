"""Shared fixtures of the ROS-free simulation-core tests.

The tests run against an installed ``powertrain_sim`` (venv, colcon). Only when
that import fails (plain source checkout without PYTHONPATH) is the source folder
``src/powertrain_sim`` put on ``sys.path``.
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
    _SRC = Path(__file__).resolve().parent.parent / 'src' / 'powertrain_sim'
    sys.path.insert(0, str(_SRC))
    for _name in [m for m in sys.modules if m == 'powertrain_sim' or m.startswith('powertrain_sim.')]:
        del sys.modules[_name]
    import backlash_common.vehicle  # noqa: F401,E402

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
