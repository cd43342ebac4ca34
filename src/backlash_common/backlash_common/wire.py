"""Messages on the wire without rclpy's Python message classes: CDR bytes <-> light objects.

Why: message handling, not arithmetic, is the in-vehicle nodes' cost, and rclpy's Python message
classes are much of it. In a tight loop on the project machine rclpy's ``deserialize_message`` takes
10-27 us per message of the hot types, the decoder here 1-7 us (encode 1-6 us). Between two
processes (four 100 Hz topics, the events executor; ``make bench`` suite ``wire``) a subscriber
spent 119 / 170 us of CPU per message with the classes and 106 / 114 us with this decoder in two
alternated runs; a subscriber that only takes the raw bytes (no decoding) 97-106 us, one that builds
the classes 181-207 us. In the real-time graph (interleaved 60 s runs) the in-vehicle nodes went
from 0.71-0.75 to 0.58-0.61 cores (BENCHMARKS.md, "Messages as CDR bytes"). The hot topics
of the in-vehicle nodes (100 Hz each) therefore travel as CDR bytes, decoded and encoded here.

:func:`codec` gives the :class:`Codec` of a message class (cached): a decoder and an encoder
generated once from the class's field types (``SLOT_TYPES``, :mod:`.wire_gen`), as rclpy's own type
support is generated, and a light class with the same fields.

- :meth:`Codec.decode` turns the bytes of a raw subscription into an instance of the light class
  whose fields hold what rclpy's class would: ``int``, ``float``, ``bool``, ``str``, ``array.array``
  for numeric sequences (same type codes), ``list`` of ``bool`` for ``boolean[]``, NumPy arrays for
  fixed-size numeric arrays, nested light objects for nested messages (``header.stamp.sec``). A
  callback written for rclpy's messages reads them unchanged.
- :meth:`Codec.encode` turns any object with the fields (a light object, or an rclpy message) into
  CDR bytes that rclpy's ``deserialize_message`` reads back to the same fields (tested for every
  ``backlash_msgs`` type), which ``Publisher.publish`` sends as they are. (They differ from
  ``serialize_message``'s only where Fast DDS leaves bytes unset: the padding, which it does not
  zero, and a few bytes it adds at the end.)
- :meth:`Codec.new` makes a light object with rclpy's default values.

The layout is plain CDR (XCDR1), little endian, as Fast DDS writes it for ROS 2: a 4-byte
encapsulation header (``00 01 00 00``), then each field aligned to its own size from the end of that
header; strings as ``uint32`` length (the terminating NUL counted), bytes, NUL; sequences as a
``uint32`` count and the elements. Supported field types: the numeric and boolean basic types,
strings, nested messages, unbounded and bounded sequences and fixed arrays of numeric and boolean
types (what ``backlash_msgs`` uses); a class with other fields (``octet`` and ``char``, which rclpy
holds as ``bytes`` and ``str``, wide strings, sequences of messages) raises ``TypeError`` in
:func:`codec`.

Bad input: :meth:`Codec.decode` raises :class:`WireError` (a ``ValueError``) for bytes too short,
a foreign encapsulation (big endian, XCDR2) or a string that is not UTF-8; the nodes count it as a
rejected message, as a failed check of a decoded one.
"""
from __future__ import annotations

from typing import Any, Callable, Dict

from .wire_gen import (_ENV, ENCAPSULATION, WireError, _emit_decode, _emit_encode, _flush_decode, _flush_encode,
                       _Gen, _light_class)

__all__ = ['Codec', 'WireError', 'codec', 'set_header', 'ENCAPSULATION']


class Codec:
    """Decoder, encoder and light class of one rclpy message class (see the module docstring).

    Parameters
    ----------
    msg_class : type
        An rclpy message class (``backlash_msgs.msg.PulseEvents``, ...).
    """

    def __init__(self, msg_class):
        self.msg_class = msg_class
        self.light = _light_class(msg_class)
        self.decode: Callable[[bytes], Any] = self._build_decoder()
        self.encode: Callable[[Any], bytes] = self._build_encoder()

    def _build_decoder(self):
        g = _Gen('p += (4 - p) % {a}', 'p += {pad}', _flush_decode)
        _emit_decode(g, self.msg_class, 'o')
        body = '\n'.join('        ' + line for line in g.lines)
        src = (f'def decode(b):\n'
               f'    """CDR bytes -> a light {self.msg_class.__name__}."""\n'
               f'    if b[:4] != _ENC:\n'
               f'        raise WireError("not a little-endian CDR message (encapsulation "\n'
               f'                        + bytes(b[:4]).hex() + ")")\n'
               f'    p = 4\n'
               f'    try:\n{body}\n'
               f'    except WireError:\n'
               f'        raise\n'
               f'    except (struct.error, ValueError) as exc:\n'
               f'        raise WireError("{self.msg_class.__name__}: " + str(len(b)) + " bytes are too few: "'
               f' + str(exc)) from None\n'
               f'    return o\n')
        return self._compile(src, g, 'decode')

    def _build_encoder(self):
        g = _Gen('out += _PAD[(4 - len(out)) % {a}]', 'out += _PAD[{pad}]', _flush_encode)
        _emit_encode(g, self.msg_class, 'm')
        body = '\n'.join('    ' + line for line in g.lines)
        src = (f'def encode(m):\n'
               f'    """A {self.msg_class.__name__} (light or rclpy) -> CDR bytes."""\n'
               f'    out = bytearray(_ENC)\n{body}\n'
               f'    return bytes(out)\n')
        return self._compile(src, g, 'encode')

    def _compile(self, src: str, g: _Gen, name: str):
        env = dict(_ENV, _ENC=ENCAPSULATION, **g.names)
        exec(compile(src, f'<wire {self.msg_class.__name__}.{name}>', 'exec'), env)   # noqa: S102 - generated
        return env[name]

    def new(self):
        """A light message with rclpy's default field values."""
        return self.light()


_CODECS: Dict[type, Codec] = {}
_NS = 1_000_000_000


def set_header(msg, stamp_ns: int, frame_id: str) -> None:
    """Stamp a message's ``header`` (light or rclpy) with ``stamp_ns`` (ns) and ``frame_id``, in place
    (no ``builtin_interfaces/Time`` object built, unlike ``backlash_common.ros.ns_to_time``)."""
    header = msg.header
    header.stamp.sec, header.stamp.nanosec = divmod(stamp_ns, _NS)
    header.frame_id = frame_id


def codec(msg_class) -> Codec:
    """The (cached) :class:`Codec` of an rclpy message class."""
    c = _CODECS.get(msg_class)
    if c is None:
        c = _CODECS[msg_class] = Codec(msg_class)
    return c
