"""Common interface of the control laws, and their small building blocks.

Every law runs at a fixed control period ``dt`` and is called once per
period::

    u_unlimited, mode = law.update(inp, a_ref, demand, mode_hint)
    law.track(u_applied)          # after the arbiter's limits (anti-windup)

``inp`` is a :class:`~.signals.ControlInput`, ``a_ref`` the requested chassis
acceleration (m/s^2), ``demand`` the driver's feed-forward torque for it
(Nm), ``mode_hint`` the mechanical mode the arbiter decided ('contact' or
'backlash', with hysteresis) and the target side (+1 / -1). ``reset(inp,
u_prev)`` initialises the law's states so that its next output continues
from ``u_prev`` (bumpless transfer), used whenever the law is activated.
"""
from __future__ import annotations

import math
from typing import Optional

from .signals import ControlInput

__all__ = ['Controller', 'LowPass', 'CONTACT', 'BACKLASH']

CONTACT = 'contact'
BACKLASH = 'backlash'


class LowPass:
    """First-order low-pass 1 / (tau s + 1), discretised exactly for a held input.

    y[k+1] = y[k] + (1 - exp(-dt / tau)) (x[k] - y[k]); tau = 0 passes x through.
    """

    __slots__ = ('a', 'y')

    def __init__(self, tau: float, dt: float, y0: float = 0.0):
        if not (math.isfinite(tau) and tau >= 0):
            raise ValueError(f'low-pass: tau must be >= 0, got {tau!r}')
        self.a = 1.0 if tau == 0 else 1.0 - math.exp(-dt / tau)
        self.y = y0

    def __call__(self, x: float) -> float:
        self.y += self.a * (x - self.y)
        return self.y


class Controller:
    """Base of the control laws.

    Parameters
    ----------
    vehicle : Vehicle
        The controller's model of the car.
    params : dataclass
        The law's tuning (a ``ValidatedParams`` subclass).
    dt : float
        Control period (s).
    """

    name = 'base'
    switching = False  #: whether the law has a backlash-mode part (uses the mode)
    step_budget_ms = 2.0   #: CPU time budget of one update() (ms): the arbiter node's control_step budget
    #: what ran in the last update(), for a law of several parts (the MPC laws: 'phase1', 'phase2', 'lq',
    #: 'backup', 'timeout'); None: the law does not say (the arbiter counts the periods per status)
    last_status: Optional[str] = None

    def __init__(self, vehicle, params, dt: float):
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f'{self.name}: control period must be > 0, got {dt!r}')
        self.vehicle = vehicle
        self.params = params
        self.dt = float(dt)
        self.mode = CONTACT

    def reset(self, inp: ControlInput, u_prev: float) -> None:
        """Initialise the states so that the next output continues from u_prev (Nm)."""

    def update(self, inp: ControlInput, a_ref: float, demand: float,
               mode: str = CONTACT, side: int = 1) -> float:
        """Unlimited torque request (Nm) for this period."""
        raise NotImplementedError

    def track(self, u_applied: float) -> None:
        """The request actually sent after limits and slew (Nm): anti-windup."""
