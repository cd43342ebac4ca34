"""The closed loop on the ROS-free core: plant, sensors, estimators, arbiter.

Every plant step (1 ms) the new pulse edges go to the online estimator
(thesis Fig. 5.1) and the state estimator steps; every control period the
arbiter reads the pedal and the newest inputs -- the plant's truth (as in
Paper I) or the estimates (pulse sensors and ECS only) -- and sends a torque
request. The same arbiter and laws run in the ``arbiter`` node.

Scenarios (SPEC section 6): ``tip_in`` (steady engine braking at -0.5 m/s^2,
then a_ref = 1.5 m/s^2 at t0) and ``tip_out`` (the mirror). With estimated
inputs a warm-up drive of alternating tip-ins and tip-outs comes first
(default 20 s, under ``industrial``), so that alpha_hat has converged from
the vehicle file's guess, as it would have in a car that has been driving;
the metrics cover the final manoeuvre only.

Drives (:func:`run_drive`): the closed loop on a whole estimation drive
(SPEC section 6: tip-ins and tip-outs from varied accelerations, the
drive ``make demo`` runs through the ROS graph), measured per manoeuvre
(:func:`drive_metrics`) and summarised (:func:`drive_summary`: the worst
contact jerk of each kind, the mean rise time, and the request's chatter
in steady driving, :func:`request_chatter`).

Measurement noise (``noise`` = N): white Gaussian noise of N times a signal
level is added to each signal the controller sees (Paper I §4.3 used
about 5 % of the signal level): acceleration 2 m/s^2, engine torque
100 Nm, engine speed i x 1 rad/s, wheel speed 1 rad/s, engine angle i x
2 alpha, wheel angle 2 alpha, theta_d 2 alpha (levels of a tip-in's
changes: what a control law differentiates or compares with the gap).
"""
from __future__ import annotations

import copy
import dataclasses
import math
from typing import Optional

import numpy as np

from backlash_estimator.online import OnlineEstimator
from backlash_estimator.params import load_estimator_config
from backlash_estimator.replay import default_params_path
from backlash_estimator.size_estimator import SizeParams
from backlash_estimator.state_estimator import StateParams
from powertrain_sim.metrics import manoeuvre_metrics
from backlash_common.pedal import PedalMap
from powertrain_sim.plant import NS, PlantConfig
from powertrain_sim.scenarios import DriverProfile
from powertrain_sim.sensors import EcsConfig, ToothWheelConfig
from powertrain_sim.simulate import Simulator
from backlash_common.vehicle import Vehicle

from .arbiter import Arbiter, ArbiterParams
from .laws import CONTROLLERS, make_controller
from .signals import from_estimate, from_truth

__all__ = ['LoopResult', 'DriveResult', 'ClosedLoop', 'run_closed_loop', 'run_drive', 'drive_metrics',
           'drive_summary', 'request_chatter', 'prepare_loop', 'finish_loop', 'clone', 'scenario_profile',
           'NOISE_LEVELS', 'SCENARIO_NAMES']

SCENARIO_NAMES = ('tip_in', 'tip_out')

#: signal levels of the measurement noise (see the module notes); angles in units of 2 alpha
NOISE_LEVELS = {'accel': 2.0, 't_m': 100.0, 'omega_m': 1.0, 'omega_l': 1.0}


@dataclasses.dataclass
class LoopResult:
    """A closed-loop run.

    Attributes
    ----------
    truth : dict of ndarray
        Plant truth at 1 kHz (``powertrain_sim.plant.TRUTH_FIELDS`` and 'alpha').
    status : dict of ndarray
        Per control period: 't', 'u', 'u_unlimited', 'a_ref', 'demand',
        'fallback' (0/1), 'backlash_mode' (0/1); 'controller' (list of str).
    estimate : dict of ndarray or None
        With estimated inputs, per control period: 't', 'theta_d', 'alpha'.
    metrics : dict
        SPEC section 5 metrics of the evaluated manoeuvre.
    t0, a_ref : float
        Start (s) and request (m/s^2) of the evaluated manoeuvre.
    counters : dict
        The arbiter's counters.
    law_periods : dict
        The arbiter's control periods per ``<law>_<status>`` of a law that reports its status (the
        MPC laws: ``phase1``, ``phase2`` planned; ``lq``, ``backup``, ``timeout`` its back-up ran).
    """

    truth: dict
    status: dict
    estimate: Optional[dict]
    metrics: dict
    t0: float
    a_ref: float
    counters: dict
    law_periods: dict = dataclasses.field(default_factory=dict)


