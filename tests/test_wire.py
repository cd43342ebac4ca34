"""backlash_common.wire against rclpy's own serialization: byte for byte, field for field."""
import math
import random
import struct
from array import array

import numpy as np
import pytest

rclpy_serialization = pytest.importorskip('rclpy.serialization')
import backlash_msgs.msg as bm  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from backlash_common import wire_gen  # noqa: E402
from backlash_common.wire import WireError, codec  # noqa: E402

_INTS = {'int8': (-128, 127), 'uint8': (0, 255), 'octet': (0, 255), 'int16': (-2 ** 15, 2 ** 15 - 1),
         'uint16': (0, 2 ** 16 - 1), 'int32': (-2 ** 31, 2 ** 31 - 1), 'uint32': (0, 2 ** 32 - 1),
         'int64': (-2 ** 63, 2 ** 63 - 1), 'uint64': (0, 2 ** 64 - 1)}


def _classes():
    out = []
    for name in sorted(dir(bm)):
        cls = getattr(bm, name)
        if isinstance(cls, type) and hasattr(cls, 'SLOT_TYPES'):
            try:
                codec(cls)
            except TypeError:
                continue
            out.append(cls)
    return out


CLASSES = _classes()


def _value(t, rng: random.Random, name: str):
    from rosidl_parser.definition import AbstractNestedType, AbstractString, Array, BasicType, NamespacedType
    if isinstance(t, BasicType):
        tn = t.typename
        if tn == 'boolean':
            return rng.random() < 0.5
        if tn in ('float', 'double'):
            v = rng.choice([0.0, -1.5, math.pi, 1e300 if tn == 'double' else 3e38, rng.uniform(-1e3, 1e3)])
            return struct.unpack('<f', struct.pack('<f', v))[0] if tn == 'float' else v
        lo, hi = _INTS[tn]
        return rng.choice([lo, hi, rng.randint(lo, hi)])
    if isinstance(t, AbstractString):
        return rng.choice(['', 'engine', 'wheel', 'Øresund-ß', 'x' * rng.randint(0, 9)])
    if isinstance(t, NamespacedType):
        sub = wire_gen._nested_class(t)()
        _fill(sub, rng)
        return sub
    if isinstance(t, AbstractNestedType):
        v = t.value_type
        n = t.size if isinstance(t, Array) else rng.choice([0, 1, 3, 10])
        vals = [_value(v, rng, name) for _ in range(n)]
        if v.typename == 'boolean':
            return vals
        if isinstance(t, Array):
            return np.array(vals, dtype=wire_gen._BASIC[v.typename][3])
        return array(wire_gen._BASIC[v.typename][2], vals)
    raise AssertionError(t)


def _fill(msg, rng):
    for name, t in zip(msg.get_fields_and_field_types(), msg.SLOT_TYPES):
        setattr(msg, name, _value(t, rng, name))


def _same(a, b, path=''):
    """Recursively equal fields, same Python types as rclpy's (NaN-free values)."""
    fields = getattr(type(b), '_fields', None) or list(b.get_fields_and_field_types())
    for name in fields:
        x, y = getattr(a, name), getattr(b, name)
        where = f'{path}.{name}'
        if hasattr(x, 'get_fields_and_field_types') or hasattr(type(x), '_fields'):
            _same(x, y, where)
        elif isinstance(x, np.ndarray):
            assert isinstance(y, np.ndarray) and y.dtype == x.dtype, where
            np.testing.assert_array_equal(x, y, err_msg=where)
        else:
            assert type(x) is type(y), (where, type(x), type(y))
            if isinstance(x, array):
                assert x.typecode == y.typecode, where
            assert x == y, (where, x, y)


