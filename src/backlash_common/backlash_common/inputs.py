"""Checks on inputs that come from outside a node: stamps, sequence counters, ranges.

ROS-free, so the nodes, the replay and the tests share one copy. Every
check counts what it rejects, under a name that the nodes put on
``/diagnostics`` as it is.

- :class:`StampGate` -- a stamp must not lie further in the future than a
  tolerance on the receiving node's clock, and must not go backwards (a
  stamp far in the future would otherwise block every later message of the
  stream: "backwards" is judged against the last *accepted* stamp, and a
  future stamp is never accepted).
- :class:`SeqCounter` -- a rolling ``uint32`` message counter: messages
  lost (gaps), repeated or out of order, and publisher restarts.
- :func:`check_torque` -- a torque request against the vehicle's range:
  used, clamped (slightly outside) or rejected (non-finite, or further
  outside than a margin: corrupted, not a command).
"""
from __future__ import annotations

import math
from typing import Optional

__all__ = ['StampGate', 'SeqCounter', 'check_torque', 'TorqueCheck', 'SEQ_MOD']

SEQ_MOD = 1 << 32


class StampGate:
    """Accept or reject message stamps of one input stream.

    Parameters
    ----------
    name : str
        Prefix of the counter names (for example ``'pedal'`` gives
        ``pedal_stamp_future`` and ``pedal_stamp_backwards``).
    future_tolerance : float
        How far (s) a stamp may lie ahead of the node's clock. Stamps of
        one machine's clock differ by the transport latency (ms); a sensor
        ECU's clock may differ by its synchronisation error. Default 0.5 s.
    allow_equal : bool
        Accept a stamp equal to the last accepted one (streams that may
        repeat an instant, e.g. a re-sent command); else it counts as
        backwards.

    Attributes
    ----------
    last_ns : int
        Last accepted stamp (ns), -1 before any.
    counters : dict
        ``<name>_stamp_future``, ``<name>_stamp_backwards``.
    """

    def __init__(self, name: str, future_tolerance: float = 0.5, allow_equal: bool = False):
        if not (math.isfinite(future_tolerance) and future_tolerance >= 0):
            raise ValueError(f'{name}: future tolerance must be a finite number >= 0, got '
                             f'{future_tolerance!r}')
        self.name = name
        self.tolerance_ns = int(round(future_tolerance * 1e9))
        self.allow_equal = allow_equal
        self.last_ns = -1
        self.k_future = f'{name}_stamp_future'
        self.k_back = f'{name}_stamp_backwards'
        self.counters = {self.k_future: 0, self.k_back: 0}

    def accept(self, stamp_ns: int, now_ns: Optional[int]) -> bool:
        """True if the stamp is acceptable (and becomes the last accepted one).

        ``now_ns`` is the node clock (ns); None or <= 0 (a simulated clock
        that has not started) skips the future check.
        """
        if now_ns is not None and now_ns > 0 and stamp_ns > now_ns + self.tolerance_ns:
            self.counters[self.k_future] += 1
            return False
        if stamp_ns < self.last_ns or (stamp_ns == self.last_ns and not self.allow_equal):
            self.counters[self.k_back] += 1
            return False
        self.last_ns = stamp_ns
        return True

    @property
    def rejected(self) -> int:
        """Stamps rejected so far (-)."""
        return self.counters[self.k_future] + self.counters[self.k_back]


class SeqCounter:
    """Loss accounting of a rolling uint32 message counter.

    A step of +1 is normal (also across the wrap at 2^32); +n (n <
    ``restart_gap``) means n - 1 messages lost; 0 or a small step back a
    repeated or reordered message; a step back to 0, or a jump of
    ``restart_gap`` or more either way, a restarted publisher (its counter
    began again): counted, not taken as loss.

    Attributes
    ----------
    counters : dict
        ``<name>_lost``, ``<name>_repeated``, ``<name>_restarts``.
    """

    def __init__(self, name: str, restart_gap: int = 100_000):
        self.name = name
        self.restart_gap = int(restart_gap)
        self.last: Optional[int] = None
        self.k_lost = f'{name}_lost'
        self.k_rep = f'{name}_repeated'
        self.k_restart = f'{name}_restarts'
        self.counters = {self.k_lost: 0, self.k_rep: 0, self.k_restart: 0}

    def push(self, seq: int) -> int:
        """Account for message ``seq``; returns the messages lost just before it (-)."""
        seq = int(seq) % SEQ_MOD
        last, self.last = self.last, seq
        if last is None:
            return 0
        step = (seq - last) % SEQ_MOD
        if step == 1:
            return 0
        if 1 < step < self.restart_gap:
            self.counters[self.k_lost] += step - 1
            return step - 1
        if step == 0 or (SEQ_MOD - step < self.restart_gap and seq != 0):
            self.counters[self.k_rep] += 1     # repeated, or a little back: reordered
            self.last = last                   # keep counting from the newer one
            return 0
        # counting from 0 again, or a jump (either way) no loss explains: a new publisher
        self.counters[self.k_restart] += 1
        return 0

    @property
    def lost(self) -> int:
        """Messages lost so far (-)."""
        return self.counters[self.k_lost]


class TorqueCheck:
    """Outcome of :func:`check_torque`: ``value`` (None: rejected) and ``reason``."""

    __slots__ = ('value', 'reason')

    def __init__(self, value: Optional[float], reason: str):
        self.value = value
        self.reason = reason


def check_torque(u: float, u_min: float, u_max: float, margin: float) -> TorqueCheck:
    """A torque request against the vehicle's request range [u_min, u_max] (Nm).

    Inside: used as it is (reason ``''``). Outside by at most ``margin`` Nm:
    clamped to the range, as the engine would (``'clamped'``). Non-finite
    (``'nonfinite'``) or further outside (``'out_of_range'``): rejected,
    ``value`` None -- such a value is a corrupted message, not a command the
    engine could have followed.
    """
    try:
        u = float(u)
    except (TypeError, ValueError):
        return TorqueCheck(None, 'nonfinite')
    if not math.isfinite(u):
        return TorqueCheck(None, 'nonfinite')
    if u_min <= u <= u_max:
        return TorqueCheck(u, '')
    if u_min - margin <= u <= u_max + margin:
        return TorqueCheck(min(max(u, u_min), u_max), 'clamped')
    return TorqueCheck(None, 'out_of_range')
