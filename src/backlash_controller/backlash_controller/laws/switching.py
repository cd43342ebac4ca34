"""``switching`` and ``switching_mod``: the active switching controllers of Paper I §3.3-3.4.

``switching`` (Tao 1999), designed for a rigid shaft without engine
dynamics. Contact mode follows the acceleration request (eq. 12)::

    u_CO = b0 omega_m + J0 (i a_ref,l - k1 (omega_m - i omega_ref)
                            - k2 (theta_m - i theta_ref - i theta_i)) + T_l / i     (12)

with J0 = J_m + J_l / i^2, b0 = b_m + b_l / i^2 (motor-side totals), a_ref,l
= a_ref / r the requested load angular acceleration, and the load reference
omega_ref, theta_ref its integrals, started at the present state whenever
contact mode begins (and re-anchored while the request is limited, so
they cannot wind up). T_l / i, the road load the thesis's design model
lacks, is added when the load is known (truth, or the state estimator's
T_l). Backlash mode steers the engine side onto the wheel side (eq. 14)::

    u_BL = b_m omega_m + J_m (i a_l - k3 (omega_m - i omega_l)
                              - k4 (theta_m - i theta_l - i theta_i))               (14)

with a_l the load's angular acceleration and theta_i the target side
+-(alpha + landing_offset): the offset makes the engine arrive with a
small speed instead of creeping up to the contact.

``switching_mod`` re-derives the backlash-mode law for the engine lag
(eq. 17), giving the error polynomial s^3 + k7 s^2 + k6 s + k5::

    u_BL,Mod = a11 omega_m + a10 theta_m + a20 T_m + b2 i a_l + b1 i omega_l
               + b0 i (theta_l + theta_i)                                          (17)

a11 = tau (b_m k7 - b_m^2 / J_m - J_m k6), a10 = -k5 J_m tau,
a20 = 1 + b_m tau / J_m - k7 tau, b2 = J_m tau k7, b1 = J_m tau k6,
b0 = J_m tau k5 (tau = tau_eng), and uses the PID with torque compensator
(eq. 11) in contact; when contact mode begins the PID's integral starts at
the driver's demand (a step the arbiter's bumpless slew bounds), so the
acceleration rises at once instead of integrating up from the gap law's
braking torque. Both switch on the mode the arbiter decides from
|theta_d| >= alpha (eqs. 16, 18), with hysteresis.
"""
from __future__ import annotations

import dataclasses
import math

from backlash_estimator.params import ParamSpec, ValidatedParams

from ..base import BACKLASH, CONTACT, Controller
from .pid import PIDComp, PIDCompParams

__all__ = ['Switching', 'SwitchingParams', 'SwitchingMod', 'SwitchingModParams', 'backlash_mod_law']

_POS = lambda v: v > 0  # noqa: E731


@dataclasses.dataclass(frozen=True)
class SwitchingParams(ValidatedParams):
    """Tuning of the simple switching controller (eqs. 12-16)."""

    k1: float = 40.0               #: contact: speed-error gain (1/s)
    k2: float = 400.0              #: contact: position-error gain (1/s^2)
    k3: float = 60.0               #: backlash: speed-error gain (1/s)
    k4: float = 900.0              #: backlash: position-error gain (1/s^2)
    landing_offset: float = 0.01   #: aim this far beyond the contact (rad, shaft side)
    gap_at_tip: bool = False       #: the gap-mode law from the tip-in/out on (see the arbiter)

    SOURCE = 'controller switching'
    SPEC = {
        'k1': ParamSpec('contact speed-error gain (1/s)', _POS, '> 0'),
        'k2': ParamSpec('contact position-error gain (1/s^2)', _POS, '> 0'),
        'k3': ParamSpec('backlash speed-error gain (1/s)', _POS, '> 0'),
        'k4': ParamSpec('backlash position-error gain (1/s^2)', _POS, '> 0'),
        'landing_offset': ParamSpec('aim beyond the contact (rad)', lambda v: 0 <= v <= 0.2, 'within [0, 0.2] rad'),
    }


@dataclasses.dataclass(frozen=True)
class SwitchingModParams(PIDCompParams):
    """Tuning of the modified switching controller (eqs. 17-18, PID + compensator in contact)."""

    k5: float = 8.0e3              #: backlash: s^0 coefficient (1/s^3) (triple pole at -20/s)
    k6: float = 1.2e3              #: backlash: s^1 coefficient (1/s^2)
    k7: float = 60.0               #: backlash: s^2 coefficient (1/s)
    landing_offset: float = 0.01   #: aim this far beyond the contact (rad)
    gap_at_tip: bool = False       #: the gap-mode law from the tip-in/out on (see the arbiter)

    SOURCE = 'controller switching_mod'
    SPEC = dict(PIDCompParams.SPEC, **{
        'k5': ParamSpec('backlash s^0 coefficient (1/s^3)', _POS, '> 0'),
        'k6': ParamSpec('backlash s^1 coefficient (1/s^2)', _POS, '> 0'),
        'k7': ParamSpec('backlash s^2 coefficient (1/s)', _POS, '> 0'),
        'landing_offset': ParamSpec('aim beyond the contact (rad)', lambda v: 0 <= v <= 0.2, 'within [0, 0.2] rad'),
    })


