"""Vehicle parameter files (SPEC sections 1 and 2)."""
from __future__ import annotations

import math

import pytest
import yaml

from backlash_common.vehicle import (Vehicle, VehicleError, default_vehicle, load_vehicle,
                                    reference_vehicle_path, vehicle_from_mapping)

# SPEC section 1, typed in by hand (thesis Table A.1 + the project's choices).
SPEC_VALUES = {
    'J_m': 0.3, 'J_l': 140.0, 'b_m': 0.0, 'b_l': 0.0, 'k': 10000.0, 'c': 120.0, 'i': 12.0,
    'alpha': 0.029, 'tau_eng': 0.1, 'L_e': 0.01, 'r_wheel': 0.33, 'T_m_min': -50.0,
    'T_m_max': 200.0, 'u_min': -500.0, 'engine_teeth': 60, 'engine_missing_teeth': 2,
    'wheel_teeth': 48, 'pulse_timer_resolution': 2e-6,
}


def _yaml_text(overrides=None, drop=(), extra=None):
    """Vehicle file text with the SPEC values; ``overrides`` are raw YAML value strings."""
    overrides = overrides or {}
    lines = ['name: test_car']
    for key, value in SPEC_VALUES.items():
        if key in drop:
            continue
        if key in overrides:
            lines.append(f'{key}: {overrides[key]}')
        else:
            lines.append(yaml.safe_dump({key: value}).strip())
    for key, value in (extra or {}).items():
        lines.append(f'{key}: {value}')
    return '\n'.join(lines) + '\n'


def _write(tmp_path, text, name='car.yaml'):
    path = tmp_path / name
    path.write_text(text)
    return path


def _assert_refused(path, key):
    with pytest.raises(VehicleError) as info:
        load_vehicle(path)
    msg = str(info.value)
    assert repr(key) in msg or key in msg, msg
    assert str(path) in msg, msg
    return msg


# ----------------------------------------------------------------- reference file
def test_reference_file_has_spec_values():
    v = default_vehicle()
    assert reference_vehicle_path().name == 'reference_car.yaml'
    for key, value in SPEC_VALUES.items():
        got = getattr(v, key)
        assert got == pytest.approx(value, rel=1e-12, abs=0.0), key
    for key in ('engine_teeth', 'engine_missing_teeth', 'wheel_teeth'):
        assert isinstance(getattr(v, key), int)
    # SPEC: u_min = 10 * T_m_min
    assert v.u_min == 10 * v.T_m_min


def test_reference_derived_quantities(ref_vehicle):
    v = ref_vehicle
    # J_l + i^2 J_m = 140 + 144 * 0.3 = 183.2 kg m^2
    assert v.J_eq_load == pytest.approx(183.2, rel=1e-12)
    # (1/2pi) sqrt(1e4 (1/140 + 1/43.2)) = sqrt(302.910)/2pi = 17.4043/6.28319 = 2.770 Hz
    assert v.shuffle_frequency == pytest.approx(2.770, abs=0.001)


def test_mapping_roundtrip_and_replace(ref_vehicle):
    v = vehicle_from_mapping(SPEC_VALUES)
    assert isinstance(v, Vehicle)
    assert v.alpha == 0.029 and v.name == ''
    w = ref_vehicle.replace(alpha=0.05)
    assert w.alpha == 0.05 and ref_vehicle.alpha == 0.029
    with pytest.raises(VehicleError, match='alpha'):
        ref_vehicle.replace(alpha=-0.01)


def test_valid_file_loads_with_int_like_float_teeth(tmp_path):
    # 60.0 is a whole number: accepted and stored as int 60
    path = _write(tmp_path, _yaml_text({'engine_teeth': '60.0'}, extra={'notes': 'x'}))
    v = load_vehicle(path)
    assert v.engine_teeth == 60 and isinstance(v.engine_teeth, int)
    assert v.name == 'test_car' and v.notes == 'x'


