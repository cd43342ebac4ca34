"""``industrial``: the "state of the art" fixed-wait strategy (thesis §3.1, Fig. 3.2).

No feedback of the backlash state. When the driver's torque demand changes
sign, the request goes to a small torque of the new sign (``hold_torque``)
and stays there for ``t_wait`` (0.25 s in the thesis), long enough for the
backlash to be traversed; then it follows the demand, rate limited
(``rate_limit``). A demand counts as having changed sign once it is more
than ``demand_hysteresis`` beyond zero on the other side.
"""
from __future__ import annotations

import dataclasses

from backlash_estimator.params import ParamSpec, ValidatedParams

from ..base import CONTACT, Controller

__all__ = ['Industrial', 'IndustrialParams']


@dataclasses.dataclass(frozen=True)
class IndustrialParams(ValidatedParams):
    """Tuning of the fixed-wait strategy."""

    t_wait: float = 0.25             #: hold time after a sign change (s)
    hold_torque: float = 5.0         #: torque held during the wait (Nm), with the new sign
    rate_limit: float = 1000.0       #: largest change of the request when following (Nm/s)
    demand_hysteresis: float = 2.0   #: demand beyond zero that counts as a sign change (Nm)

    SOURCE = 'controller industrial'
    SPEC = {
        't_wait': ParamSpec('hold time after a sign change (s)', lambda v: 0 <= v <= 5, 'within [0, 5] s'),
        'hold_torque': ParamSpec('torque held during the wait (Nm)', lambda v: 0 <= v <= 100, 'within [0, 100] Nm'),
        'rate_limit': ParamSpec('largest change of the request (Nm/s)', lambda v: v > 0, '> 0'),
        'demand_hysteresis': ParamSpec('demand beyond zero for a sign change (Nm)', lambda v: v >= 0, '>= 0'),
    }


class Industrial(Controller):
    """Fixed-wait backlash strategy; ``mode`` is 'follow' or 'wait'."""

    name = 'industrial'

    def __init__(self, vehicle, params: IndustrialParams = IndustrialParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        self.side = -1
        self.u = 0.0
        self.wait_until = -1.0
        self.mode = 'follow'

    def reset(self, inp, u_prev: float) -> None:
        self.u = float(u_prev)
        self.side = 1 if u_prev >= 0 else -1
        self.wait_until = -1.0
        self.mode = 'follow'

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        p = self.params
        if demand * self.side < -p.demand_hysteresis:     # the demand changed sign
            self.side = -self.side
            self.wait_until = inp.t + p.t_wait
        if inp.t < self.wait_until - 1e-9:
            self.mode = 'wait'
            return self.side * p.hold_torque
        self.mode = 'follow'
        du = p.rate_limit * self.dt
        return min(max(demand, self.u - du), self.u + du)

    def track(self, u_applied: float) -> None:
        self.u = float(u_applied)
