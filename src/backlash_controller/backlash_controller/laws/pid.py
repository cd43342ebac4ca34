"""``pid`` and ``pid_comp``: Paper I §3.1-3.2.

PID on the chassis acceleration (eq. 8) with b_D = 0 (no derivative kick
from the reference)::

    u_PID = kP (a_ref - a) + kI int (a_ref - a) dt - kD d/dt a_f        (8)

a_f is a low-passed by ``tau_d`` (the derivative's filter). Anti-windup by
back-calculation: after the arbiter's limits the integral is corrected by
``anti_windup`` x (u_applied - u_unlimited) each period (1: the unlimited
output is brought back onto the limit at once).

``pid_comp`` adds the shaft torque observer and compensator (eqs. 9-11)::

    T_g^ = (T_m - J_m s omega_m) / (tau_filt s + 1)                      (9)
    u_comp = K (tau_eng s + 1) / (tau_filt s + 1) T_g^                  (10)
    u = u_PID + u_comp                                                  (11)

implemented exactly as first-order low-passes: T_g^ = LP(T_m) - (J_m /
tau_filt)(omega_m - LP(omega_m)), u_comp = K (tau_eng / tau_filt T_g^ + (1 -
tau_eng / tau_filt) LP(T_g^)), every LP 1 / (tau_filt s + 1).

Bumpless transfer: ``reset`` sets the filters to the present signals and
the integral so that the next output equals u_prev.
"""
from __future__ import annotations

import dataclasses

from backlash_estimator.params import ParamSpec, ValidatedParams

from ..base import CONTACT, Controller, LowPass

__all__ = ['PID', 'PIDParams', 'PIDComp', 'PIDCompParams']

_GAIN = ParamSpec('gain', lambda v: v >= 0, '>= 0')


@dataclasses.dataclass(frozen=True)
class PIDParams(ValidatedParams):
    """Tuning of the PID of eq. 8 (gains per m/s^2 of acceleration error)."""

    kp: float = 20.0            #: proportional gain (Nm / (m/s^2))
    ki: float = 150.0           #: integral gain (Nm / (m/s^2) / s)
    kd: float = 0.5             #: derivative gain (Nm / (m/s^3))
    tau_d: float = 0.02         #: derivative filter (s)
    anti_windup: float = 1.0    #: back-calculation fraction per period (-)

    SOURCE = 'controller pid'
    SPEC = {
        'kp': ParamSpec('proportional gain (Nm/(m/s^2))', lambda v: v >= 0, '>= 0'),
        'ki': ParamSpec('integral gain (Nm/(m/s^2)/s)', lambda v: v >= 0, '>= 0'),
        'kd': ParamSpec('derivative gain (Nm/(m/s^3))', lambda v: v >= 0, '>= 0'),
        'tau_d': ParamSpec('derivative filter time constant (s)', lambda v: 0 <= v <= 1, 'within [0, 1] s'),
        'anti_windup': ParamSpec('back-calculation fraction per period', lambda v: 0 <= v <= 1, 'within [0, 1]'),
    }


@dataclasses.dataclass(frozen=True)
class PIDCompParams(PIDParams):
    """Tuning of the PID with shaft torque compensator (eqs. 8-11)."""

    K: float = 0.5              #: compensator gain (-)
    tau_filt: float = 0.05      #: observer filter time constant (s)

    SOURCE = 'controller pid_comp'
    SPEC = dict(PIDParams.SPEC, **{
        'K': ParamSpec('compensator gain (-)', lambda v: -2 <= v <= 2, 'within [-2, 2]'),
        'tau_filt': ParamSpec('observer filter time constant (s)', lambda v: 0 < v <= 1, 'within (0, 1] s'),
    })


class PID(Controller):
    """PID on the chassis acceleration (Paper I eq. 8)."""

    name = 'pid'

    def __init__(self, vehicle, params: PIDParams = PIDParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        self.integral = 0.0
        self._af = LowPass(params.tau_d, dt)
        self._af_prev = None
        self._u_unlim = 0.0
        self._resume = None      # u_prev of a pending bumpless transfer

    def reset(self, inp, u_prev: float) -> None:
        self._af.y = inp.accel
        self._af_prev = inp.accel
        self._resume = float(u_prev)

    def _extra(self, inp) -> float:
        """Torque added to the PID's (0 here; the compensator in pid_comp)."""
        return 0.0

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        p = self.params
        e = a_ref - inp.accel
        af = self._af(inp.accel)
        d = 0.0 if self._af_prev is None else -p.kd * (af - self._af_prev) / self.dt   # b_D = 0
        self._af_prev = af
        extra = self._extra(inp)
        if self._resume is not None:          # bumpless: the integral takes up the difference
            self.integral = self._resume - p.kp * e - d - extra
            self._resume = None
        else:
            self.integral += p.ki * e * self.dt
        self._u_unlim = p.kp * e + self.integral + d + extra                            # (8), (11)
        return self._u_unlim

    def track(self, u_applied: float) -> None:
        self.integral += self.params.anti_windup * (u_applied - self._u_unlim)


class PIDComp(PID):
    """PID with the shaft torque observer and compensator (Paper I eqs. 9-11)."""

    name = 'pid_comp'

    def __init__(self, vehicle, params: PIDCompParams = PIDCompParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        tf = params.tau_filt
        self._tm = LowPass(tf, dt)
        self._wm = LowPass(tf, dt)
        self._tg = LowPass(tf, dt)
        self._init = False
        self.t_g = 0.0
        self.u_comp = 0.0

    def _start_filters(self, inp) -> None:
        self._tm.y, self._wm.y, self._tg.y = inp.t_m, inp.omega_m, inp.t_m
        self._init = True

    def reset(self, inp, u_prev: float) -> None:
        self._start_filters(inp)
        super().reset(inp, u_prev)

    def _extra(self, inp) -> float:
        p, v = self.params, self.vehicle
        if not self._init:
            self._start_filters(inp)
        self.t_g = self._tm(inp.t_m) - v.J_m / p.tau_filt * (inp.omega_m - self._wm(inp.omega_m))  # (9)
        r = v.tau_eng / p.tau_filt
        self.u_comp = p.K * (r * self.t_g + (1.0 - r) * self._tg(self.t_g))                         # (10)
        return self.u_comp
