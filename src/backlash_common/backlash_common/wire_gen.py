"""Code generation of :mod:`backlash_common.wire`: a message class's field types -> decoder and encoder source.

:func:`_emit_decode` and :func:`_emit_encode` write straight-line Python (``struct`` calls, the
padding computed statically where the position's alignment is known, grouped scalars) into a
:class:`_Gen`; :class:`~backlash_common.wire.Codec` compiles it with :data:`_ENV`.
:func:`_light_class` makes the ``__slots__`` class with a message's fields and rclpy's defaults.
"""
from __future__ import annotations

import importlib
import struct
from array import array
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

#: the CDR_LE encapsulation header Fast DDS writes for ROS 2 messages
ENCAPSULATION = b'\x00\x01\x00\x00'

#: ROS basic type -> (struct code, size in bytes, array type code, NumPy dtype)
_BASIC = {
    'boolean': ('?', 1, None, np.bool_),
    'float': ('f', 4, 'f', np.float32),
    'double': ('d', 8, 'd', np.float64),
    'int8': ('b', 1, 'b', np.int8),
    'uint8': ('B', 1, 'B', np.uint8),
    'int16': ('h', 2, 'h', np.int16),
    'uint16': ('H', 2, 'H', np.uint16),
    'int32': ('i', 4, 'i', np.int32),
    'uint32': ('I', 4, 'I', np.uint32),
    'int64': ('q', 8, 'q', np.int64),
    'uint64': ('Q', 8, 'Q', np.uint64),
}


class WireError(ValueError):
    """CDR bytes that do not decode as the message type (too short, foreign encapsulation, bad UTF-8)."""


_PAD = tuple(b'\x00' * n for n in range(8))


def _seq_bytes(value, tc: str) -> bytes:
    """The elements of a numeric sequence as little-endian bytes (array, NumPy array or any iterable)."""
    if type(value) is array and value.typecode == tc:
        return value.tobytes()
    if isinstance(value, np.ndarray):
        return np.ascontiguousarray(value, dtype=np.dtype(tc).newbyteorder('<')).tobytes()
    return array(tc, value).tobytes()


def _bool_bytes(value) -> bytes:
    return bytes(1 if v else 0 for v in value)


def _str_bytes(value: str) -> bytes:
    s = value.encode('utf-8')
    return struct.pack('<I', len(s) + 1) + s + b'\x00'


class _Gen:
    """Source lines of one decoder or encoder, with the position's alignment known statically where it is.

    ``mod``/``rem``: the position relative to the end of the encapsulation header is known to be
    ``rem`` modulo ``mod`` (``mod`` 1: nothing known).
    """

    def __init__(self, runtime_pad: str, static_pad: str, flush: Callable[['_Gen'], None]):
        self.lines: List[str] = []
        self.mod = 8
        self.rem = 0
        self.names: Dict[str, Any] = {}
        self._n = 0
        self._runtime_pad, self._static_pad, self._flush = runtime_pad, static_pad, flush
        #: scalars grouped into one struct call: (expression, struct code, pad bytes before)
        self.pending: List[Tuple[str, str, int]] = []

    def flush(self) -> None:
        """Emit the grouped scalars (one ``struct`` call)."""
        if self.pending:
            self._flush(self)
            self.pending.clear()

    def align(self, a: int) -> None:
        """Emit the padding before a field of alignment ``a`` (statically if known)."""
        pad = self.static_pad(a)
        if pad is None:
            self.flush()
            self.lines.append(self._runtime_pad.format(a=a))
            self.mod, self.rem = a, 0
        elif pad:
            self.flush()
            self.lines.append(self._static_pad.format(pad=pad))
            self.advance(pad)

    def scalar(self, expr: str, typename: str) -> None:
        """A basic-type field, grouped with its neighbours when its padding is known statically."""
        code, size = _BASIC[typename][:2]
        pad = self.static_pad(size)
        if pad is None:
            self.align(size)
            pad = 0
        self.pending.append((expr, code, pad))
        self.advance(pad + size)

    def struct_of_pending(self) -> Tuple[str, int]:
        """The name of the ``struct.Struct`` of the grouped scalars (pads as ``x``) and its size."""
        fmt = '<' + ''.join(('x' * pad) + code for _, code, pad in self.pending)
        return self.const(struct.Struct(fmt), 'S'), struct.calcsize(fmt)

    def var(self, prefix: str) -> str:
        self._n += 1
        return f'{prefix}{self._n}'

    def const(self, value, prefix: str = 'K') -> str:
        name = self.var('_' + prefix)
        self.names[name] = value
        return name

    def static_pad(self, align: int) -> Optional[int]:
        """The padding before a field of alignment ``align`` if known statically, else None."""
        if align <= self.mod:
            return (-self.rem) % align
        return None

    def advance(self, size: int) -> None:
        self.rem = (self.rem + size) % self.mod

    def unknown(self, align: int) -> None:
        """After data of unknown length whose size is a multiple of ``align``."""
        self.mod = min(self.mod, align)
        self.rem %= self.mod

    def after_sequence(self, size: int) -> None:
        """After a sequence (its count aligned to 4) of elements of ``size`` bytes, none or some: the
        position is a multiple of ``size`` (of 4 for 8-byte elements, when there are none)."""
        self.mod, self.rem = min(size, 4), 0


