"""Vehicle parameter files (SPEC.md section 2).

A vehicle file is a YAML mapping with exactly the keys of the reference
vehicle table (SI units), plus the optional ``name`` and ``notes``. Every
key has a physical range (:data:`VEHICLE_KEYS`: unit, meaning, range and
whether an offline replay needs it), wide enough for any passenger car or
light truck in any gear, narrow enough to refuse a typo of a few orders of
magnitude. Anything else -- missing or unknown keys, a non-numeric,
non-finite or out-of-range value -- is refused with a :class:`VehicleError`
that names the file and every offending key at once, with its unit, meaning
and range, and points to ``config/vehicles/reference_car.yaml`` (a complete
file). ``docs/vehicle.md`` holds the same table (:func:`keys_markdown`; a
test keeps the two in sync).

Loading for offline estimation (``load_vehicle(path, purpose='offline')``)
accepts a file without the keys a replay of recorded data does not use
(:data:`OFFLINE_OPTIONAL`: wheel radius and torque limits); they are filled
in from the reference car and listed in :attr:`Vehicle.defaulted`.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
from pathlib import Path
from typing import Any, Mapping, Optional, Tuple

from .yamlio import YamlError, load_yaml_file

__all__ = ['Vehicle', 'VehicleError', 'KeySpec', 'VEHICLE_KEYS', 'OFFLINE_OPTIONAL', 'REQUIRED_KEYS',
           'load_vehicle', 'vehicle_from_mapping', 'keys_markdown', 'reference_vehicle_path',
           'default_vehicle', 'config_dir']


class VehicleError(ValueError):
    """A vehicle parameter file or mapping is invalid.

    The message names the file (when known) and every offending key, with
    its unit, meaning and allowed range.
    """


@dataclasses.dataclass(frozen=True)
class KeySpec:
    """Unit, meaning and physical range of one vehicle-file key.

    Attributes
    ----------
    unit : str
        SI unit ('-' for a ratio or a count).
    meaning : str
        What the value is.
    lo, hi : float
        Closed range of physical values (``lo <= value <= hi``).
    offline : bool
        Whether an offline replay of recorded data (the estimators) needs
        the key; the others are filled in from the reference car by
        ``load_vehicle(path, purpose='offline')``.
    whole : bool
        A whole number (tooth counts).
    why : str
        Why the range is what it is (reference value and typical spread).
    """

    unit: str
    meaning: str
    lo: float
    hi: float
    offline: bool = True
    whole: bool = False
    why: str = ''

    def range_text(self) -> str:
        """``[lo, hi] unit``, numbers in short form."""
        unit = '' if self.unit == '-' else f' {self.unit}'
        return f'[{_num(self.lo)}, {_num(self.hi)}]{unit}'

    def describe(self) -> str:
        """``meaning, unit, within [lo, hi]`` for error messages."""
        unit = '' if self.unit == '-' else f', {self.unit}'
        return f'{self.meaning}{unit}, within [{_num(self.lo)}, {_num(self.hi)}]'


def _num(x: float) -> str:
    """Short form of a number: 0.01, 200, 1e6, 2e-6."""
    return f'{x:g}'.replace('e+0', 'e').replace('e+', 'e').replace('e-0', 'e-')


#: Every key of a vehicle file (SPEC section 1) with unit, meaning and range.
#: The ranges admit any passenger car or light truck in any gear, with margin,
#: and refuse values that are orders of magnitude off (a unit or exponent typo).
VEHICLE_KEYS: dict[str, KeySpec] = {
    'J_m': KeySpec('kg m^2', 'engine flywheel inertia', 0.01, 10.0,
                   why='reference 0.3; small engines and e-motors about 0.05, heavy diesels about 2'),
    'J_l': KeySpec('kg m^2', 'wheels and vehicle mass as a rotating inertia', 1.0, 2.0e4,
                   why='reference 140; m r_wheel^2 spans 40 (600 kg, 0.25 m) to 1900 (7500 kg, 0.5 m)'),
    'b_m': KeySpec('Nm/(rad/s)', 'engine viscous friction', 0.0, 5.0,
                   why='reference 0; 5 is already 3000 Nm of friction at 6000 rpm'),
    'b_l': KeySpec('Nm/(rad/s)', 'wheel-side viscous friction (road load lumped)', 0.0, 1000.0,
                   why='reference 0, 5.6 in the MPC design model'),
    'k': KeySpec('Nm/rad', 'shaft stiffness (load side)', 100.0, 1.0e6,
                 why='reference 1e4; drivelines 3e3 to 1e5 at the wheels'),
    'c': KeySpec('Nm/(rad/s)', 'shaft damping (load side)', 0.1, 1.0e4,
                 why='reference 120 (c/k = 12 ms); > 0: the physical backlash model divides by c'),
    'i': KeySpec('-', 'total gear ratio theta_m/theta_1', 0.5, 100.0,
                 why='reference 12 (first gear); top gears about 2, low-range 4x4 up to about 80'),
    'alpha': KeySpec('rad', 'half the backlash gap, load side (the gap is 2 alpha)', 0.0, 0.5,
                     why='reference 0.029, measured 0.024 (Paper VI); 0.5 rad of half gap is 57 degrees of '
                         'play at the wheels, far beyond any worn driveline'),
    'tau_eng': KeySpec('s', 'engine torque time constant', 1.0e-3, 2.0,
                       why='reference 0.1; e-motors a few ms, turbo lag below 1 s'),
    'L_e': KeySpec('s', 'engine torque delay', 0.0, 0.5,
                   why='reference 0.01; about two engine revolutions, below 0.1 s even at idle'),
    'r_wheel': KeySpec('m', 'wheel radius', 0.1, 1.0, offline=False,
                       why='reference 0.33; car wheels 0.27 to 0.36, light trucks up to 0.45'),
    'T_m_min': KeySpec('Nm', 'delivered engine torque lower limit (engine braking)', -1000.0, 0.0,
                       offline=False, why='reference -50; engine drag a few hundred Nm at most, e-motor '
                                          'regeneration of light trucks below 1000'),
    'T_m_max': KeySpec('Nm', 'delivered engine torque upper limit', 1.0, 5000.0, offline=False,
                       why='reference 200; light-truck diesels up to about 1300; a data set\'s torques '
                           'may lie within [-5000, 5000] Nm'),
    'u_min': KeySpec('Nm', 'requested torque lower bound (the upper bound is T_m_max)', -5000.0, 0.0,
                     offline=False, why='reference -500 = 10 T_m_min (fuel cut is fast); a data set\'s '
                                        'torque requests may lie within [-5000, 5000] Nm'),
    'engine_teeth': KeySpec('-', 'engine tooth wheel: teeth per revolution, missing ones included', 3, 1000,
                            whole=True, why='reference 60 (60-2); 36-1 and 60-2 are common'),
    'engine_missing_teeth': KeySpec('-', 'missing teeth of the engine tooth wheel (at most engine_teeth - 3)',
                                    0, 997, whole=True, why='reference 2'),
    'wheel_teeth': KeySpec('-', 'ABS wheel sensor teeth per revolution', 3, 1000, whole=True,
                           why='reference 48; ABS wheels 29 to 100'),
    'pulse_timer_resolution': KeySpec('s', 'resolution of the edge time stamps', 0.0, 1.0e-3,
                                      why='reference 2e-6; 1 ms would already blur the edges of a 60-tooth '
                                          'wheel at 1000 rpm'),
}

_FLOAT_KEYS = tuple(k for k, s in VEHICLE_KEYS.items() if not s.whole)
_INT_KEYS = tuple(k for k, s in VEHICLE_KEYS.items() if s.whole)
_TEXT_KEYS = ('name', 'notes')
REQUIRED_KEYS = tuple(VEHICLE_KEYS)
#: keys an offline replay does not use: filled in from the reference car when absent
OFFLINE_OPTIONAL = tuple(k for k, s in VEHICLE_KEYS.items() if not s.offline)
PURPOSES = ('full', 'offline')
#: the complete example file the messages point to
REFERENCE_FILE = 'config/vehicles/reference_car.yaml'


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
    defaulted : tuple of str
        Keys that were not in the file and were filled in from the reference
        car (``purpose='offline'``); empty otherwise. Not a file key, not
        compared.

    The ranges of the values are in :data:`VEHICLE_KEYS`.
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
    defaulted: Tuple[str, ...] = dataclasses.field(default=(), compare=False)

    def replace(self, **changes: Any) -> 'Vehicle':
        """Return a validated copy with some parameters changed (``defaulted`` kept)."""
        data = self.as_dict()
        data.update(changes)
        new = vehicle_from_mapping(data, source='<replace>')
        kept = tuple(k for k in self.defaulted if k not in changes)
        return dataclasses.replace(new, defaulted=kept) if kept else new

    def as_dict(self) -> dict:
        """Return the parameters as a plain mapping (the file's keys, ``name`` and ``notes``)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != 'defaulted'}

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


def _where(source: str, key: Any) -> str:
    return f'{source}: key {str(key)!r}' if source else f'key {str(key)!r}'


def _near(key: Any, known: tuple) -> str:
    """'; did you mean 'x'?' for a near miss of a known key, else ''."""
    name = str(key)
    near = [k for k in known if k.lower() == name.lower()] or \
        difflib.get_close_matches(name, known, n=1, cutoff=0.6)
    return f"; did you mean {near[0]!r}?" if near else ''


def _show(raw: Any) -> str:
    """A value for a message: its repr, shortened (a 400-digit integer is not shown whole)."""
    if isinstance(raw, int) and not isinstance(raw, bool) and abs(raw) >= 10 ** 16:
        digits = str(abs(raw))
        return f'{"-" if raw < 0 else ""}{digits[0]}.{digits[1:3]}e{len(digits) - 1}'
    text = repr(raw)
    return text if len(text) <= 60 else text[:57] + '...'


def _refuse(source: str, problems: list[tuple[Any, str]], pointer: bool = False) -> VehicleError:
    """One VehicleError listing every (key, problem); ``pointer``: name the complete example file."""
    tail = (f' ({REFERENCE_FILE} is a complete vehicle file; docs/vehicle.md lists every key with '
            'unit, meaning and range)') if pointer else ''
    if len(problems) == 1:
        key, what = problems[0]
        return VehicleError(f'{_where(source, key)}: {what}{tail}')
    lines = [f'  key {str(key)!r}: {what}' for key, what in problems]
    kinds: dict = {}
    for _, what in problems:
        kind = what.split(':')[0].split(';')[0]
        kind = {'unknown key': 'unknown', 'missing': 'missing'}.get(kind, 'invalid')
        kinds[kind] = kinds.get(kind, 0) + 1
    counts = ' and '.join(f'{n} {kind}' for kind, n in kinds.items())
    head = f'{source}: ' if source else ''
    return VehicleError(f'{head}{counts} keys{tail}:\n' + '\n'.join(lines))


def _number(raw: Any) -> Optional[float]:
    """float of a YAML number, None for anything else (bool, text, list, huge int)."""
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        return None
    try:
        return float(raw)
    except OverflowError:  # an integer beyond float range
        return math.inf if raw > 0 else -math.inf


def vehicle_from_mapping(data: Mapping[str, Any], source: str = '', purpose: str = 'full') -> Vehicle:
    """Validate a mapping of vehicle parameters and build a :class:`Vehicle`.

    Parameters
    ----------
    data : mapping
        Keys of :data:`VEHICLE_KEYS` (SI units), optional ``name`` and ``notes``.
    source : str
        File name used in error messages.
    purpose : {'full', 'offline'}
        ``'full'`` (simulator, controllers, nodes): every key is needed.
        ``'offline'`` (replay of recorded data): the keys of
        :data:`OFFLINE_OPTIONAL` may be absent and are filled in from the
        reference car (listed in :attr:`Vehicle.defaulted`).

    Raises
    ------
    VehicleError
        Naming every missing or unknown key (with a "did you mean" for a
        near miss), or every non-numeric, non-finite or out-of-range value,
        with unit, meaning and range.
    """
    if purpose not in PURPOSES:
        raise ValueError(f'vehicle_from_mapping: purpose must be one of {PURPOSES}, got {purpose!r}')
    if not isinstance(data, Mapping):
        raise VehicleError(f'{source or "vehicle"}: expected a mapping of parameters (key: value), '
                           f'got {type(data).__name__}; see {REFERENCE_FILE}')
    known = REQUIRED_KEYS + _TEXT_KEYS
    optional = OFFLINE_OPTIONAL if purpose == 'offline' else ()
    problems: list[tuple[Any, str]] = []
    for key in sorted((k for k in data if not (isinstance(k, str) and k in known)), key=str):
        problems.append((key, f'unknown key{_near(key, known)}'))
    for key in REQUIRED_KEYS:
        if key not in data and key not in optional:
            problems.append((key, f'missing: {VEHICLE_KEYS[key].describe()}'))
    if problems:
        raise _refuse(source, problems, pointer=True)
    values: dict[str, Any] = {}
    defaulted = tuple(k for k in optional if k not in data)
    if defaulted:
        ref = _reference_values()
        values.update({k: ref[k] for k in defaulted})
    for key in REQUIRED_KEYS:
        if key in defaulted:
            continue
        spec = VEHICLE_KEYS[key]
        raw = data[key]
        value = _number(raw)
        if value is None:
            kind = 'a whole number' if spec.whole else 'a number'
            problems.append((key, f'expected {kind}, got {_show(raw)}: {spec.describe()}'))
        elif isinstance(raw, float) and not math.isfinite(value):
            problems.append((key, f'value {_show(raw)} is not finite: {spec.describe()}'))
        elif spec.whole and isinstance(raw, float) and value != int(value):
            problems.append((key, f'expected a whole number, got {_show(raw)}: {spec.describe()}'))
        elif not spec.lo <= value <= spec.hi:  # (an integer beyond float range is +-inf here)
            shown = f'{value:g}' if math.isfinite(value) else _show(raw)
            problems.append((key, f'value {shown} is not physical: {spec.meaning} must lie within '
                                  f'{spec.range_text()} ({spec.why})'))
        else:
            values[key] = int(value) if spec.whole else value
    if problems:
        raise _refuse(source, problems)
    for key in _TEXT_KEYS:
        raw = data.get(key, '')
        values[key] = '' if raw is None else str(raw)

    def filled(*keys: str) -> str:
        keys = [k for k in keys if k in defaulted]
        return (f' ({", ".join(keys)} not in the file: the reference car\'s value was filled in)'
                if keys else '')
    if values['T_m_min'] >= values['T_m_max']:
        raise _refuse(source, [('T_m_min', f'T_m_min ({values["T_m_min"]:g} Nm) must be below T_m_max '
                                           f'({values["T_m_max"]:g} Nm){filled("T_m_min", "T_m_max")}')])
    if values['u_min'] > values['T_m_min']:
        raise _refuse(source, [('u_min', f'u_min ({values["u_min"]:g} Nm) must not exceed T_m_min '
                                         f'({values["T_m_min"]:g} Nm){filled("u_min", "T_m_min")}')])
    if values['engine_missing_teeth'] > values['engine_teeth'] - 3:
        raise _refuse(source, [('engine_missing_teeth',
                                f'{values["engine_missing_teeth"]} missing of {values["engine_teeth"]} '
                                'teeth leaves fewer than 3 real teeth')])
    return Vehicle(**values, defaulted=defaulted)


_REFERENCE_CACHE: dict = {}


def _reference_values() -> dict:
    """The reference car's values (read once), for the keys filled in offline."""
    if 'values' not in _REFERENCE_CACHE:
        _REFERENCE_CACHE['values'] = load_vehicle(reference_vehicle_path()).as_dict()
    return _REFERENCE_CACHE['values']


def load_vehicle(path: str | os.PathLike, purpose: str = 'full') -> Vehicle:
    """Load and validate a vehicle parameter file.

    Parameters
    ----------
    path : path-like
        YAML file with the keys of :data:`VEHICLE_KEYS` (SPEC section 1).
    purpose : {'full', 'offline'}
        ``'offline'`` for a replay of recorded data: the keys of
        :data:`OFFLINE_OPTIONAL` (wheel radius, torque limits) may be
        absent and are filled in from the reference car; see
        :func:`vehicle_from_mapping`.

    Raises
    ------
    VehicleError
        If the file cannot be read or parsed (the message names the file,
        and line and column of a YAML error), or keys or values are invalid
        (the message names the file and every offending key).
    """
    path = Path(path)
    try:
        data = load_yaml_file(path)
    except YamlError as exc:  # names the file (line, column)
        raise VehicleError(str(exc)) from None
    if data is None:
        raise VehicleError(f'{path}: file is empty ({REFERENCE_FILE} is a complete vehicle file)')
    return vehicle_from_mapping(data, source=str(path), purpose=purpose)


def keys_markdown() -> str:
    """The table of :data:`VEHICLE_KEYS` as Markdown (the table in docs/vehicle.md)."""
    rows = ['| key | unit | meaning | range | needed offline | why this range |',
            '|---|---|---|---|---|---|']
    for key, s in VEHICLE_KEYS.items():
        rows.append(f'| `{key}` | {s.unit} | {s.meaning} | [{_num(s.lo)}, {_num(s.hi)}] | '
                    f'{"yes" if s.offline else "no"} | {s.why} |')
    return '\n'.join(rows) + '\n'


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