@pytest.mark.parametrize('key,raw,value', [('k', '1e4', 1e4), ('pulse_timer_resolution', '2e-6', 2e-6),
                                           ('J_l', '1.4E2', 140.0)])
def test_scientific_notation(tmp_path, key, raw, value):
    # '1e4' and '2e-6' are numbers to an engineer (and in YAML 1.2); PyYAML's YAML 1.1
    # resolver reads them as strings unless the mantissa has a dot. The loader must
    # accept them rather than refuse them as "expected a number, got '1e4'".
    path = _write(tmp_path, _yaml_text({key: raw}))
    assert getattr(load_vehicle(path), key) == pytest.approx(value, rel=1e-15)


def test_boundary_values_accepted(tmp_path):
    # u_min == T_m_min is allowed ("u_min > T_m_min" is the error); 57 missing of 60
    # leaves exactly 3 real teeth (allowed); alpha = 0, b = 0, L_e = 0 are physical.
    path = _write(tmp_path, _yaml_text({'u_min': '-50.0', 'engine_missing_teeth': '57',
                                        'alpha': '0.0', 'L_e': '0.0'}))
    v = load_vehicle(path)
    assert v.u_min == -50.0 and v.engine_missing_teeth == 57 and v.alpha == 0.0


# ----------------------------------------------------------------- refusals
@pytest.mark.parametrize('key', sorted(SPEC_VALUES))
def test_missing_key(tmp_path, key):
    path = _write(tmp_path, _yaml_text(drop=(key,)))
    msg = _assert_refused(path, key)
    assert 'missing' in msg


def test_unknown_key(tmp_path):
    path = _write(tmp_path, _yaml_text(extra={'stiffnes': '1.0'}))
    msg = _assert_refused(path, 'stiffnes')
    assert 'unknown' in msg


def test_unknown_keys_of_mixed_types(tmp_path):
    # A typo that YAML reads as a number key (e.g. "0.5: 1") next to a misspelt name.
    # The loader must still raise VehicleError naming a key, not crash with TypeError.
    path = _write(tmp_path, _yaml_text(extra={'stiffnes': '1.0', '12': '3'}))
    with pytest.raises(VehicleError) as info:
        load_vehicle(path)
    msg = str(info.value)
    assert str(path) in msg and ('stiffnes' in msg or '12' in msg), msg


@pytest.mark.parametrize('key,raw', [
    ('k', 'stiff'), ('J_m', '"0.3"'), ('c', 'true'), ('alpha', '[0.029]'), ('T_m_max', 'null'),
])
def test_non_numeric(tmp_path, key, raw):
    path = _write(tmp_path, _yaml_text({key: raw}))
    msg = _assert_refused(path, key)
    assert 'number' in msg


@pytest.mark.parametrize('key,raw', [
    ('k', '.nan'), ('J_l', '.inf'), ('T_m_min', '-.inf'), ('alpha', '.NaN'),
    ('wheel_teeth', '.nan'), ('engine_teeth', '.inf'),
])
def test_non_finite(tmp_path, key, raw):
    path = _write(tmp_path, _yaml_text({key: raw}))
    _assert_refused(path, key)


@pytest.mark.parametrize('key,raw', [
    ('J_m', '-0.3'), ('J_l', '-140.0'), ('J_m', '0.0'),
    ('k', '0.0'), ('k', '-10000.0'),
    ('c', '0.0'), ('c', '-120.0'),
    ('i', '0.0'), ('tau_eng', '0.0'), ('r_wheel', '-0.33'), ('alpha', '-0.029'),
    ('L_e', '-0.01'), ('b_m', '-1.0'), ('b_l', '-5.6'), ('pulse_timer_resolution', '-2.0e-6'),
    ('wheel_teeth', '2'), ('engine_missing_teeth', '-1'),
])
def test_non_physical(tmp_path, key, raw):
    path = _write(tmp_path, _yaml_text({key: raw}))
    msg = _assert_refused(path, key)
    assert 'physical' in msg