def _fields(cls) -> List[Tuple[str, Any]]:
    return list(zip(cls.get_fields_and_field_types().keys(), cls.SLOT_TYPES))


def _nested_class(t):
    return getattr(importlib.import_module('.'.join(t.namespaces)), t.name)


def _kind(t) -> Tuple[str, Any]:
    """('basic', typename) | ('string', None) | ('nested', class) | ('seq'|'array', (typename, size or bound))."""
    from rosidl_parser.definition import (AbstractNestedType, AbstractString, Array, BasicType, BoundedSequence,
                                          NamespacedType)
    if isinstance(t, BasicType):
        if t.typename not in _BASIC:
            raise TypeError(f'basic type {t.typename!r} is not supported')
        return 'basic', t.typename
    if isinstance(t, AbstractString):
        if type(t).__name__ not in ('UnboundedString', 'BoundedString'):
            raise TypeError(f'{type(t).__name__} is not supported')
        return 'string', None
    if isinstance(t, NamespacedType):
        return 'nested', _nested_class(t)
    if isinstance(t, AbstractNestedType):
        v = t.value_type
        if not isinstance(v, BasicType) or v.typename not in _BASIC:
            what = getattr(v, 'typename', None) or getattr(v, 'name', type(v).__name__)
            raise TypeError(f'sequences and arrays of {what!r} are not supported')
        if isinstance(t, Array):
            return 'array', (v.typename, t.size)
        return 'seq', (v.typename, t.maximum_size if isinstance(t, BoundedSequence) else None)
    raise TypeError(f'field type {type(t).__name__} is not supported')


# ---------------------------------------------------------------------------------------------- light classes
_LIGHT: Dict[type, type] = {}


def _light_class(cls) -> type:
    """A ``__slots__`` class with the fields of the rclpy message class ``cls`` and its defaults."""
    if cls in _LIGHT:
        return _LIGHT[cls]
    fields = _fields(cls)
    names = [n for n, _ in fields]
    env: Dict[str, Any] = {'array': array, 'np': np}
    body = []
    for name, t in fields:
        kind, arg = _kind(t)
        if kind == 'basic':
            default = 'False' if arg == 'boolean' else '0.0' if arg in ('float', 'double') else '0'
            body.append(f'    self.{name} = {default}')
        elif kind == 'string':
            body.append(f"    self.{name} = ''")
        elif kind == 'nested':
            env[f'_C_{name}'] = _light_class(arg)
            body.append(f'    self.{name} = _C_{name}()')
        elif kind == 'seq':
            tn = arg[0]
            body.append(f'    self.{name} = []' if tn == 'boolean' else f"    self.{name} = array('{_BASIC[tn][2]}')")
        else:
            tn, size = arg
            body.append(f'    self.{name} = [False] * {size}' if tn == 'boolean'
                        else f'    self.{name} = np.zeros({size}, dtype=np.{np.dtype(_BASIC[tn][3]).name})')
    src = 'def __init__(self):\n' + ('\n'.join(body) or '    pass') + '\n'
    exec(compile(src, f'<wire {cls.__name__}.__init__>', 'exec'), env)   # noqa: S102 - generated from the type

    def __repr__(self):
        return f'{cls.__name__}(' + ', '.join(f'{n}={getattr(self, n)!r}' for n in names) + ')'

    light = type(cls.__name__, (), {'__slots__': tuple(names), '__init__': env['__init__'], '__repr__': __repr__,
                                    '__module__': __name__, '__qualname__': f'light.{cls.__name__}',
                                    '_fields': tuple(names), 'msg_class': cls})
    _LIGHT[cls] = light
    return light


# ---------------------------------------------------------------------------------------------- decoder
def _flush_decode(g: _Gen) -> None:
    st, size = g.struct_of_pending()
    g.lines.append(', '.join(e for e, _, _ in g.pending) + (',' if len(g.pending) == 1 else '')
                   + f' = {st}.unpack_from(b, p)')
    g.lines.append(f'p += {size}')


