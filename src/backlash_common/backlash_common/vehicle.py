"""Vehicle parameter files (SPEC.md section 2).

A vehicle file is a YAML mapping with exactly the keys of the reference
vehicle table (SI units), plus the optional ``name`` and ``notes``. Anything
else -- a missing or unknown key, a non-numeric, non-finite or non-physical
value -- is refused with a :class:`VehicleError` that names the file and key.
"""
from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Any, Mapping

import yaml

from .yamlio import safe_load

__all__ = ['Vehicle', 'VehicleError', 'load_vehicle', 'vehicle_from_mapping',
           'reference_vehicle_path', 'default_vehicle', 'config_dir']


class VehicleError(ValueError):
    """A vehicle parameter file or mapping is invalid.

    The message names the file (when known) and the offending key.
    """


@dataclasses.dataclass(frozen=True)
class Vehicle:
    """Parameters of the two-inertia powertrain (thesis Table A.1).

    Attributes
    ----------
    J_m : float
        Engine flywheel inertia (kg m^2).
    J_l : float
        Wheels and vehicle mass as a rotating inertia (kg m^2).
    b_m : float
        Engine viscous friction (Nm/(rad/s)).
    b_l : float
        Wheel-side viscous friction (Nm/(rad/s)).
    k : float
        Shaft stiffness (Nm/rad).
    c : float
        Shaft damping (Nm/(rad/s)).
    i : float
        Total gear ratio theta_m / theta_1 (-).
    alpha : float
        Half the backlash gap, on the load side (rad).
    tau_eng : float
        Engine torque time constant (s).
    L_e : float
        Engine torque delay (s).
    r_wheel : float
        Wheel radius (m).
    T_m_min, T_m_max : float
        Delivered engine torque limits (Nm).
    u_min : float
        Lower bound of the requested torque (Nm); the upper bound is T_m_max.
    engine_teeth, engine_missing_teeth : int
        Engine tooth wheel: teeth per revolution including the missing ones,
        and the number of missing teeth (60 and 2 for a 60-2 wheel).
    wheel_teeth : int
        ABS wheel teeth per revolution.
    pulse_timer_resolution : float
        Resolution of the edge time stamps (s).
    name, notes : str
        Free text.
    """

    J_m: float
    J_l: float
    b_m: float
    b_l: float
    k: float
    c: float
    i: float
    alpha: float
    tau_eng: float
    L_e: float
    r_wheel: float
    T_m_min: float
    T_m_max: float
    u_min: float
    engine_teeth: int
    engine_missing_teeth: int
    wheel_teeth: int
    pulse_timer_resolution: float
    name: str = ''
    notes: str = ''

    def replace(self, **changes: Any) -> 'Vehicle':
        """Return a validated copy with some parameters changed."""
        data = dataclasses.asdict(self)
        data.update(changes)
        return vehicle_from_mapping(data, source='<replace>')

    def as_dict(self) -> dict:
        """Return the parameters as a plain mapping (the file's keys)."""
        return dataclasses.asdict(self)

    @property
    def J_eq_load(self) -> float:
        """Total inertia seen at the wheels in contact, J_l + i^2 J_m (kg m^2)."""
        return self.J_l + self.i ** 2 * self.J_m

    @property
    def shuffle_frequency(self) -> float:
        """Undamped shuffle frequency in contact (Hz).

        (1/2 pi) sqrt(k (1/J_l + 1/(J_m i^2))).
        """
        return math.sqrt(self.k * (1.0 / self.J_l + 1.0 / (self.J_m * self.i ** 2))) / (2 * math.pi)


_FLOAT_KEYS = ('J_m', 'J_l', 'b_m', 'b_l', 'k', 'c', 'i', 'alpha', 'tau_eng', 'L_e',
               'r_wheel', 'T_m_min', 'T_m_max', 'u_min', 'pulse_timer_resolution')
_INT_KEYS = ('engine_teeth', 'engine_missing_teeth', 'wheel_teeth')
_TEXT_KEYS = ('name', 'notes')
REQUIRED_KEYS = _FLOAT_KEYS + _INT_KEYS

# (key, predicate, what the value must be)
_PHYSICAL = (
    ('J_m', lambda v: v > 0, 'an inertia > 0'),
    ('J_l', lambda v: v > 0, 'an inertia > 0'),
    ('b_m', lambda v: v >= 0, 'a friction >= 0'),
    ('b_l', lambda v: v >= 0, 'a friction >= 0'),
    ('k', lambda v: v > 0, 'a stiffness > 0'),
    ('c', lambda v: v > 0, 'a damping > 0 (the physical backlash model divides by c)'),
    ('i', lambda v: v > 0, 'a gear ratio > 0'),
    ('alpha', lambda v: v >= 0, 'a half gap >= 0'),
    ('tau_eng', lambda v: v > 0, 'a time constant > 0'),
    ('L_e', lambda v: v >= 0, 'a delay >= 0'),
    ('r_wheel', lambda v: v > 0, 'a radius > 0'),
    ('pulse_timer_resolution', lambda v: v >= 0, 'a resolution >= 0'),
    ('engine_teeth', lambda v: v >= 3, 'at least 3 teeth'),
    ('wheel_teeth', lambda v: v >= 3, 'at least 3 teeth'),
    ('engine_missing_teeth', lambda v: v >= 0, '>= 0 teeth'),
)