def backlash_mod_law(v, inp, side: int, k5: float, k6: float, k7: float, offset: float) -> float:
    """Eq. 17: the backlash-mode law with engine dynamics (Nm)."""
    tau, jm, bm, i = v.tau_eng, v.J_m, v.b_m, v.i
    theta_i = side * (inp.alpha + offset)
    a11 = tau * (bm * k7 - bm * bm / jm - jm * k6)
    a10 = -k5 * jm * tau
    a20 = 1.0 + bm * tau / jm - k7 * tau
    b2 = jm * tau * k7
    b1 = jm * tau * k6
    b0 = jm * tau * k5
    a_l = inp.accel / v.r_wheel
    return (a11 * inp.omega_m + a10 * inp.theta_m + a20 * inp.t_m + b2 * i * a_l + b1 * i * inp.omega_l
            + b0 * i * (inp.theta_l + theta_i))


class Switching(Controller):
    """Simple active switching controller (Tao 1999; Paper I eqs. 12-16)."""

    name = 'switching'
    switching = True

    def __init__(self, vehicle, params: SwitchingParams = SwitchingParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        v = vehicle
        self.J0 = v.J_m + v.J_l / v.i ** 2
        self.b0 = v.b_m + v.b_l / v.i ** 2
        self._ref = None          # (theta_ref, omega_ref) of the load, contact mode
        self._u = 0.0

    def reset(self, inp, u_prev: float) -> None:
        self._ref = None

    def _anchor(self, inp, theta_i: float) -> None:
        self._ref = [inp.theta_m / self.vehicle.i - theta_i, inp.omega_m / self.vehicle.i]

    def _contact(self, inp, a_ref: float, side: int) -> float:
        v, p = self.vehicle, self.params
        theta_i = side * inp.alpha
        if self._ref is None:
            self._anchor(inp, theta_i)
        th_ref, om_ref = self._ref
        a_ref_l = a_ref / v.r_wheel
        t_l = inp.t_l if math.isfinite(inp.t_l) else 0.0
        u = (self.b0 * inp.omega_m + t_l / v.i
             + self.J0 * (v.i * a_ref_l - p.k1 * (inp.omega_m - v.i * om_ref)
                          - p.k2 * (inp.theta_m - v.i * th_ref - v.i * theta_i)))        # (12)
        self._ref = [th_ref + om_ref * self.dt + 0.5 * a_ref_l * self.dt ** 2, om_ref + a_ref_l * self.dt]
        return u

    def _backlash(self, inp, side: int) -> float:
        v, p = self.vehicle, self.params
        theta_i = side * (inp.alpha + p.landing_offset)
        a_l = inp.accel / v.r_wheel
        return v.b_m * inp.omega_m + v.J_m * (v.i * a_l - p.k3 * (inp.omega_m - v.i * inp.omega_l)
                                              - p.k4 * (inp.theta_m - v.i * inp.theta_l - v.i * theta_i))  # (14)

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        if mode == BACKLASH:
            self._ref = None      # contact mode starts afresh at the next contact
            self.mode = BACKLASH
            self._u = self._backlash(inp, side)
        else:
            self.mode = CONTACT
            self._u = self._contact(inp, a_ref, side)
        return self._u

    def track(self, u_applied: float) -> None:
        if self.mode == CONTACT and self._ref is not None and abs(u_applied - self._u) > 1e-9:
            self._ref = None      # limited: re-anchor the reference at the next period


class SwitchingMod(Controller):
    """Modified switching controller (Paper I eqs. 17-18)."""

    name = 'switching_mod'
    switching = True

    def __init__(self, vehicle, params: SwitchingModParams = SwitchingModParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        fields = {f.name for f in dataclasses.fields(PIDCompParams)}
        self.contact_law = PIDComp(vehicle, PIDCompParams(**{k: getattr(params, k) for k in fields}), dt)
        self._u = 0.0

    def reset(self, inp, u_prev: float) -> None:
        self.contact_law.reset(inp, u_prev)
        self.mode = CONTACT

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        p = self.params
        if mode == BACKLASH:
            self.mode = BACKLASH
            self._u = backlash_mod_law(self.vehicle, inp, side, p.k5, p.k6, p.k7, p.landing_offset)  # (17)
        else:
            if self.mode == BACKLASH:       # entering contact: the PID starts from the demand
                self.contact_law.reset(inp, demand)   # (the arbiter slews u there, bounded)
            self.mode = CONTACT
            self._u = self.contact_law.update(inp, a_ref, demand)
        return self._u

    def track(self, u_applied: float) -> None:
        if self.mode == CONTACT:
            self.contact_law.track(u_applied)
        self._u = u_applied