@pytest.mark.parametrize('tmin,tmax', [('200.0', '200.0'), ('250.0', '200.0')])
def test_torque_limits_order(tmp_path, tmin, tmax):
    # T_m_min >= T_m_max refused (u_min set below both so only this rule triggers). Since
    # the ranges (T_m_min <= 0 < 1 <= T_m_max) such a T_m_min is refused as not physical
    # already, with its range; the order rule stays behind it.
    path = _write(tmp_path, _yaml_text({'T_m_min': tmin, 'T_m_max': tmax, 'u_min': '-500.0'}))
    msg = _assert_refused(path, 'T_m_min')
    assert 'physical' in msg and '[-1000, 0] Nm' in msg


def test_u_min_above_t_m_min(tmp_path):
    path = _write(tmp_path, _yaml_text({'u_min': '-40.0'}))  # -40 > T_m_min = -50
    _assert_refused(path, 'u_min')


@pytest.mark.parametrize('key,raw', [('engine_teeth', '60.5'), ('wheel_teeth', '47.9'),
                                     ('engine_missing_teeth', '2.5')])
def test_non_integer_teeth(tmp_path, key, raw):
    path = _write(tmp_path, _yaml_text({key: raw}))
    msg = _assert_refused(path, key)
    assert 'whole' in msg


@pytest.mark.parametrize('missing', ['58', '59', '60'])
def test_too_many_missing_teeth(tmp_path, missing):
    # 60 - 58 = 2 real teeth < 3
    path = _write(tmp_path, _yaml_text({'engine_missing_teeth': missing}))
    _assert_refused(path, 'engine_missing_teeth')


@pytest.mark.parametrize('text', ['', '\n# only a comment\n', '---\n'])
def test_empty_file(tmp_path, text):
    path = _write(tmp_path, text)
    with pytest.raises(VehicleError) as info:
        load_vehicle(path)
    assert str(path) in str(info.value) and 'empty' in str(info.value)


@pytest.mark.parametrize('text', ['J_m: [0.3\nk: 1\n', 'J_m: 0.3\n  k: : 1\n', 'a: b: c\n'])
def test_invalid_yaml(tmp_path, text):
    path = _write(tmp_path, text)
    with pytest.raises(VehicleError) as info:
        load_vehicle(path)
    assert str(path) in str(info.value) and 'YAML' in str(info.value)


def test_not_a_mapping(tmp_path):
    path = _write(tmp_path, '- 0.3\n- 140\n')
    with pytest.raises(VehicleError) as info:
        load_vehicle(path)
    assert str(path) in str(info.value) and 'mapping' in str(info.value)


def test_unreadable_file(tmp_path):
    missing = tmp_path / 'nope.yaml'
    with pytest.raises(VehicleError) as info:
        load_vehicle(missing)
    assert str(missing) in str(info.value)
    # a directory cannot be read as a file either
    with pytest.raises(VehicleError) as info:
        load_vehicle(tmp_path)
    assert str(tmp_path) in str(info.value)


def test_mapping_errors_name_key_without_file():
    data = dict(SPEC_VALUES, k=math.nan)
    with pytest.raises(VehicleError, match="'k'"):
        vehicle_from_mapping(data)
    with pytest.raises(VehicleError, match="'k'"):
        vehicle_from_mapping(dict(SPEC_VALUES, k=-1.0), source='somewhere.yaml')


# ----------------------------------------------------------------- packaging
def test_core_is_a_regular_package():
    """setup.py uses find_packages(): without powertrain_sim/__init__.py it finds nothing,
    so an installed powertrain_sim (pip, colcon) would hold none of the core modules and
    the console scripts (powertrain_sim.nodes.plant:main) could not import."""
    from pathlib import Path

    from setuptools import find_packages
    src = Path(__file__).resolve().parent.parent / 'src' / 'powertrain_sim'
    if not (src / 'setup.py').is_file():
        pytest.skip('no source tree next to the tests')
    found = find_packages(str(src), exclude=['test'])
    assert 'powertrain_sim' in found and 'powertrain_sim.nodes' in found, found