def scenario_profile(scenario: str, warmup: float, v0: float = 5.0,
                     settle: float = 1.0, after: float = 2.5) -> tuple[DriverProfile, float, float]:
    """Acceleration profile: optional warm-up, then the evaluated manoeuvre.

    Returns the profile, t0 and a_ref of the manoeuvre.
    """
    if scenario not in SCENARIO_NAMES:
        raise ValueError(f'unknown scenario {scenario!r} (known: {", ".join(SCENARIO_NAMES)})')
    before, target = (-0.5, 1.5) if scenario == 'tip_in' else (1.5, -0.5)
    times, accels = [0.0], []
    if warmup > 0:
        # alternating tip-ins and tip-outs of varied size, 1.25 s each, no net speed change
        pattern = (0.8, -0.7, 1.2, -0.9, 0.6, -0.5, 1.0, -0.5)
        n = max(int(warmup / 1.25), 2)
        for k in range(n):
            accels.append(pattern[k % len(pattern)])
            times.append(times[-1] + 1.25)
        times[-1] = times[-2] + 1.25
    accels.append(before)
    t0 = times[-1] + settle
    times.append(t0)
    accels.append(target)
    return DriverProfile(scenario, tuple(times), tuple(accels), v0, t0 + after), t0, target


def _noise(rng, n: float, inp, alpha: float, i: float):
    if n <= 0:
        return inp
    g = rng.standard_normal(7) * n
    gap = 2.0 * alpha
    return dataclasses.replace(
        inp, accel=inp.accel + g[0] * NOISE_LEVELS['accel'], t_m=inp.t_m + g[1] * NOISE_LEVELS['t_m'],
        omega_m=inp.omega_m + g[2] * i * NOISE_LEVELS['omega_m'],
        omega_l=inp.omega_l + g[3] * NOISE_LEVELS['omega_l'],
        theta_m=inp.theta_m + g[4] * i * gap, theta_l=inp.theta_l + g[5] * gap,
        theta_d=inp.theta_d + g[6] * gap)


def _estimator(vehicle: Vehicle, config_file=None) -> OnlineEstimator:
    sec = load_estimator_config(config_file or default_params_path())
    return OnlineEstimator(vehicle, SizeParams.from_mapping(sec.get('size'), 'size'),
                           StateParams.from_mapping(sec.get('state'), 'state'), sec.get('prefilter'))


