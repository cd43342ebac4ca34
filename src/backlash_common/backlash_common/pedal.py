"""Accelerator pedal map: pedal position <-> requested chassis acceleration.

A linear map, documented so that calibration engineers can replace it::

    a_ref = a_released + pedal * (a_full - a_released),  pedal in [0, 1]

with a_released = -1.0 m/s^2 (the strongest engine braking at released
pedal the estimation drive asks for, -0.9 m/s^2, is on the map; the
tip-in's -0.5 m/s^2 of SPEC section 6 is pedal 0.125) and a_full = 3.0 m/s^2. A pedal outside [0, 1] is
clamped; a non-finite pedal is refused by the caller (see the arbiter).
"""
from __future__ import annotations

import dataclasses
import math

__all__ = ['PedalMap']


@dataclasses.dataclass(frozen=True)
class PedalMap:
    """Linear pedal map.

    Attributes
    ----------
    a_released : float
        Requested acceleration at released pedal (m/s^2).
    a_full : float
        Requested acceleration at full pedal (m/s^2).
    """

    a_released: float = -1.0
    a_full: float = 3.0

    def __post_init__(self):
        if not (math.isfinite(self.a_released) and math.isfinite(self.a_full)
                and self.a_full > self.a_released):
            raise ValueError(f'pedal map: a_full ({self.a_full}) must be finite and above '
                             f'a_released ({self.a_released})')

    def accel(self, pedal: float) -> float:
        """Requested acceleration (m/s^2) for a pedal position (clamped to [0, 1])."""
        p = min(max(pedal, 0.0), 1.0)
        return self.a_released + p * (self.a_full - self.a_released)

    def pedal(self, accel: float) -> float:
        """Pedal position giving ``accel`` (clamped to [0, 1])."""
        p = (accel - self.a_released) / (self.a_full - self.a_released)
        return min(max(p, 0.0), 1.0)
