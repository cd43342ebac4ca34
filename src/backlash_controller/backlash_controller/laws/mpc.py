"""``mpc_b`` and ``mpc_c``: model predictive backlash traverses of Paper III (approaches B and C).

Approach B (Paper III §4, §5.2.2, §5.3.3) splits a tip-in into two
minimum-time problems on the PWA model of §5.1 (:mod:`.mpc_model`: dead-zone
backlash, no damping, no delay, road load lumped into b_l = 5.6, 10 ms
zero-order hold, exact per mode):

1. **Phase 1**: from negative contact through the gap into the
   almost-contact set (eqs. 28-31: theta_d within [alpha - theta_band,
   alpha - theta_margin], omega_m / i - omega_l within [w_min, w_max], T_m
   within +-torque_tol) as fast as possible, never beyond theta_d = alpha
   (eq. 44): no contact with speed.
2. **Phase 2**: from there into positive contact up to the acceleration
   target a >= a_min (eq. 27; the lower of ``a_min`` and the driver's a_ref),
   as fast as possible. ``impact_speed`` bounds the relative speed at the
   first sample in contact (which, propagated with the gap's dynamics, is
   an upper bound of the speed at the contact instant while T_m >= 0): the
   contact is soft whatever the tolerances of the almost-contact set.

Then the ``lq`` law (:mod:`.lq`, "the acceleration controller", Paper III
§4) takes over, bumpless, and brings the acceleration to a_ref. A phase-2
target is taken as reached also on the measured acceleration (in contact on
the new side, a >= target); a phase lasting longer than ``max_phase_time``
(model error, e.g. a wrong alpha) hands over to ``lq`` as well. Approach C
(§5.2.3) differs in phase 2 only: its target (eq. 36) also asks the relative
speed (|omega_d| <= w_tol_c, eq. 32) and its derivative (|d omega_d / dt| <=
dw_tol_c, eqs. 33-35) to be small, at a >= a_ref: the MPC leaves the
driveline without oscillation at the driver's acceleration.

**Online, not explicit.** Paper III computed the explicit solution with the
MPT toolbox "hours to days on a standard desktop PC" and still had to cut
the controllable set short (the LQ back-up in its Fig. 5 until 0.04 s). An
explicit table here would need a multiparametric solver for PWA systems
that is not available (MPT is MATLAB) and would fix alpha, the target
acceleration and the limits at synthesis time, while alpha comes from the
size estimator, a_ref from the driver, and tip-outs need the mirrored
limits. Online, each of these is a bound in the LP, and the minimum-time
problem is one to a few small LPs per period (HiGHS dual simplex,
hot-started; :mod:`.mpc_lp`). The 1-norm cost (l = 1 in eq. 5) makes each
step an LP, which the simplex solves exactly: the feasibility decisions of
the minimum-time search (is the target reachable in T steps?) do not hang
on an iterative solver's tolerance (OSQP, tried first, did not converge on
these badly scaled problems). Measured on the project's 2-core machine in
the closed-loop tip-in on the full plant (``time.perf_counter`` around
``update``, the 300 periods from 0.5 s before the tip-in): p50 0.02 ms
(``lq`` runs in contact), p99 2.3-4 ms; over the MPC's own periods p50
1-2 ms, p99 2.5-5.3 ms (``mpc_b``) and 3.7-7.9 ms (``mpc_c``) on true /
estimated states (about 1.3 ms per LP, 1.7-2 ms in approach C's phase 2;
BENCHMARKS.md). The arbiter node's ``control_step`` budget for these laws
is :attr:`MPCB.step_budget_ms`: the node reports the overruns.

**Minimum time** (eq. 10): the arrival step T is searched within a budget
of ``max_solves`` LPs per period (:class:`.mpc_lp.MinTimeSearch`): the plan's
T_prev - 1 first (at a phase's start the last manoeuvre's minimum), later
ones if the plant did worse, N, then bisection. The PWA mode sequence of a phase is
monotone (old contact -> gap in phase 1, gap -> new contact in phase 2), so
each prediction uses a fixed schedule: ``contact_steps`` schedules that stay
1 .. contact_steps steps in the old contact, or ``gap_steps`` that stay
1 .. gap_steps steps in the gap before the contact; each is its own LP
(matrix built once), tried in the order of last period's. The controllable
set K_N of a phase is the union of their feasible sets.

**Back-up** (Paper III §5.4): outside K_N -- detected as every schedule's LP
infeasible at the horizon N (HiGHS reports it exactly), or inputs that are
not valid -- the ``lq`` law runs, with the arbiter's mode and side, until
the state is in K_N again. ``last_status`` says which ran ('phase1',
'phase2', 'backup', 'lq').

**Manoeuvres.** The law arms a traverse itself when the driver's demand
has the sign of the other side (|demand| > ``demand_min``) and the powertrain
is not in contact on the demanded side; a gap that opens later (a bounce)
is left to ``lq``, as the arbiter does. Tip-outs (demand < 0) run the same
problems mirrored (x -> -x, u -> -u; the PWA model is odd with T_l = 0),
with the mirrored limits (request [-T_m_max, -u_min], engine torque
[-T_m_max, -T_m_min]) and the target ``a_min_out``.

**Delay.** With ``delay_compensation`` (default) the state is predicted
over the engine delay (round(L_e / dt) periods, the requests already sent)
with the PWA model before the LP: the LP's first request then acts when
it reaches the engine. ``model_damping`` puts the vehicle's shaft damping c
into the contact modes (Paper III's model has none).

The arbiter drives these laws unchanged (``switching = True``: it checks
alpha, waits for the size estimator, and passes mode and side; the MPC uses
its own phases, the ``lq`` back-up the arbiter's mode and side).
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from backlash_estimator.params import ParamSpec

from ..base import BACKLASH, CONTACT, Controller
from .lq import LQ, LQParams
from .mpc_lp import Bounds, MinTimeSearch, ScheduleLP
from .mpc_model import CO_NEG, CO_POS, GAP, T_M, TH_D, W_L, W_M, PWAModel, tip_in_state

__all__ = ['MPCParams', 'MPCB', 'MPCC', 'lq_params_of']


def _rng(desc: str, lo: float, hi: float) -> ParamSpec:
    return ParamSpec(desc, lo=lo, hi=hi)      # a range; the int fields' whole numbers: params_from_mapping


@dataclasses.dataclass(frozen=True)
class MPCParams(LQParams):
    """Tuning of ``mpc_b`` / ``mpc_c``; the ``lq`` keys tune the back-up and the contact law."""

    horizon: int = 20               #: N, longest predicted arrival per phase (periods)
    horizon_2: int = 0              #: N of phase 2 (periods; 0: the law's own, see HORIZON_2)
    a_min: float = 1.5              #: phase-2 target acceleration of tip-ins (m/s^2), eq. 27
    a_min_out: float = 0.5          #: the same on tip-outs (deceleration, m/s^2)
    theta_margin: float = 0.0005    #: almost-contact set: theta_d <= alpha - this (rad), eq. 28
    theta_band: float = 0.003       #: almost-contact set: theta_d >= alpha - this (rad), eq. 28
    w_min: float = -0.05            #: almost-contact set: omega_m/i - omega_l >= this (rad/s), eq. 29
    w_max: float = 0.05             #: almost-contact set: omega_m/i - omega_l <= this (rad/s), eq. 29
    torque_tol: float = 10.0        #: almost-contact set: |T_m| <= this (Nm), eq. 30
    impact_speed: float = 0.2       #: phase 2: relative speed at the first sample in contact <= this (rad/s)
    w_tol_c: float = 0.1            #: approach C target: |omega_m/i - omega_l| <= this (rad/s), eq. 32
    dw_tol_c: float = 3.0           #: approach C target: |d(omega_m/i - omega_l)/dt| <= this (rad/s^2), eq. 33
    w_du: float = 1.0e-3            #: LP cost per Nm of request step (-)
    max_solves: int = 2             #: LPs per period beyond the one that keeps a plan (the search's budget)
    max_schedules: int = 2          #: mode schedules tried per arrival step
    recheck_faster: bool = False    #: each period also try arriving one period earlier than planned
    lp_time_limit: float = 0.0      #: HiGHS time limit per LP (s; 0: none), a solve cut short counts as infeasible
    max_phase_time: float = 0.5     #: a phase lasting longer hands over to lq (s)
    contact_steps: int = 6          #: phase 1: schedules with 1..this periods left in the old contact
    gap_steps: int = 6              #: phase 2: schedules with 1..this periods left in the gap
    b_l_model: float = 5.6          #: wheel-side friction of the PWA model, road load lumped (Nm/(rad/s))
    demand_min: float = 2.0         #: |demand| beyond which a traverse is armed (Nm)
    delay_compensation: bool = True   #: predict the state over the engine delay L_e first
    model_damping: bool = False     #: the shaft damping c in the contact modes (not in Paper III)

    SOURCE = 'controller mpc'
    SPEC = dict(LQParams.SPEC, **{
        'horizon': _rng('longest predicted arrival (periods)', 2, 100),
        'horizon_2': _rng('longest predicted arrival of phase 2 (periods; 0: the law\'s own)', 0, 100),
        'a_min': _rng('phase-2 target acceleration, tip-ins (m/s^2)', 0.05, 5.0),
        'a_min_out': _rng('phase-2 target deceleration, tip-outs (m/s^2)', 0.05, 5.0),
        'theta_margin': _rng('almost-contact set: distance below alpha (rad)', 0.0, 0.02),
        'theta_band': _rng('almost-contact set: depth below alpha (rad)', 1e-4, 0.05),
        'w_min': _rng('almost-contact set: lowest relative speed (rad/s)', -5.0, 0.0),
        'w_max': _rng('almost-contact set: highest relative speed (rad/s)', 0.0, 5.0),
        'torque_tol': _rng('almost-contact set: |T_m| (Nm)', 0.1, 200.0),
        'impact_speed': _rng('phase 2: relative speed at the contact (rad/s)', 0.001, 100.0),
        'w_tol_c': _rng('approach C: |relative speed| at the target (rad/s)', 0.001, 10.0),
        'dw_tol_c': _rng('approach C: |relative acceleration| at the target (rad/s^2)', 0.01, 1000.0),
        'w_du': _rng('LP cost per Nm of request step', 0.0, 1.0),
        'max_solves': _rng('LPs per period for the minimum-time search', 1, 100),
        'max_phase_time': _rng('longest phase before lq takes over (s)', 0.05, 5.0),
        'lp_time_limit': _rng('time limit per LP (s; 0: none)', 0.0, 10.0),
        'max_schedules': _rng('mode schedules tried per arrival step', 1, 30),
        'contact_steps': _rng('phase 1: periods left in the old contact', 1, 30),
        'gap_steps': _rng('phase 2: periods left in the gap', 1, 30),
        'b_l_model': _rng('PWA model wheel-side friction (Nm/(rad/s))', 0.0, 1000.0),
        'demand_min': _rng('demand that arms a traverse (Nm)', 0.0, 1000.0),
    })

    def __post_init__(self):
        if self.horizon_2 == 1:
            raise ValueError(f"{self.SOURCE}: parameter 'horizon_2': must be 0 (the law's own) or >= 2, got 1")
        if self.theta_band <= self.theta_margin:
            raise ValueError(f"{self.SOURCE}: parameter 'theta_band': must be > theta_margin "
                             f'({self.theta_margin!r}), got {self.theta_band!r}')
        if self.w_min >= self.w_max:
            raise ValueError(f"{self.SOURCE}: parameter 'w_max': must be > w_min ({self.w_min!r}), "
                             f'got {self.w_max!r}')


def lq_params_of(p: MPCParams) -> LQParams:
    return LQParams(**{f.name: getattr(p, f.name) for f in dataclasses.fields(LQParams)})


class MPCB(Controller):
    """Approach B of Paper III (see the module notes); ``lq`` as back-up and contact law."""

    name = 'mpc_b'
    switching = True
    step_budget_ms = 5.0  #: the online MPC's target per step (issue 13): one to a few LPs of ~1-2 ms
    #: phase 2's horizon when ``horizon_2`` is 0 (None: ``horizon``). 14 periods cover approach B's
    #: phase 2 (about 0.12 s) and halve its LP time against 20 (p99 per step on estimates 3.7 against
    #: 5.5-6.6 ms here, same Paper III times); approach C needs the full horizon to reach its damped
    #: target from the almost-contact set (with 14 its phase 1 lasts 0.04 s longer)
    HORIZON_2 = 14
    damped = False        #: approach C's phase-2 target

    def __init__(self, vehicle, params: MPCParams = MPCParams(), dt: float = 0.01):
        super().__init__(vehicle, params, dt)
        p = params
        self.n = p.horizon
        self.model = PWAModel(vehicle, dt, b_l=p.b_l_model, c=vehicle.c if p.model_damping else 0.0)
        self.lq = LQ(vehicle, lq_params_of(p), dt)
        n = self.n
        tl = p.lp_time_limit
        self.p1 = [ScheduleLP(self.model, n, GAP, GAP, 0, 1, time_limit=tl)] + [
            ScheduleLP(self.model, n, CO_NEG, GAP, s, 1, time_limit=tl)
            for s in range(1, min(p.contact_steps, n - 1) + 1)]
        n2 = p.horizon_2 or (self.HORIZON_2 or n)
        self.p2 = [ScheduleLP(self.model, n2, CO_POS, CO_POS, 0, 2, self.damped, tl)] + [
            ScheduleLP(self.model, n2, GAP, CO_POS, s, 2, self.damped, tl)
            for s in range(1, min(p.gap_steps, n2 - 1) + 1)]
        self.search = {ph: MinTimeSearch(self.model, lps, ph, p.max_solves, p.max_schedules,
                                         p.recheck_faster, p.w_du) for ph, lps in ((1, self.p1), (2, self.p2))}
        self.delay = int(round(vehicle.L_e / dt)) if p.delay_compensation else 0
        self.bounds = {1: Bounds.of_side(vehicle, 1), -1: Bounds.of_side(vehicle, -1)}
        self._warm_up()                      # ends with _reset_state

    def _warm_up(self) -> None:
        """One solve of every LP from a state of its first mode: later solves start from a basis."""
        v, a = self.vehicle, self.vehicle.alpha
        w = 5.0 / v.r_wheel
        x_neg = np.array([v.i * w, w, -a - 0.01, -15.0])
        x_gap = np.array([v.i * w, w, 0.0, 0.0])
        x_near = np.array([v.i * w, w, a - 0.001, 0.0])
        x_pos = np.array([v.i * w, w, a + 0.01, 50.0])
        b = self.bounds[1]
        t1 = self._phase1_target(a)
        t2 = self._phase2_target(self.params.a_min, 1)
        for j, lp in enumerate(self.p1):
            lp.solve(x_gap if j == 0 else x_neg, 0.0, a, lp.n, b, t1, self.params.w_du)
        for j, lp in enumerate(self.p2):
            lp.solve(x_pos if j == 0 else x_near, 0.0, a, lp.n, b, t2, self.params.w_du)
        # first guesses of the minimum arrival: the nominal tip-in (SPEC section 6), and the corner of the
        # almost-contact set where a minimum-time phase 1 ends (lowest theta_d and T_m, highest omega_d)
        x0, u0 = tip_in_state(self.model, a)
        p = self.params
        self.search[1].solve(x0, u0, a, b, t1, budget=10 * self.n)
        self.search[2].solve(np.array([v.i * (w + p.w_max), w, a - p.theta_band, -p.torque_tol]), 0.0, a, b, t2,
                             budget=10 * self.n)
        self._reset_state(0.0)

    # ------------------------------------------------------------------ state
    def _reset_state(self, u_prev: float) -> None:
        self.phase = 0            # 0: lq; 1, 2: the MPC's phases
        self.target = 0           # side of the manoeuvre under way (0: none yet)
        self.done_side = 0        # the side of the last completed traverse
        self._t_phase = 0.0       # time in the phase (s)
        for srch in self.search.values():
            srch.restart()
        # u[k-1] .. u[k-d]; [0]: the last applied; as long as the back-up's delay states too (its takeover)
        self._hist = [float(u_prev)] * max(self.delay, self.lq.delay_steps, 1)
        self._lq_active = True
        self.last_status = 'lq'
        self.mode = CONTACT

    def reset(self, inp, u_prev: float) -> None:
        self._reset_state(u_prev)
        self.lq.reset(inp, u_prev)

    @property
    def t_arr(self) -> Optional[int]:
        """Planned arrival (periods ahead) of the phase under way; None without a plan."""
        return self.search[self.phase].t_arr if self.phase else None

    # ------------------------------------------------------------------ helpers
    def _frame_state(self, inp, side: int) -> np.ndarray:
        x = np.array([inp.omega_m, inp.omega_l, inp.theta_d, inp.t_m], dtype=float)
        return x * side

    def _predict(self, x: np.ndarray, side: int, alpha: float) -> np.ndarray:
        for u in reversed(self._hist[:self.delay]):          # the oldest request acts first
            x = self.model.step(x, side * u, alpha)
        return x

    def _phase1_target(self, alpha: float) -> dict:
        p = self.params
        return {'theta': (alpha - p.theta_band, alpha - p.theta_margin), 'wd': (p.w_min, p.w_max),
                'tm': (-p.torque_tol, p.torque_tol)}

    def _in_phase1_target(self, x: np.ndarray, tg: dict) -> bool:
        wd = x[W_M] / self.model.i - x[W_L]
        eps = 1e-9
        return (tg['theta'][0] - eps <= x[TH_D] <= tg['theta'][1] + eps and tg['wd'][0] - eps <= wd <= tg['wd'][1]
                + eps and tg['tm'][0] - eps <= x[T_M] <= tg['tm'][1] + eps)

    def _a_target(self, a_ref: float, side: int) -> float:
        p = self.params
        want = abs(a_ref) if a_ref * side > 0 else 0.0
        if self.damped:
            return max(want, 0.05)
        return max(min(p.a_min if side > 0 else p.a_min_out, want), 0.0) if want > 0 else 0.0

    def _phase2_target(self, a_ref: float, side: int) -> dict:
        p = self.params
        tg = {'a_l': self._a_target(a_ref, side) / self.model.r, 'impact': p.impact_speed}
        if self.damped:
            tg['wd'] = (-p.w_tol_c, p.w_tol_c)
            tg['dwd'] = (-p.dw_tol_c, p.dw_tol_c)
        return tg

    def _in_phase2_target(self, x: np.ndarray, alpha: float, tg: dict) -> bool:
        if x[TH_D] < alpha:
            return False
        lp = self.p2[0]
        if float(lp.h_a @ x) + lp.g_a * alpha < tg['a_l'] - 1e-9:
            return False
        if self.damped:
            wd = x[W_M] / self.model.i - x[W_L]
            dwd = float(lp.h_c @ x) + lp.g_c * alpha
            return abs(wd) <= tg['wd'][1] + 1e-9 and tg['dwd'][0] - 1e-9 <= dwd <= tg['dwd'][1] + 1e-9
        return True

    def _reached(self, inp, side: int, tg: dict) -> bool:
        """Phase 2's target by the measured acceleration (in contact on the side; approach C: omega_d small)."""
        if inp.theta_d * side < inp.alpha or side * inp.accel < tg['a_l'] * self.model.r:
            return False
        return not self.damped or abs(inp.omega_d(self.model.i)) <= tg['wd'][1]

    # ------------------------------------------------------------------ the law
    def _arm(self, inp, demand: float) -> None:
        p = self.params
        if abs(demand) > p.demand_min:
            want = 1 if demand > 0 else -1
            if want != self.target:
                self.target = want
                self.done_side = 0
                self.phase = 0
        if self.target == 0 or self.phase != 0 or self.done_side == self.target:
            return
        # in contact on the demanded side already: nothing to traverse
        if inp.theta_d * self.target >= inp.alpha:
            self.done_side = self.target
            return
        self.phase = 1
        self.search[1].restart()
        self.search[2].restart()
        self._t_phase = 0.0

    def _backup(self, inp, a_ref, demand, mode, side, status: str) -> float:
        if not self._lq_active:
            self.lq.reset(inp, self._hist[0], self._hist)     # the requests in flight: the delay states
            self._lq_active = True
        self.last_status = status
        self.mode = self.lq.mode if mode == BACKLASH else mode
        return self.lq.update(inp, a_ref, demand, mode, side)

    def update(self, inp, a_ref: float, demand: float, mode: str = CONTACT, side: int = 1) -> float:
        if not inp.valid or not (inp.alpha > 0):
            self.phase = 0
            return self._backup(inp, a_ref, demand, mode, side, 'backup')
        self._arm(inp, demand)
        if self.phase == 0:
            return self._backup(inp, a_ref, demand, mode, side, 'lq')
        s = self.target
        alpha = inp.alpha
        x = self._predict(self._frame_state(inp, s), s, alpha)
        u_prev = s * self._hist[0]
        b = self.bounds[s]
        self._t_phase += self.dt
        tg = self._phase1_target(alpha) if self.phase == 1 else None
        if tg is not None and (self._in_phase1_target(x, tg) or x[TH_D] >= alpha):
            self.phase, self._t_phase = 2, 0.0
        if self.phase == 2:
            tg = self._phase2_target(a_ref, s)
            if self._in_phase2_target(x, alpha, tg) or self._reached(inp, s, tg):
                self.phase = 0
                self.done_side = s
                return self._backup(inp, a_ref, demand, mode, side, 'lq')
        if self._t_phase > self.params.max_phase_time:
            self.phase = 0                 # the phase did not end (model error): the contact law finishes
            self.done_side = s
            return self._backup(inp, a_ref, demand, mode, side, 'timeout')
        res = self.search[self.phase].solve(x, u_prev, alpha, b, tg)
        if res is None:                    # outside K_N (or no schedule starts in x's mode)
            return self._backup(inp, a_ref, demand, mode, side, 'backup')
        j, sol, _ = res
        lp = (self.p1 if self.phase == 1 else self.p2)[j]
        self._lq_active = False
        self.last_status = f'phase{self.phase}'
        self.mode = BACKLASH if abs(inp.theta_d) < alpha else CONTACT
        return s * float(sol[lp.iu])

    def track(self, u_applied: float) -> None:
        if self._lq_active:
            self.lq.track(u_applied)
        self._hist = [float(u_applied)] + self._hist[:-1]


class MPCC(MPCB):
    """Approach C of Paper III: phase 2 also damps the driveline oscillation (eq. 36)."""

    name = 'mpc_c'
    damped = True
    HORIZON_2 = None