class ClosedLoop:
    """Plant + sensors (+ online estimator) + arbiter, stepped in time.

    Parameters
    ----------
    vehicle : Vehicle
        The controllers' and estimators' model (its alpha: the initial guess).
    true_vehicle : Vehicle
        The plant.
    arbiter : Arbiter
        Configured arbiter (its rate sets the control period).
    estimated : bool
        Feed the arbiter estimates (True) or the truth.
    noise : float
        Measurement-noise level (see the module notes).
    seed : int
        Seed of the road load, sensor pattern and noise.
    tooth_errors : bool
        Per-tooth flank errors on the sensors (engine 0.5 mrad, wheel 1.5 mrad).
    """

    def __init__(self, vehicle: Vehicle, true_vehicle: Vehicle, arbiter: Arbiter, estimated: bool,
                 noise: float = 0.0, seed: int = 0, tooth_errors: bool = True, v0: float = 5.0,
                 a0: float = -0.5, estimator_config=None):
        self.vehicle = vehicle
        self.arbiter = arbiter
        self.estimated = estimated
        self.noise = float(noise)
        self.rng = np.random.default_rng(seed + 1000)
        e_err, w_err = (0.0005, 0.0015) if tooth_errors else (0.0, 0.0)
        self.sim = Simulator(true_vehicle, PlantConfig(), ToothWheelConfig(e_err, 0.0, seed * 7 + 1),
                             ToothWheelConfig(w_err, 0.0, seed * 7 + 2), EcsConfig(), v0=v0, a0=a0,
                             seed=seed)
        self.est = _estimator(vehicle, estimator_config) if estimated else None
        step_ns = self.sim.plant.step_ns
        ctrl_ns = int(round(arbiter.dt * NS))
        if ctrl_ns % step_ns:
            raise ValueError(f'control period {arbiter.dt} s must be a multiple of the plant step '
                             f'{step_ns / NS} s')
        self.ctrl_every = ctrl_ns // step_ns
        self.ecs_every = self.sim.steps_per_period
        self._k = 0
        self._last_truth = None
        self.status = []
        self.est_log = []

    def _inputs(self, t: float):
        v = self.vehicle
        if not self.estimated:
            if self._last_truth is None:
                return None
            inp = from_truth(self._last_truth, v)
        else:
            est = self.est
            if est.x is None:
                return None
            inp = from_estimate(est.t, est.x, est.in_contact, est.alpha, v,
                                traverses=est.size.traverses)
            self.est_log.append((t, inp.theta_d, inp.alpha))
        return _noise(self.rng, self.noise, inp, inp.alpha, v.i)

    def run_until(self, t_end: float, pedal_of_t) -> None:
        """Advance to t_end (s); ``pedal_of_t(t)`` gives the pedal at each control period."""
        sim, arb = self.sim, self.arbiter
        n_end = int(round(t_end * NS / sim.plant.step_ns))
        while self._k < n_end:
            t = sim.t
            if self._k % self.ecs_every == 0:
                sim.sample_ecs()
            if self._k % self.ctrl_every == 0:
                arb.set_pedal(pedal_of_t(t))
                out = arb.step(t, self._inputs(t))
                sim.plant.request_torque(out.u)
                if sim.record and sim._ecs:
                    tt, c, _, tq, sp = sim._ecs[-1]
                    sim._ecs[-1] = (tt, c, sim.plant.u_request, tq, sp)
                if self.est is not None:
                    self.est.push_request(t, out.u)
                self.status.append((t, out.u, out.u_unlimited, out.a_ref, out.demand,
                                    1.0 if out.fallback else 0.0,
                                    1.0 if out.mode == 'backlash' else 0.0, out.controller))
            truth, e, w = sim.step()
            self._last_truth = truth
            if self.est is not None:
                self.est.push_edges(e, w)
                self.est.step(sim.t)
            self._k += 1

    def result(self, t0: float, a_ref: float, t_end: float) -> LoopResult:
        rec = self.sim.result()
        truth = rec.truth
        st = self.status
        arr = np.array([s[:7] for s in st], dtype=float).reshape(-1, 7)
        status = {k: arr[:, j] for j, k in enumerate(('t', 'u', 'u_unlimited', 'a_ref', 'demand',
                                                     'fallback', 'backlash_mode'))}
        status['controller'] = [s[7] for s in st]
        est = None
        if self.est_log:
            e = np.array(self.est_log, dtype=float)
            est = {'t': e[:, 0], 'theta_d': e[:, 1], 'alpha': e[:, 2]}
        m = manoeuvre_metrics(truth, t0, a_ref, t_end, alpha=float(truth['alpha'][0]),
                              i_gear=self.sim.vehicle.i)
        return LoopResult(truth, status, est, m, t0, a_ref, dict(self.arbiter.counters),
                          self.arbiter.law_period_counts())


def _check(alpha_scale: float, noise: float) -> None:
    if not (math.isfinite(alpha_scale) and alpha_scale > 0):
        raise ValueError(f'alpha_scale must be > 0, got {alpha_scale!r}')
    if not (math.isfinite(noise) and 0 <= noise <= 1):
        raise ValueError(f'noise must be within [0, 1], got {noise!r}')


def prepare_loop(vehicle: Vehicle, estimated: bool = False, alpha_scale: float = 1.0,
                 noise: float = 0.0, scenario: str = 'tip_in', rate: float = 100.0, seed: int = 0,
                 warmup: Optional[float] = None, arbiter_params: Optional[dict] = None,
                 tooth_errors: bool = True, estimator_config=None, after: float = 2.5):
    """A loop run under ``industrial`` up to 0.5 s before the manoeuvre.

    Returns (loop, profile, t0, a_ref). :func:`finish_loop` runs a law from
    there; the same prepared loop can be cloned for several laws (the
    warm-up does not depend on the law).
    """
    _check(alpha_scale, noise)
    if warmup is None:
        warmup = 20.0 if estimated else 0.0
    ap = dict(arbiter_params or {})
    ap.update(controller='industrial', rate=float(rate))
    params = ArbiterParams.from_mapping(ap)
    arb = Arbiter(vehicle, params)
    true_v = vehicle.replace(alpha=vehicle.alpha * alpha_scale)
    profile, t0, a_ref = scenario_profile(scenario, warmup, after=after)
    loop = ClosedLoop(vehicle, true_v, arb, estimated, noise, seed, tooth_errors, v0=profile.v0,
                      a0=profile.accels[0], estimator_config=estimator_config)
    loop.profile = profile
    loop.pedal_map = PedalMap(params.a_released, params.a_full)
    if warmup > 0:
        loop.run_until(t0 - 0.5, lambda t: loop.pedal_map.pedal(profile.a_ref(t)))
    return loop, profile, t0, a_ref


