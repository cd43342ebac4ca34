"""Fuzzing the data-set reader and the vehicle loader with mutated files.

Starting from a valid small data set, each case mutates one file: random byte
flips, a cell replaced by a random string, a huge number, nan or nothing,
rows duplicated, removed or swapped, the header renamed, the file truncated
or replaced by binary garbage; vehicle files get random keys, values and
types, truncation and garbage. Every case must either load or raise
:class:`DatasetError` / :class:`VehicleError` with a message naming the file
-- never any other exception. Fixed seeds; a few hundred cases in a few
seconds.
"""
from __future__ import annotations

import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from backlash_common.vehicle import VehicleError, load_vehicle, reference_vehicle_path
from backlash_estimator.dataset_io import DatasetError, load_dataset

CSV_FILES = ('engine_pulses.csv', 'wheel_pulses.csv', 'ecs.csv', 'truth.csv')
TRUTH_HEADER = 't,theta_m,omega_m,theta_l,omega_l,T_m,theta_b,theta_d,alpha'

#: cells a mutation may put in
ODD_CELLS = ['', ' ', 'nan', 'NaN', 'inf', '-inf', '1e300', '-1e300', '1e309', '1e-320', '0x10', '1_0',
             '1,5', '1;5', '#', '# x', '"1.0"', "'1'", '1.0.0', '+', '-', 'e5', '1e', 'abc', '\t', '\x00',
             '\x0c', '\u00e9', '\u2028', '\ufeff1.0', '9' * 400, '-0', '0e0', '  2.5  ', 'True', 'None']
#: YAML values a mutation may put in a vehicle file
ODD_VALUES = ['', 'null', '~', 'true', 'no', '"0.3"', "'x'", '[0.3]', '{a: 1}', '.nan', '.inf', '-.inf',
              '1e300', '-1e300', '1' + '0' * 400, '-5', '0', '0.0', '1e4', '0x1F', '0o17', '1_000',
              '2001-01-01', '!!binary aGVsbG8=', '!!python/object:os.system x', '&a 1', '*a', '*missing',
              '[', '{', '"unterminated', '|\n  text', '- 1\n- 2', '? [a]\n: 1', '1:2', '12:30:00', '.5',
              '+.5e-3', '1e-400', '"\\x00"']


def _make_dataset(folder: Path) -> Path:
    folder.mkdir(parents=True)
    t_e = 0.001 * np.arange(1, 41)
    t_w = 0.01 * np.arange(1, 9)
    (folder / 'engine_pulses.csv').write_text('t\n' + ''.join(f'{t:.6f}\n' for t in t_e))
    (folder / 'wheel_pulses.csv').write_text('t\n' + ''.join(f'{t:.6f}\n' for t in t_w))
    (folder / 'ecs.csv').write_text('t,torque_request,engine_torque,engine_speed\n' + ''.join(
        f'{0.01 * k:.2f},{k:.1f},{k - 0.5:.1f},{200 + k:.1f}\n' for k in range(6)))
    (folder / 'truth.csv').write_text(TRUTH_HEADER + '\n' + ''.join(
        f'{0.001 * (k + 1):.3f},1,2,3,4,5,-0.029,0.03,0.029\n' for k in range(8)))
    shutil.copy(reference_vehicle_path(), folder / 'vehicle.yaml')
    return folder


@pytest.fixture(scope='module')
def base(tmp_path_factory) -> Path:
    folder = _make_dataset(tmp_path_factory.mktemp('fuzz') / 'base')
    load_dataset(folder)  # the unmutated set loads
    return folder