def _where(source: str, key: str) -> str:
    return f'{source}: key {key!r}' if source else f'key {key!r}'


def vehicle_from_mapping(data: Mapping[str, Any], source: str = '') -> Vehicle:
    """Validate a mapping of vehicle parameters and build a :class:`Vehicle`.

    Parameters
    ----------
    data : mapping
        Keys of SPEC section 1 (SI units), optional ``name`` and ``notes``.
    source : str
        File name used in error messages.

    Raises
    ------
    VehicleError
        On a missing, unknown, non-numeric, non-finite or non-physical value.
    """
    if not isinstance(data, Mapping):
        raise VehicleError(f'{source or "vehicle"}: expected a mapping of parameters, '
                           f'got {type(data).__name__}')
    unknown = sorted(set(data) - set(REQUIRED_KEYS) - set(_TEXT_KEYS), key=str)
    if unknown:
        raise VehicleError(f'{_where(source, unknown[0])}: unknown key '
                           f'(allowed: {", ".join(REQUIRED_KEYS + _TEXT_KEYS)})')
    missing = [key for key in REQUIRED_KEYS if key not in data]
    if missing:
        raise VehicleError(f'{_where(source, missing[0])}: missing')
    values: dict[str, Any] = {}
    for key in _FLOAT_KEYS:
        raw = data[key]
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise VehicleError(f'{_where(source, key)}: expected a number, got {raw!r}')
        value = float(raw)
        if not math.isfinite(value):
            raise VehicleError(f'{_where(source, key)}: value {raw!r} is not finite')
        values[key] = value
    for key in _INT_KEYS:
        raw = data[key]
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) \
                or not math.isfinite(float(raw)) or float(raw) != int(raw):
            raise VehicleError(f'{_where(source, key)}: expected a whole number, got {raw!r}')
        values[key] = int(raw)
    for key in _TEXT_KEYS:
        raw = data.get(key, '')
        values[key] = '' if raw is None else str(raw)
    for key, ok, what in _PHYSICAL:
        if not ok(values[key]):
            raise VehicleError(f'{_where(source, key)}: value {values[key]!r} is not physical '
                               f'(must be {what})')
    if values['T_m_min'] >= values['T_m_max']:
        raise VehicleError(f'{_where(source, "T_m_min")}: T_m_min ({values["T_m_min"]}) must be '
                           f'below T_m_max ({values["T_m_max"]})')
    if values['u_min'] > values['T_m_min']:
        raise VehicleError(f'{_where(source, "u_min")}: u_min ({values["u_min"]}) must not exceed '
                           f'T_m_min ({values["T_m_min"]})')
    if values['engine_missing_teeth'] >= values['engine_teeth'] - 2:
        raise VehicleError(f'{_where(source, "engine_missing_teeth")}: '
                           f'{values["engine_missing_teeth"]} missing of {values["engine_teeth"]} '
                           'teeth leaves fewer than 3 real teeth')
    return Vehicle(**values)


def load_vehicle(path: str | os.PathLike) -> Vehicle:
    """Load and validate a vehicle parameter file.

    Parameters
    ----------
    path : path-like
        YAML file with the keys of SPEC section 1.

    Raises
    ------
    VehicleError
        If the file cannot be read or parsed, or a value is invalid; the
        message names the file and the key.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise VehicleError(f'{path}: cannot read vehicle file ({exc.strerror or exc})') from exc
    try:
        data = safe_load(text)
    except yaml.YAMLError as exc:
        raise VehicleError(f'{path}: not valid YAML ({exc})') from exc
    if data is None:
        raise VehicleError(f'{path}: file is empty')
    return vehicle_from_mapping(data, source=str(path))


def config_dir() -> Path:
    """Folder holding the project's parameter files.

    The workspace ``config/`` folder when running from a source checkout,
    otherwise the ``share/backlash_common/config`` folder of an installed package
    (``backlash_common`` installs the workspace's ``config/``).
    """
    env = os.environ.get('BACKLASH_CONFIG_DIR')
    if env:
        return Path(env)
    here = Path(__file__).resolve()
    for parent in here.parents:
        candidate = parent / 'config' / 'vehicles' / 'reference_car.yaml'
        if candidate.is_file():
            return candidate.parent.parent
        candidate = parent / 'share' / 'backlash_common' / 'config'
        if (candidate / 'vehicles' / 'reference_car.yaml').is_file():
            return candidate
    try:  # installed package on a real ROS system
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('backlash_common')) / 'config'
    except Exception:  # noqa: BLE001 - ament index absent or package not installed
        pass
    raise FileNotFoundError('cannot find the config/ folder; set BACKLASH_CONFIG_DIR')


def reference_vehicle_path() -> Path:
    """Path of ``config/vehicles/reference_car.yaml``."""
    return config_dir() / 'vehicles' / 'reference_car.yaml'


def default_vehicle() -> Vehicle:
    """The reference car of SPEC section 1, loaded from its file."""
    return load_vehicle(reference_vehicle_path())