def finish_loop(loop: ClosedLoop, controller: str, law_params: Optional[dict], t0: float,
                a_ref: float, take: bool = False) -> LoopResult:
    """Run ``controller`` on a prepared loop (a copy unless ``take``) to the end."""
    loop = loop if take else clone(loop)
    lp = dict(law_params or {})
    loop.arbiter.set_primary(controller, lp.get(controller))
    if 'industrial' in lp:
        loop.arbiter.laws['industrial'] = make_controller('industrial', loop.vehicle, lp['industrial'],
                                                          loop.arbiter.dt)
    prof = loop.profile
    loop.run_until(prof.duration, lambda t: loop.pedal_map.pedal(prof.a_ref(t)))
    return loop.result(t0, a_ref, prof.duration)


def run_closed_loop(vehicle: Vehicle, controller: str = 'industrial', law_params: Optional[dict] = None,
                    estimated: bool = False, alpha_scale: float = 1.0, noise: float = 0.0,
                    scenario: str = 'tip_in', rate: float = 100.0, seed: int = 0,
                    warmup: Optional[float] = None, arbiter_params: Optional[dict] = None,
                    tooth_errors: bool = True, estimator_config=None, after: float = 2.5) -> LoopResult:
    """Run one closed-loop manoeuvre and measure it (SPEC section 5).

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file's car: the controllers' and estimators' model.
    controller : str
        Law name (:data:`~.laws.CONTROLLERS`).
    law_params : dict, optional
        Parameters per law name, e.g. ``{'pid': {'kp': 30.0}}``.
    estimated : bool
        Inputs from the estimators (pulse sensors + ECS) instead of the truth.
    alpha_scale : float
        The plant's true alpha is this times the vehicle file's.
    noise : float
        Measurement-noise level (0.05: Paper I's 5 %).
    scenario : str
        'tip_in' or 'tip_out'.
    rate : float
        Control rate (Hz).
    warmup : float, optional
        Seconds of warm-up driving (under ``industrial``) before the
        manoeuvre; default 20 s with estimated inputs, none with the truth.
    arbiter_params : dict, optional
        Further :class:`ArbiterParams` keys.
    after : float
        Seconds simulated after the request step.
    """
    if controller not in CONTROLLERS:
        raise ValueError(f'unknown controller {controller!r} (known: {", ".join(CONTROLLERS)})')
    loop, _, t0, a_ref = prepare_loop(vehicle, estimated, alpha_scale, noise, scenario, rate, seed, warmup,
                                      arbiter_params, tooth_errors, estimator_config, after)
    return finish_loop(loop, controller, law_params, t0, a_ref, take=True)


def clone(loop: ClosedLoop) -> ClosedLoop:
    """An independent copy of a loop (e.g. after a shared warm-up)."""
    return copy.deepcopy(loop)


#: a manoeuvre's first this many seconds are not steady driving (:func:`request_chatter`)
SETTLE_AFTER_TIP = 1.0


@dataclasses.dataclass
class DriveResult:
    """A closed-loop estimation drive.

    Attributes
    ----------
    truth, status, estimate, counters
        As in :class:`LoopResult`.
    profile : DriverProfile
        The drive.
    manoeuvres : list of dict
        Per manoeuvre (:func:`drive_metrics`).
    summary : dict
        :func:`drive_summary`.
    """

    truth: dict
    status: dict
    estimate: Optional[dict]
    counters: dict
    profile: DriverProfile
    manoeuvres: list
    summary: dict


def drive_metrics(truth: dict, profile: DriverProfile, i_gear: float, status: Optional[dict] = None,
                  margin: float = 0.3) -> list[dict]:
    """SPEC section 5 metrics of every manoeuvre of a drive.

    Each row: 'k', 'kind', 't0', 't_end', 'a_before', 'a_ref' and the metric keys;
    with ``status`` also 'controller' (the laws active in the manoeuvre,
    joined by '+'). Manoeuvres that start less than ``margin`` s before the
    end of the data are left out.
    """
    rows = []
    t_last = float(truth['t'][-1])
    alpha = float(truth['alpha'][0])
    for k, man in enumerate(profile.manoeuvres):
        if man.t0 >= t_last - margin:
            break
        m = manoeuvre_metrics(truth, man.t0, man.a_after, min(man.t_end, t_last), alpha=alpha, i_gear=i_gear)
        row = {'k': k, 'kind': man.kind, 't0': man.t0, 't_end': man.t_end, 'a_before': man.a_before,
               'a_ref': man.a_after}
        row.update(m)
        if status is not None:
            t = np.asarray(status['t'])
            sel = np.flatnonzero((t >= man.t0) & (t < man.t_end))
            row['controller'] = '+'.join(sorted({status['controller'][j] for j in sel}))
        rows.append(row)
    return rows