# ----------------------------------------------------------------- CSV mutations
def _flip_bytes(rng, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        k = rng.randrange(len(b))
        b[k] = rng.choice([rng.randrange(256), ord(','), ord('\n'), ord('#'), ord('.'), ord(';'), 0])
    return bytes(b)


def _cell(rng, text: str) -> str:
    lines = text.split('\n')
    rows = [k for k, line in enumerate(lines) if line]
    k = rng.choice(rows)
    cells = lines[k].split(',')
    j = rng.randrange(len(cells))
    big = f'{rng.choice([1, -1]) * 10 ** rng.randint(0, 320)}'
    cells[j] = rng.choice(ODD_CELLS + [repr(rng.uniform(-1e6, 1e6)), big])
    lines[k] = ','.join(cells)
    return '\n'.join(lines)


def _rows(rng, text: str) -> str:
    lines = text.split('\n')
    if len(lines) < 3:
        return text
    k = rng.randrange(1, len(lines))
    op = rng.choice(['dup', 'del', 'swap', 'del_header', 'blank', 'comment', 'ragged'])
    if op == 'dup':
        lines.insert(k, lines[k])
    elif op == 'del':
        del lines[k]
    elif op == 'swap':
        j = rng.randrange(1, len(lines))
        lines[k], lines[j] = lines[j], lines[k]
    elif op == 'del_header':
        del lines[0]
    elif op == 'blank':
        lines.insert(k, rng.choice(['', '   ', '\t']))
    elif op == 'comment':
        lines.insert(rng.randrange(0, len(lines)), rng.choice(['# c', '  #', '#,1,2', '# \x00']))
    else:
        lines[k] = lines[k] + rng.choice([',', ',1', ',,'])
    return '\n'.join(lines)


def _header(rng, text: str) -> str:
    lines = text.split('\n')
    names = lines[0].split(',')
    j = rng.randrange(len(names))
    op = rng.choice(['upper', 'typo', 'dup', 'empty', 'other', 'semicolon', 'tab', 'space'])
    if op == 'upper':
        names[j] = names[j].upper()
    elif op == 'typo':
        n = names[j]
        names[j] = n[:-1] if len(n) > 1 else n + 'x'
    elif op == 'dup':
        names.append(names[j])
    elif op == 'empty':
        names[j] = ''
    elif op == 'other':
        names[j] = 'status'
    elif op == 'space':
        names[j] = f' {names[j]} '
    lines[0] = ';'.join(names) if op == 'semicolon' else '\t'.join(names) if op == 'tab' else ','.join(names)
    return '\n'.join(lines)


def _mutate_csv(rng, data: bytes):
    op = rng.choice(['flip', 'cell', 'cell', 'rows', 'rows', 'header', 'truncate', 'garbage', 'empty',
                     'crlf', 'cr', 'bom', 'utf16', 'long'])
    text = data.decode()
    if op == 'flip':
        return op, _flip_bytes(rng, data)
    if op == 'cell':
        return op, _cell(rng, text).encode('utf-8', 'surrogatepass')
    if op == 'rows':
        return op, _rows(rng, text).encode()
    if op == 'header':
        return op, _header(rng, text).encode()
    if op == 'truncate':
        return op, data[:rng.randrange(len(data))]
    if op == 'garbage':
        return op, bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))
    if op == 'empty':
        return op, b''
    if op == 'crlf':
        return op, data.replace(b'\n', b'\r\n')
    if op == 'cr':
        return op, data.replace(b'\n', b'\r')
    if op == 'bom':
        return op, b'\xef\xbb\xbf' + data + b'\xef\xbb\xbf1\n'
    if op == 'utf16':
        return op, text.encode('utf-16')
    return op, data + b'0.5' * 20000 + b'\n'


# ----------------------------------------------------------------- vehicle mutations
def _mutate_vehicle(rng, text: str):
    lines = text.split('\n')
    keyed = [k for k, line in enumerate(lines) if ':' in line and not line.startswith('#')]
    op = rng.choice(['value', 'value', 'value', 'drop', 'drop_many', 'rename', 'add', 'dup', 'truncate',
                     'flip', 'garbage', 'toplevel', 'indent', 'tab'])
    if op == 'value':
        k = rng.choice(keyed)
        key = lines[k].split(':')[0]
        lines[k] = f'{key}: {rng.choice(ODD_VALUES)}'
    elif op == 'drop':
        del lines[rng.choice(keyed)]
    elif op == 'drop_many':
        for k in sorted(rng.sample(keyed, rng.randint(2, 6)), reverse=True):
            del lines[k]
    elif op == 'rename':
        k = rng.choice(keyed)
        key, _, value = lines[k].partition(':')
        lines[k] = rng.choice([key.upper(), key + 'x', key[:-1] or 'x', '12', 'true', 'null', '"k"']) + ':' + value
    elif op == 'add':
        lines.append(f'{rng.choice(["stiffness", "alfa", "K", "1", "[a]", "? x"])}: {rng.choice(ODD_VALUES)}')
    elif op == 'dup':
        lines.append(lines[rng.choice(keyed)])
    elif op == 'truncate':
        return op, text[:rng.randrange(len(text))].encode()
    elif op == 'flip':
        return op, _flip_bytes(rng, text.encode())
    elif op == 'garbage':
        return op, bytes(rng.randrange(256) for _ in range(rng.randint(1, 200)))
    elif op == 'toplevel':
        return op, rng.choice([b'- 1\n- 2\n', b'42\n', b'"text"\n', b'null\n', b'[[[]]]\n', b'{}\n',
                               b'!!binary aGVsbG8=\n', b'a: &x [*x]\n']).replace(b'\\n', b'\n')
    elif op == 'indent':
        k = rng.choice(keyed)
        lines[k] = '  ' + lines[k]
    else:
        k = rng.choice(keyed)
        lines[k] = '\t' + lines[k]
    return op, '\n'.join(lines).encode()


