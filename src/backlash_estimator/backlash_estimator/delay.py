"""Delay line for the control signal: u(t - L_e) from a log of requests."""
from __future__ import annotations

import bisect
import math

__all__ = ['DelayLine']


class DelayLine:
    """Piecewise-constant signal from time-stamped samples.

    ``value_at(t)`` is the last sample with stamp <= t. Samples must come in
    time order; one older than the newest is dropped (returns False).
    History is pruned relative to the last instant asked for (minus
    ``horizon``), never relative to the newest sample: a consumer that lags
    behind its inputs (a node with a backlog of angle messages while the
    torque requests are already further on) still gets the right value.

    Parameters
    ----------
    delay : float
        The delay the caller will ask for (s); history is kept for
        ``delay + horizon``.
    horizon : float
        Extra history kept (s).
    """

    def __init__(self, delay: float = 0.0, horizon: float = 1.0):
        self.keep = delay + horizon
        self.times: list[float] = []
        self.values: list[float] = []
        self._asked = -math.inf

    def push(self, t: float, u: float) -> bool:
        """Add sample u (at time t); False if out of order or non-finite."""
        if not (math.isfinite(t) and math.isfinite(u)):
            return False
        if self.times and t < self.times[-1]:
            return False
        self.times.append(t)
        self.values.append(u)
        limit = self._asked - self.keep
        if len(self.times) > 256 and self.times[0] < limit:
            cut = bisect.bisect_left(self.times, limit) - 1
            if cut > 0:
                del self.times[:cut]
                del self.values[:cut]
        return True

    def value_at(self, t: float, default: float = math.nan) -> float:
        """The signal at time t (the last sample at or before t)."""
        if t > self._asked:
            self._asked = t
        k = bisect.bisect_right(self.times, t) - 1
        if k < 0:
            return self.values[0] if self.values else default
        return self.values[k]

    @property
    def last_time(self) -> float:
        """Stamp of the newest sample (s), -inf if none."""
        return self.times[-1] if self.times else -math.inf