@pytest.mark.parametrize('cls', CLASSES, ids=lambda c: c.__name__)
def test_encode_and_decode_agree_with_rclpy(cls):
    c = codec(cls)
    rng = random.Random(cls.__name__)
    for _ in range(60):
        msg = cls()
        _fill(msg, rng)
        ref = serialize_message(msg)     # Fast DDS leaves its padding bytes unset and may add a few at the end
        light = c.decode(ref)
        _same(msg, light)                               # every field, with rclpy's types
        ours = c.encode(msg)                            # from an rclpy message
        assert ours[:4] == ref[:4] and len(ours) <= len(ref)
        _same(deserialize_message(ours, cls), msg)      # rclpy reads what we write
        assert c.encode(light) == ours                  # from the light object, the same bytes


def test_the_hot_messages_are_supported():
    names = {c.__name__ for c in CLASSES}
    assert {'PulseEvents', 'AngleEstimates', 'PowertrainStates', 'BacklashSize', 'EngineTorque', 'DriverDemand',
            'TorqueRequest', 'ControllerStatus'} <= names


def test_new_has_rclpy_defaults():
    for cls in CLASSES:
        _same(cls(), codec(cls).new())


def test_bad_bytes_raise_wire_error_naming_the_type():
    c = codec(bm.PowertrainStates)
    msg = bm.PowertrainStates(stamps_ns=array('q', range(10)), x=array('d', [1.0] * 70))
    good = serialize_message(msg)
    for cut in (0, 3, 4, 10, 30, len(good) // 2, len(good) - 9):
        with pytest.raises(WireError):
            c.decode(good[:cut])
    with pytest.raises(WireError, match='encapsulation'):
        c.decode(b'\x00\x00\x00\x00' + good[4:])          # big endian
    bad = bytearray(good)
    bad[24:28] = struct.pack('<I', 10 ** 6)              # stamps_ns' count (header 4-17, seq 20-23): past the end
    with pytest.raises(WireError):
        c.decode(bytes(bad))
    h = codec(Header)
    raw = bytearray(h.encode(Header(frame_id='ab')))
    raw[16] = 0xFF                                        # not UTF-8
    with pytest.raises(WireError, match='UTF-8'):
        h.decode(bytes(raw))


def test_encode_checks_fixed_array_length():
    m = codec(bm.PowertrainStates).new()
    m.covariance = np.zeros(48)
    with pytest.raises(ValueError, match='covariance'):
        codec(bm.PowertrainStates).encode(m)


def test_wire_bench_measures_both_variants_between_processes(monkeypatch):
    """The bench's two processes per variant exchange what they count (the figures stand for the messages)."""
    from graph_util import next_domain

    from backlash_common.wire_bench import between_processes, tight_loop
    monkeypatch.setenv('ROS_DOMAIN_ID', str(next_domain('wire')))
    rows = tight_loop(n=50)
    assert set(rows) == {'PulseEvents', 'AngleEstimates', 'PowertrainStates', 'EngineTorque'}
    assert all(v > 0 for row in rows.values() for v in row.values())
    runs = between_processes(seconds=2.0, repeats=1)
    assert [r['variant'] for r in runs] == ['class', 'wire']
    for r in runs:
        # 4 topics x 100 Hz x 2 s sent; the subscriber counts from its 40th message on
        assert 760 <= r['messages_sent'] <= 840, r
        assert r['messages_sent'] - 40 - 8 <= r['messages_received'] <= r['messages_sent'] - 40, r
        assert r['publisher_us_per_msg'] > 0 and r['subscriber_us_per_msg'] > 0


def test_unsupported_fields_are_refused_at_codec_time():
    from diagnostic_msgs.msg import DiagnosticArray
    with pytest.raises(TypeError, match='not supported'):
        codec(DiagnosticArray)          # a sequence of messages


def test_set_header_stamps_light_and_rclpy_messages_alike():
    from backlash_common.wire import set_header
    t_ns = 1_700_000_123_456_789_012
    light, ros = codec(bm.EngineTorque).new(), bm.EngineTorque()
    for m in (light, ros):
        set_header(m, t_ns, 'ecs')
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (1_700_000_123, 456_789_012, 'ecs')
    assert codec(bm.EngineTorque).encode(light) == codec(bm.EngineTorque).encode(ros)