def request_chatter(status: dict, profile: DriverProfile, t_from: float = 0.0) -> Optional[float]:
    """Chatter of the torque request in steady driving (Nm).

    The standard deviation of the request's change per control period over
    the periods after ``t_from`` that lie at least :data:`SETTLE_AFTER_TIP` s
    after every change of the driver's request (steady driving, where a
    smooth driver request should give a smooth torque request); None if
    there are none.
    """
    t = np.asarray(status['t'], dtype=float)
    u = np.asarray(status['u'], dtype=float)
    if len(t) < 3:
        return None
    du = np.diff(u)
    tt = t[1:]
    quiet = tt >= t_from
    for t_step in profile.times[1:]:
        quiet &= ~((tt > t_step - 0.05) & (tt < t_step + SETTLE_AFTER_TIP))
    return float(np.std(du[quiet])) if np.count_nonzero(quiet) >= 10 else None


def drive_summary(rows: list[dict], status: Optional[dict] = None, profile: Optional[DriverProfile] = None,
                  law: Optional[str] = None) -> dict:
    """Worst contact jerk and mean rise time per kind, and the request chatter.

    With ``law``, only the manoeuvres run by that law alone count (not those
    under the fallback while alpha_hat is learnt); 'manoeuvres' says how
    many. A manoeuvre that never reaches 0.9 a_ref counts as 'not_risen'.
    """
    out = {}
    use = [r for r in rows if law is None or r.get('controller') == law]
    for kind in ('tip_in', 'tip_out'):
        rs = [r for r in use if r['kind'] == kind]
        cj = [r['contact_jerk'] for r in rs if r['contact_jerk'] is not None]
        rise = [r['rise_time'] for r in rs if r['rise_time'] is not None]
        out[kind] = {
            'manoeuvres': len(rs), 'contact_jerk_max': max(cj) if cj else None,
            'contact_jerk_mean': float(np.mean(cj)) if cj else None,
            'rise_time_mean': float(np.mean(rise)) if rise else None,
            'rise_time_max': max(rise) if rise else None, 'not_risen': len(rs) - len(rise),
        }
    if status is not None and profile is not None:
        t_from = min((r['t0'] for r in use), default=0.0) if law is not None else 0.0
        out['request_chatter'] = request_chatter(status, profile, t_from)
    return out


def run_drive(vehicle: Vehicle, controller: str = 'lq', law_params: Optional[dict] = None,
              estimated: bool = True, alpha_scale: float = 1.0, noise: float = 0.0, seconds: float = 30.0,
              seed: int = 0, rate: float = 100.0, arbiter_params: Optional[dict] = None,
              tooth_errors: bool = True, estimator_config=None) -> DriveResult:
    """Run the closed loop on the estimation drive (seed ``seed``) and measure each manoeuvre.

    The arbiter runs ``controller`` from the start; on estimated inputs a
    switching law waits for alpha_hat (``min_traverses``, ``industrial`` until
    then), as in the car and in ``make demo``. Other parameters as
    :func:`run_closed_loop`.
    """
    from powertrain_sim.scenarios import make_profile
    if controller not in CONTROLLERS:
        raise ValueError(f'unknown controller {controller!r} (known: {", ".join(CONTROLLERS)})')
    _check(alpha_scale, noise)
    ap = dict(arbiter_params or {})
    ap.update(controller=controller, rate=float(rate))
    params = ArbiterParams.from_mapping(ap)
    arb = Arbiter(vehicle, params, law_params)
    profile = make_profile('estimation_drive', seconds=seconds, seed=seed)
    true_v = vehicle.replace(alpha=vehicle.alpha * alpha_scale)
    loop = ClosedLoop(vehicle, true_v, arb, estimated, noise, seed, tooth_errors, v0=profile.v0,
                      a0=profile.accels[0], estimator_config=estimator_config)
    pm = PedalMap(params.a_released, params.a_full)
    loop.run_until(profile.duration, lambda t: pm.pedal(profile.a_ref(t)))
    res = loop.result(0.0, profile.accels[0], profile.duration)
    rows = drive_metrics(res.truth, profile, vehicle.i, res.status)
    return DriveResult(res.truth, res.status, res.estimate, res.counters, profile, rows,
                       drive_summary(rows, res.status, profile, law=controller))