def _emit_decode(g: _Gen, cls, target: str) -> None:
    light = g.const(_light_class(cls), 'L')
    g.lines.append(f'{target} = _new({light})')

    for name, t in _fields(cls):
        kind, arg = _kind(t)
        if kind == 'basic':
            g.scalar(f'{target}.{name}', arg)
            continue
        g.flush()
        if kind == 'nested':
            sub = g.var('o')
            _emit_decode(g, arg, sub)
            g.lines.append(f'{target}.{name} = {sub}')
        elif kind == 'string':
            g.align(4)
            n = g.var('n')
            g.lines += [f'{n}, = _U32.unpack_from(b, p)', 'p += 4',
                        f'if {n} < 1 or p + {n} > len(b): raise WireError("string {name}: length " + str({n}))',
                        f'{target}.{name} = _utf8(b[p:p + {n} - 1])', f'p += {n}']
            g.unknown(1)
        elif kind == 'seq':
            tn, bound = arg
            code, size, tc, _ = _BASIC[tn]
            g.align(4)
            n = g.var('n')
            g.lines += [f'{n}, = _U32.unpack_from(b, p)', 'p += 4']
            if bound is not None:
                g.lines.append(f'if {n} > {bound}: raise WireError("{name}: " + str({n}) + " elements > {bound}")')
            if size > 1:
                g.lines.append(f'if {n}: p += (4 - p) % {size}')
            g.lines.append(f'if p + {n} * {size} > len(b): raise WireError("{name}: " + str({n}) + " elements")')
            if tn == 'boolean':
                g.lines.append(f'{target}.{name} = [x != 0 for x in b[p:p + {n}]]')
            else:
                v = g.var('a')
                g.lines += [f"{v} = _array('{tc}')", f'{v}.frombytes(b[p:p + {n} * {size}])',
                            f'{target}.{name} = {v}']
            g.lines.append(f'p += {n} * {size}')
            g.after_sequence(size)
        else:                                  # fixed array
            tn, count = arg
            code, size, tc, dtype = _BASIC[tn]
            g.align(size)
            if tn == 'boolean':
                g.lines.append(f'{target}.{name} = [x != 0 for x in b[p:p + {count}]]')
            else:
                dt = g.const(np.dtype(dtype).newbyteorder('<'), 'D')
                g.lines.append(f'{target}.{name} = _frombuffer(b, {dt}, {count}, p).astype({dt}.newbyteorder("="))')
            g.lines.append(f'p += {count * size}')
            g.advance(count * size)
    g.flush()


# ---------------------------------------------------------------------------------------------- encoder
def _flush_encode(g: _Gen) -> None:
    st, _ = g.struct_of_pending()
    g.lines.append(f'out += {st}.pack({", ".join(e for e, _, _ in g.pending)})')


def _emit_encode(g: _Gen, cls, src: str) -> None:
    for name, t in _fields(cls):
        kind, arg = _kind(t)
        expr = f'{src}.{name}'
        if kind == 'basic':
            g.scalar(expr, arg)
            continue
        g.flush()
        if kind == 'nested':
            sub = g.var('m')
            g.lines.append(f'{sub} = {expr}')
            _emit_encode(g, arg, sub)
        elif kind == 'string':
            g.align(4)
            g.lines.append(f'out += _str_bytes({expr})')
            g.unknown(1)
        elif kind == 'seq':
            tn, bound = arg
            code, size, tc, _ = _BASIC[tn]
            g.align(4)
            v, n = g.var('v'), g.var('n')
            g.lines += [f'{v} = {expr}', f'{n} = len({v})']
            if bound is not None:
                g.lines.append(f'if {n} > {bound}: raise ValueError("{name}: " + str({n}) + " elements > {bound}")')
            g.lines.append(f'out += _U32.pack({n})')
            if size > 1:
                g.lines.append(f'if {n}: out += _PAD[(4 - len(out)) % {size}]')
            g.lines.append(f'out += _bool_bytes({v})' if tn == 'boolean' else f"out += _seq_bytes({v}, '{tc}')")
            g.after_sequence(size)
        else:
            tn, count = arg
            code, size, tc, _ = _BASIC[tn]
            g.align(size)
            v = g.var('v')
            g.lines += [f'{v} = {expr}',
                        f'if len({v}) != {count}:',
                        f'    raise ValueError("{name}: " + str(len({v})) + " elements, not {count}")']
            g.lines.append(f'out += _bool_bytes({v})' if tn == 'boolean' else f"out += _seq_bytes({v}, '{tc}')")
            g.advance(count * size)
    g.flush()


def _utf8(raw: bytes) -> str:
    try:
        return raw.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise WireError(f'a string is not UTF-8: {exc}') from None


_ENV = {'_new': object.__new__, '_array': array, '_frombuffer': np.frombuffer, '_U32': struct.Struct('<I'),
        '_utf8': _utf8, 'WireError': WireError, '_PAD': _PAD, '_seq_bytes': _seq_bytes, '_bool_bytes': _bool_bytes,
        '_str_bytes': _str_bytes, 'struct': struct}
