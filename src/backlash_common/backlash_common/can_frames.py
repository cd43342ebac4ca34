"""The sensor-ECU side of the CAN pulse frames (issue 11): its timer and frame signals (ROS-free, shared).

:class:`EcuTimer` is a sensor ECU's free-running microsecond timer (an
offset and a drift against the time of the edges), :class:`PulseFrames`
the ``EdgeCount`` / ``LastEdgeTime`` signals of one tooth wheel's 1 ms
pulse frame (``config/can/backlash.dbc``), :func:`clamp_torque` the range
of the 16-bit 0.1 Nm torque signals. The simulated vehicle
(:mod:`powertrain_sim.can_plant`) and the data-set encoder
(:mod:`backlash_estimator.can_log`) build their frames with them: one
copy of what a sensor ECU sends.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

__all__ = ['EcuTimer', 'PulseFrames', 'clamp_torque', 'TIMER_MODULUS', 'COUNT_MODULUS', 'TORQUE_LIMIT']

#: the sensor ECU timer wraps at 2^32 us (71.6 min)
TIMER_MODULUS = 1 << 32
#: EdgeCount wraps at 2^16
COUNT_MODULUS = 1 << 16
#: Nm, range of the 16-bit 0.1 Nm signals
TORQUE_LIMIT = 3276.7


@dataclasses.dataclass(frozen=True)
class EcuTimer:
    """A sensor ECU's free-running microsecond timer against the plant's time.

    ``ticks(t) = offset_us + floor(t * (1 + drift_ppm * 1e-6) / 1 us)``,
    sent modulo 2^32.

    Attributes
    ----------
    offset_us : int
        Timer value at plant time 0 (us), in [0, 2^32).
    drift_ppm : float
        Rate error of the timer (ppm): positive runs fast. Within +-1000.
    """

    offset_us: int = 0
    drift_ppm: float = 0.0

    def __post_init__(self):
        if not (isinstance(self.offset_us, int) and 0 <= self.offset_us < TIMER_MODULUS):
            raise ValueError(f'ECU timer offset must be an integer within [0, 2^32) us, got {self.offset_us!r}')
        if not (math.isfinite(self.drift_ppm) and abs(self.drift_ppm) <= 1000.0):
            raise ValueError(f'ECU timer drift must be within [-1000, 1000] ppm, got {self.drift_ppm!r}')

    def ticks(self, t_ns: int) -> int:
        """Unwrapped timer value (us) at plant time ``t_ns`` (ns)."""
        return self.offset_us + math.floor(t_ns * (1.0 + self.drift_ppm * 1e-6) / 1000.0)

    def to_plant_ns(self, ticks_us: int) -> float:
        """Inverse of :meth:`ticks` for an unwrapped value (us): plant time (ns), within 1 us."""
        return (ticks_us - self.offset_us) * 1000.0 / (1.0 + self.drift_ppm * 1e-6)


class PulseFrames:
    """Edge count and latest-edge stamp of one tooth wheel, as its pulse frame carries them.

    Parameters
    ----------
    name : str
        Pulse frame name of the DBC (``'ENGINE_PULSES'``, ``'WHEEL_PULSES'``).
    timer : EcuTimer
        The sensor ECU's timer (stamps ``LastEdgeTime``).
    count_offset : int
        Initial edge count (edges).
    keep_edges : bool
        Keep every edge stamp (ns) in ``edges``.

    :meth:`add` the edges (stamps in ns of plant time) of each 1 ms step, then send :meth:`signals`:
    ``EdgeCount`` (cumulative, mod 2^16) and ``LastEdgeTime`` (ECU timer at the latest edge, mod 2^32 us;
    before the first edge the timer at time 0).
    """

    __slots__ = ('name', 'timer', 'count', 'last_edge_ns', 'edges')

    def __init__(self, name: str, timer: EcuTimer, count_offset: int, keep_edges: bool):
        self.name = name
        self.timer = timer
        self.count = int(count_offset)
        self.last_edge_ns: Optional[int] = None
        self.edges: Optional[list] = [] if keep_edges else None

    def add(self, stamps_ns: list) -> None:
        if stamps_ns:
            self.count += len(stamps_ns)
            self.last_edge_ns = stamps_ns[-1]
            if self.edges is not None:
                self.edges.extend(stamps_ns)

    def signals(self) -> dict:
        t = self.last_edge_ns if self.last_edge_ns is not None else 0
        return {'EdgeCount': self.count % COUNT_MODULUS, 'LastEdgeTime': self.timer.ticks(t) % TIMER_MODULUS}


def clamp_torque(u: float) -> float:
    """A torque (Nm) saturated to the range of the 16-bit 0.1 Nm signals, +-3276.7 Nm."""
    return min(max(u, -TORQUE_LIMIT), TORQUE_LIMIT)