def _check(folder: Path, what: str, load) -> str:
    """Run ``load``: fine, or DatasetError/VehicleError naming the file; anything else fails the test."""
    try:
        load()
    except (DatasetError, VehicleError) as exc:
        msg = str(exc)
        assert msg.strip(), f'{what}: empty error message'
        assert str(folder) in msg, f'{what}: message does not name the file: {msg}'
        assert 'cannot parse' not in msg, f'{what}: the row scan found no bad cell: {msg}'
        return 'refused'
    except Exception as exc:  # noqa: BLE001 - the point of the test
        pytest.fail(f'{what}: {type(exc).__name__}: {exc}', pytrace=False)
    return 'loaded'


@pytest.mark.parametrize('seed', range(4))
def test_fuzz_dataset_files(base, tmp_path, seed):
    rng = random.Random(1000 + seed)
    outcomes = {'loaded': 0, 'refused': 0}
    for case in range(60):
        folder = tmp_path / f'c{case}'
        shutil.copytree(base, folder)
        name = rng.choice(CSV_FILES)
        op, data = _mutate_csv(rng, (folder / name).read_bytes())
        (folder / name).write_bytes(data)
        what = f'seed {seed} case {case}: {name} {op} ({data[:120]!r})'
        outcomes[_check(folder, what, lambda: load_dataset(folder))] += 1
        shutil.rmtree(folder)
    assert outcomes['refused'] > 20, outcomes   # the mutations do hit something


@pytest.mark.parametrize('seed', range(4))
def test_fuzz_vehicle_files(base, tmp_path, seed):
    rng = random.Random(2000 + seed)
    text = (base / 'vehicle.yaml').read_text()
    outcomes = {'loaded': 0, 'refused': 0}
    for case in range(60):
        path = tmp_path / f'v{case}.yaml'
        op, data = _mutate_vehicle(rng, text)
        path.write_bytes(data)
        what = f'seed {seed} case {case}: vehicle {op} ({data[:200]!r})'
        purpose = rng.choice(['full', 'offline'])
        outcomes[_check(path, what, lambda: load_vehicle(path, purpose=purpose))] += 1
    assert outcomes['refused'] > 20, outcomes


def test_fuzz_vehicle_mappings():
    """Random keys, values and types straight into vehicle_from_mapping (no YAML in between)."""
    from backlash_common.vehicle import vehicle_from_mapping
    rng = random.Random(7)
    ref = yaml.safe_load(reference_vehicle_path().read_text())
    values = [None, True, 'x', [], {}, (1,), 1e300, -1e300, float('nan'), float('inf'), 10 ** 400, -1, 0,
              0.5, 3, 2 ** 63, object(), b'1', 1j]
    for case in range(300):
        data = dict(ref)
        for _ in range(rng.randint(1, 4)):
            op = rng.random()
            key = rng.choice(list(ref))
            if op < 0.5:
                data[key] = rng.choice(values)
            elif op < 0.7:
                data.pop(key, None)
            else:
                data[rng.choice([1, None, (1, 2), 'x' * 50, key.upper(), True])] = rng.choice(values)
        try:
            vehicle_from_mapping(data, source='m.yaml', purpose=rng.choice(['full', 'offline']))
        except VehicleError as exc:
            assert str(exc).startswith('m.yaml'), exc
        except Exception as exc:  # noqa: BLE001
            pytest.fail(f'case {case}: {type(exc).__name__}: {exc} for {data!r}', pytrace=False)
