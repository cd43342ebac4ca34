"""Driver-pedal arbiter: pedal -> a_ref -> the active control law -> torque request.

Once per control period (:meth:`Arbiter.step`):

1. **Pedal.** A position in [0, 1] (``driver/pedal``); outside it is
   clamped, non-finite is rejected (the last valid pedal is held); both
   counted. The documented linear pedal map (:class:`backlash_common.pedal.PedalMap`)
   gives a_ref = a_released + pedal (a_full - a_released), default -1.0 ..
   3.0 m/s^2. A message may instead carry an acceleration request directly.
2. **Demand.** The driver's feed-forward torque for a_ref at the present
   speed (rigid-body balance with the nominal road load,
   :func:`powertrain_sim.scenarios.feedforward_torque`). A change of its
   sign, beyond ``tip_hysteresis`` Nm, is a tip-in (to positive) or a
   tip-out, reported in the status.
3. **Inputs.** The newest :class:`~.signals.ControlInput` (truth or
   estimates). Older than ``stale_after`` s, missing, or invalid (not
   finite, alpha <= 0), or -- for a switching law on estimates -- alpha_hat
   not yet learnt (fewer than ``min_traverses`` traverses seen by the size
   estimator: Paper I found a wrong alpha makes these laws unusable), or an
   input the node reports gone (``gone``: the size estimate stopped): the
   arbiter falls back to ``industrial`` in this
   very period (which needs only the pedal and a speed) and reports it.
   It returns to the configured law after ``recover_time`` s of good inputs,
   and only in contact.
4. **Mode** (switching laws): backlash once |theta_d| < alpha -
   ``mode_hysteresis`` and at least ``min_dwell`` s after the last switch;
   contact again once |theta_d| >= alpha (eqs. 16, 18 with hysteresis, so a
   noisy theta_d near the edge does not chatter). The target side in the
   gap is the sign of the demand. The gap mode is armed by a tip-in/out and
   disarmed once the powertrain is in contact on the demanded side: a gap
   that opens within a manoeuvre (a bounce, shuffle through the gap) is left
   to the contact law, which would otherwise be kicked into a limit cycle
   of landings (measured on tip-outs with eq. 17 at 100 Hz). With the
   law parameter ``gap_at_tip`` the gap-mode law takes over at the tip-in/out itself,
   while still in contact on the old side (the thesis's suggestion of
   switching "as soon as the driver's requested torque changes sign", §3.3.3):
   it then accelerates the engine into the gap and brakes it for the
   landing, the shape of the open-loop optimum (Paper II). Contact mode
   returns on the demanded side, or after ``max_gap_time`` on the old one;
   a gap mode that has not landed after ``max_gap_time`` ends too (counted
   as ``gap_timeouts`` on ``/diagnostics``, named in the decision): the
   contact law then finishes the traverse towards the demanded side.
   A law with the parameter ``contact_lead`` (``lq``) gets contact mode that
   long before the predicted contact (theta_d + omega_d contact_lead on the
   demanded side): the engine torque starts rising for the new side through
   the engine's delay and lag while the last of the gap closes (the side
   stays the demanded one until the contact).
   After ``max_gap_attempts`` entries in one manoeuvre (landings that
   bounced back to the old side) the contact law finishes the traverse:
   measured in the closed-loop demo, a small tip-in (0.44 m/s^2) otherwise
   bounced between the gap law and the old side for 2 s.
5. **Bumpless transfer.** At every change of law the new law's states are
   initialised from the last request (:meth:`Controller.reset`). At every
   change of law or mode the request then moves at most ``switch_rate`` Nm/s
   (``switch_rate * dt`` per period: the documented bound of a step at a
   switch) until it meets the law's output or the law's output comes back
   across it (the step is then smaller than the slew's), at most
   ``bumpless_time`` s.
6. **Limits.** The request is clipped to [u_min, T_m_max] of the vehicle
   whatever happened before; a non-finite law output falls back to
   ``industrial``.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Dict, Optional, Sequence, Tuple

from backlash_estimator.params import ParamSpec, ValidatedParams
from backlash_common.pedal import PedalMap
from backlash_common.road import RoadLoad, RoadParams
from backlash_common.feedforward import feedforward_torque

from .base import BACKLASH, CONTACT
from .laws import CONTROLLERS, make_controller
from .signals import ControlInput

__all__ = ['Arbiter', 'ArbiterParams', 'ArbiterOutput', 'MAX_SPEED']

#: largest vehicle speed the demand is computed for (m/s)
MAX_SPEED = 100.0


@dataclasses.dataclass(frozen=True)
class ArbiterParams(ValidatedParams):
    """Settings of the arbiter (the node's parameters of the same names)."""

    controller: str = 'lq'              #: the law to run: industrial pid pid_comp switching switching_mod lq
    rate: float = 100.0                 #: control rate (Hz)
    a_released: float = -1.0            #: pedal map: a_ref at released pedal (m/s^2)
    a_full: float = 3.0                 #: pedal map: a_ref at full pedal (m/s^2)
    tip_hysteresis: float = 2.0         #: demand beyond zero that makes a tip-in/out (Nm)
    mode_hysteresis: float = 0.002      #: |theta_d| below alpha - this opens the gap (rad)
    min_dwell: float = 0.02             #: shortest stay in contact before the gap mode (s)
    stale_after: float = 0.03           #: inputs older than this are stale (s)
    recover_time: float = 0.2           #: good inputs needed before leaving the fallback (s)
    max_gap_time: float = 0.6           #: longest gap mode without a landing on the demanded side (s)
    max_gap_attempts: int = 2           #: gap-mode entries per manoeuvre before the contact law finishes it
    min_traverses: int = 3              #: traverses the size estimator must have seen before a switching law runs
    alpha_band: float = 4.0             #: a size estimate beyond the vehicle file's alpha x/÷ this is implausible
    switch_rate: float = 10000.0        #: slew of the request after a switch (Nm/s)
    bumpless_time: float = 0.3          #: longest slew after a switch (s)

    SOURCE = 'arbiter'
    SPEC = {
        'controller': ParamSpec('control law', lambda v: v in CONTROLLERS,
                                'one of ' + ', '.join(CONTROLLERS)),
        'rate': ParamSpec('control rate (Hz)', lambda v: 1.0 <= v <= 10000.0, 'within [1, 10000] Hz',
                          lo=1.0, hi=10000.0),
        'a_released': ParamSpec('a_ref at released pedal (m/s^2)', lambda v: -10 <= v <= 10, 'within [-10, 10]',
                                lo=-10.0, hi=10.0),
        'a_full': ParamSpec('a_ref at full pedal (m/s^2)', lambda v: -10 <= v <= 10, 'within [-10, 10]',
                            lo=-10.0, hi=10.0),
        'tip_hysteresis': ParamSpec('demand hysteresis (Nm)', lambda v: v >= 0, '>= 0', lo=0.0, hi=1000.0),
        'mode_hysteresis': ParamSpec('mode hysteresis (rad)', lambda v: 0 <= v <= 0.05, 'within [0, 0.05] rad',
                                     lo=0.0, hi=0.05),
        'min_dwell': ParamSpec('shortest stay in contact (s)', lambda v: 0 <= v <= 1, 'within [0, 1] s',
                               lo=0.0, hi=1.0),
        'stale_after': ParamSpec('input age limit (s)', lambda v: v > 0, '> 0', lo=0.0, hi=10.0),
        'recover_time': ParamSpec('good inputs before leaving the fallback (s)', lambda v: v >= 0, '>= 0',
                                  lo=0.0, hi=60.0),
        'max_gap_time': ParamSpec('longest gap mode (s)', lambda v: 0.05 <= v <= 5, 'within [0.05, 5] s',
                                  lo=0.05, hi=5.0),
        'max_gap_attempts': ParamSpec('gap-mode entries per manoeuvre', lambda v: 1 <= v <= 100,
                                      'within [1, 100]', lo=1, hi=100),
        'min_traverses': ParamSpec('traverses before a switching law runs on estimates',
                                   lambda v: 0 <= v <= 1000, 'within [0, 1000]', lo=0, hi=1000),
        'alpha_band': ParamSpec('factor around the vehicle file alpha outside which a size estimate is implausible '
                                '(a switching law then falls back)', lambda v: v >= 1, '>= 1', lo=1.0, hi=1000.0),
        'switch_rate': ParamSpec('slew after a switch (Nm/s)', lambda v: v > 0, '> 0', lo=0.0, hi=1e7),
        'bumpless_time': ParamSpec('longest slew after a switch (s)', lambda v: v >= 0, '>= 0', lo=0.0, hi=10.0),
    }


@dataclasses.dataclass(frozen=True)
class ArbiterOutput:
    """One period's decision (the content of ``control/status``)."""

    t: float
    u: float                  #: torque request sent (Nm), within [u_min, T_m_max]
    u_unlimited: float        #: the active law's output before slew and limits (Nm)
    controller: str           #: active law
    mode: str                 #: its mode (contact / backlash; follow / wait for industrial)
    a_ref: float              #: requested acceleration (m/s^2)
    demand: float             #: driver's feed-forward torque (Nm)
    fallback: bool            #: True while the fallback law runs instead of the configured one
    decision: str             #: why this period differs from the last ('' if it does not)


class Arbiter:
    """Pedal arbitration, law and mode selection, bumpless transfer, limits.

    Parameters
    ----------
    vehicle : Vehicle
        The controllers' model of the car (limits, inertias, alpha guess).
    params : ArbiterParams
        Settings.
    law_params : dict, optional
        Parameter mapping (or parameter object) per law name.
    road : RoadParams
        The road load the demand assumes.
    """

    def __init__(self, vehicle, params: ArbiterParams = ArbiterParams(),
                 law_params: Optional[dict] = None, road: RoadParams = RoadParams()):
        self.vehicle = vehicle
        self.params = params
        self.dt = 1.0 / params.rate
        self.pedal_map = PedalMap(params.a_released, params.a_full)
        self.road = RoadLoad(road, vehicle.r_wheel, vehicle.J_l)
        lp = dict(law_params or {})
        self.laws = {name: make_controller(name, vehicle, lp.get(name), self.dt)
                     for name in {params.controller, 'industrial'}}
        self.primary = params.controller
        self.active = None
        self.fallback = False
        self.mode = CONTACT
        self.side = -1                 # contact side / target side
        self.demand_sign = -1
        self.armed = False             # a tip-in/out is under way: the gap mode may come
        self._gap_from_tip = False     # gap mode entered at the tip, still in contact on the old side
        self._early = False            # contact mode taken ahead of the contact (the law's contact_lead)
        self._attempts = 0             # gap-mode entries in this manoeuvre
        self.pedal = 0.0
        self.u = None                  # last request (Nm)
        self._mode_since = -math.inf
        self._good_since = None
        self._slew_until = -math.inf
        self._slew_dir = 0             # sign of (law - request) when the slew began
        self.counters = {'pedal_clamped': 0, 'pedal_rejected': 0, 'stale_inputs': 0,
                         'invalid_inputs': 0, 'fallbacks': 0, 'law_failures': 0, 'mode_switches': 0,
                         'tip_ins': 0, 'tip_outs': 0, 'limited': 0, 'gap_timeouts': 0,
                         'inputs_gone': 0, 'implausible_alpha': 0}
        #: control periods per (law, its ``last_status``) of a law that reports one (the MPC laws:
        #: ``phase1``, ``phase2``, ``lq``, ``backup``, ``timeout``): how often it planned, how often its back-up ran
        self.law_periods: Dict[Tuple[str, str], int] = {}
        self._mode_note = ''
        self._last_speed = 0.0
        #: run ``industrial`` before this time whatever the inputs (warm-up, commissioning) (s)
        self.force_industrial_until = -math.inf

    def law_period_counts(self) -> Dict[str, int]:
        """:attr:`law_periods` keyed ``<law>_<status>`` (``/diagnostics``, :class:`~.closed_loop.LoopResult`)."""
        return {f'{law}_{status}': n for (law, status), n in self.law_periods.items()}

    def set_primary(self, name: str, params=None) -> None:
        """Make ``name`` the configured law (bumpless at the next period)."""
        if name not in CONTROLLERS:
            raise ValueError(f'unknown controller {name!r} (known: {", ".join(CONTROLLERS)})')
        if name != 'industrial' or params is not None:
            self.laws[name] = make_controller(name, self.vehicle, params, self.dt)
        self.primary = name
        self.params = dataclasses.replace(self.params, controller=name)

    # ---------------------------------------------------------------- inputs
    def set_pedal(self, pedal: float) -> bool:
        """A new pedal position (0..1); returns False if rejected (non-finite)."""
        try:
            pedal = float(pedal)
        except (TypeError, ValueError):
            pedal = math.nan
        if not math.isfinite(pedal):
            self.counters['pedal_rejected'] += 1
            return False
        if not 0.0 <= pedal <= 1.0:
            self.counters['pedal_clamped'] += 1
            pedal = min(max(pedal, 0.0), 1.0)
        self.pedal = pedal
        return True

    def set_accel_request(self, a_ref: float) -> bool:
        """An acceleration request (m/s^2) instead of a pedal (mapped back onto the pedal)."""
        try:
            a_ref = float(a_ref)
        except (TypeError, ValueError):
            a_ref = math.nan
        if not math.isfinite(a_ref):
            self.counters['pedal_rejected'] += 1
            return False
        return self.set_pedal(self.pedal_map.pedal(a_ref)) if (
            self.params.a_released <= a_ref <= self.params.a_full) else self.set_pedal(
            (a_ref - self.params.a_released) / (self.params.a_full - self.params.a_released))

    # ---------------------------------------------------------------- one period
    def _inputs_ok(self, t: float, inp: Optional[ControlInput], gone: Sequence[str]) -> tuple[bool, str]:
        if gone:
            self.counters['inputs_gone'] += 1
            return False, 'input gone: ' + ', '.join(gone)
        if inp is None:
            return False, 'no inputs'
        if not inp.valid:
            self.counters['invalid_inputs'] += 1
            return False, 'invalid inputs'
        if self.laws[self.primary].switching:
            if inp.alpha <= 0:
                self.counters['invalid_inputs'] += 1
                return False, 'alpha not positive'
            nominal, band = self.vehicle.alpha, self.params.alpha_band
            if not nominal / band <= inp.alpha <= nominal * band:
                # a diverged size estimate: a law tuned on it shook a HIL car at +-400 Nm with alpha_hat 0.002 rad
                self.counters['implausible_alpha'] += 1
                return False, (f'alpha {inp.alpha:.4f} rad implausible (vehicle file {nominal:.4f} rad, '
                               f'band x/÷ {band:g})')
            if 0 <= inp.traverses < self.params.min_traverses:
                return False, f'alpha not learnt yet ({inp.traverses} traverses)'
        if t - inp.t > self.params.stale_after:
            self.counters['stale_inputs'] += 1
            return False, f'inputs stale ({t - inp.t:.3f} s old)'
        return True, ''

    def _update_mode(self, t: float, inp: ControlInput) -> bool:
        """Mechanical mode from |theta_d| vs alpha with hysteresis; True if it changed."""
        p = self.params
        a = inp.alpha
        td = inp.theta_d
        if self.mode == CONTACT:
            if self._early and td * self.demand_sign < a - p.mode_hysteresis:
                self.side = self.demand_sign  # contact mode ahead of the contact: still closing in
            else:
                self._early = False
                self.side = 1 if td >= 0 else -1
            if td * self.demand_sign >= a - p.mode_hysteresis:
                self.armed = False        # in contact on the demanded side: the traverse is done
            if not self.armed or t - self._mode_since < p.min_dwell:
                return False
            at_tip = bool(getattr(self.laws[self.active].params, 'gap_at_tip', False))
            if abs(td) < a - p.mode_hysteresis or at_tip:
                self._attempts += 1
                if self._attempts >= p.max_gap_attempts:
                    self.armed = False    # last attempt: a bounce back is left to the contact law
                self.mode = BACKLASH
                self.side = self.demand_sign
                self._gap_from_tip = abs(td) >= a - p.mode_hysteresis
                self._mode_since = t
                return True
        else:
            target = self.demand_sign
            self.side = target
            landed = td * target >= a
            # the law's contact_lead: contact mode when the contact is predicted within it
            lead = float(getattr(self.laws[self.active].params, 'contact_lead', 0.0) or 0.0)
            early = (not landed and lead > 0 and not self._gap_from_tip
                     and (td + inp.omega_d(self.vehicle.i) * lead) * target >= a)
            # back on the side it left: a bounce (or, with gap_at_tip, not left yet)
            late = t - self._mode_since > p.max_gap_time
            back = -td * target >= a and (not self._gap_from_tip or late)
            # no landing within max_gap_time (e.g. estimates that disagree with the car):
            # the contact law finishes the traverse towards the demanded side
            timeout = late and not (landed or early or back)
            if landed or early or back or timeout:
                if landed or early or timeout:
                    self.armed = False      # on the demanded side (or given up): the traverse is done
                if back and self._gap_from_tip:
                    self.armed = False      # the gap never opened: give up this manoeuvre
                    self._gap_from_tip = False
                if timeout:
                    self.counters['gap_timeouts'] += 1
                    self._gap_from_tip = False
                    self._mode_note = f'gap mode timed out after {p.max_gap_time:g} s'
                self.mode = CONTACT
                self._early = (early or timeout) and not back
                self.side = target if self._early else (1 if td >= 0 else -1)
                self._mode_since = t
                return True
            if self._gap_from_tip and abs(td) < a:
                self._gap_from_tip = False  # the gap is open now: a return is a bounce
        return False

    def step(self, t: float, inp: Optional[ControlInput], gone: Sequence[str] = ()) -> ArbiterOutput:
        """Decide the torque request for the period starting at t (s).

        ``gone`` names inputs the caller found missing (for example the size
        estimate, whose age the node checks): the fallback runs, and the
        decision names them, until they are back for ``recover_time``.
        """
        p, v = self.params, self.vehicle
        notes = []
        a_ref = self.pedal_map.accel(self.pedal)
        if inp is not None and inp.valid and math.isfinite(inp.omega_l):
            # the demand's speed, within what a car does (a wild estimate cannot blow it up)
            self._last_speed = min(max(inp.omega_l * v.r_wheel, 0.0), MAX_SPEED)
        demand = feedforward_torque(v, self.road, a_ref, max(self._last_speed, 0.0))
        if demand * self.demand_sign < -p.tip_hysteresis:
            self.demand_sign = -self.demand_sign
            kind = 'tip_in' if self.demand_sign > 0 else 'tip_out'
            self.counters[kind + 's'] += 1
            self.armed = True
            self._attempts = 0
            notes.append(kind)
        ok, why = self._inputs_ok(t, inp, gone)
        # ---- which law
        want = self.primary
        if t < self.force_industrial_until:
            want = 'industrial'
            why = why or 'forced'
        elif not ok:
            self._good_since = None
            want = 'industrial'
        elif self.fallback:
            if self._good_since is None:
                self._good_since = t
            if t - self._good_since < p.recover_time - 1e-9 or (
                    self.laws[self.primary].switching and self._mode_is_gap(inp)):
                want = 'industrial'
        switched = False
        if want != self.active:
            law = self.laws[want]
            u_prev = self.u if self.u is not None else demand
            law.reset(inp if inp is not None else self._dummy(t), u_prev)
            if self.active is None:
                notes.append(f'start: {want}' + (f' ({why})' if why else ''))
            else:
                notes.append(f'{self.active} -> {want}' + (f' ({why})' if why else ''))
                if want == 'industrial' and want != self.primary:
                    self.counters['fallbacks'] += 1
                switched = True
            self.active = want
            self.fallback = want != self.primary
            if want == self.primary and self.laws[want].switching and inp is not None:
                self.mode = CONTACT
                self._early = False
                self.side = 1 if inp.theta_d >= 0 else -1
                self._mode_since = t
        law = self.laws[self.active]
        # ---- mode
        if law.switching and ok:
            if self._update_mode(t, inp):
                self.counters['mode_switches'] += 1
                notes.append(f'mode -> {self.mode}' + (f' ({self._mode_note})' if self._mode_note else ''))
                self._mode_note = ''
                switched = True
        if switched:
            self._slew_until = t + p.bumpless_time
            self._slew_dir = 0
        # ---- the law
        x = inp if inp is not None else self._dummy(t)
        u_law = law.update(x, a_ref, demand, self.mode, self.side)
        status = law.last_status
        if status is not None:
            key = (self.active, status)
            self.law_periods[key] = self.law_periods.get(key, 0) + 1
        if not math.isfinite(u_law):
            self.counters['law_failures'] += 1
            notes.append(f'{self.active} output not finite: industrial')
            ind = self.laws['industrial']
            if self.active != 'industrial':
                ind.reset(x, self.u if self.u is not None else demand)
                self.active = 'industrial'
                self.fallback = True
            u_law = ind.update(x, a_ref, demand)
            law = ind
        u = u_law
        # ---- bumpless slew after a switch, then limits
        if self.u is not None and t < self._slew_until:
            du = p.switch_rate * self.dt
            d = int(u > self.u) - int(u < self.u)
            if self._slew_dir == 0:
                self._slew_dir = d
            if abs(u - self.u) > du and d == self._slew_dir:
                u = self.u + math.copysign(du, u - self.u)
            else:
                # met the law, or its output came back across the request: transfer complete
                self._slew_until = -math.inf
        lo, hi = v.u_min, v.T_m_max
        if not math.isfinite(u):
            u = self.u if self.u is not None else 0.0
        if u < lo or u > hi:
            self.counters['limited'] += 1
            u = min(max(u, lo), hi)
        law.track(u)
        self.u = u
        return ArbiterOutput(t, u, u_law, self.active, law.mode if law.switching else (
            getattr(law, 'mode', CONTACT)), a_ref, demand, self.fallback, '; '.join(notes))

    def _mode_is_gap(self, inp: ControlInput) -> bool:
        return abs(inp.theta_d) < inp.alpha

    def _dummy(self, t: float) -> ControlInput:
        """Inputs for the fallback when nothing is known: the last speed, nothing else."""
        w = self._last_speed / self.vehicle.r_wheel
        return ControlInput(t=t, theta_m=math.nan, omega_m=w * self.vehicle.i, theta_l=math.nan,
                            omega_l=w, accel=math.nan, t_m=math.nan, t_l=math.nan,
                            theta_d=math.nan, alpha=self.vehicle.alpha, source='none', valid=False)
