"""The arbiter core: pedal, fallback on stale/invalid inputs, bumpless transfer, hysteresis, limits."""
import dataclasses
import math

import numpy as np
import pytest

from backlash_controller.arbiter import Arbiter, ArbiterParams
from backlash_controller.signals import ControlInput
from backlash_common.vehicle import default_vehicle

V = default_vehicle()


def inp(t, theta_d=-0.04, accel=-0.5, alpha=0.029, omega_l=15.0, valid=True, **kw):
    x = dict(t=t, theta_m=V.i * (10.0 + theta_d), omega_m=V.i * omega_l, theta_l=10.0, omega_l=omega_l,
             accel=accel, t_m=-10.0, t_l=20.0, theta_d=theta_d, alpha=alpha, valid=valid)
    x.update(kw)
    return ControlInput(**x)


def arb(controller='switching_mod', **kw):
    return Arbiter(V, ArbiterParams.from_mapping(dict(controller=controller, **kw)))


def test_pedal_map_clamp_and_reject():
    a = arb()
    assert a.set_pedal(0.5)
    out = a.step(0.0, inp(0.0))
    assert out.a_ref == pytest.approx(-1.0 + 0.5 * 4.0)   # default map -1.0 .. 3.0 m/s^2
    assert a.set_pedal(1.7) and a.pedal == 1.0 and a.counters['pedal_clamped'] == 1
    assert a.set_pedal(-3) and a.pedal == 0.0 and a.counters['pedal_clamped'] == 2
    assert not a.set_pedal(float('nan')) and a.pedal == 0.0 and a.counters['pedal_rejected'] == 1
    assert not a.set_pedal('x') and a.counters['pedal_rejected'] == 2
    assert a.set_accel_request(1.5) and a.pedal == pytest.approx(2.5 / 4.0)


def test_fallback_in_the_same_period_when_inputs_go_stale():
    a = arb(stale_after=0.03)
    a.set_pedal(0.1)
    for k in range(10):
        out = a.step(k * 0.01, inp(k * 0.01))
    assert out.controller == 'switching_mod' and not out.fallback
    # the estimates stop at t = 0.09; at t = 0.13 they are 0.04 s old
    out = a.step(0.10, inp(0.09))
    assert out.controller == 'switching_mod'
    out = a.step(0.13, inp(0.09))
    assert out.controller == 'industrial' and out.fallback and 'stale' in out.decision
    assert a.counters['fallbacks'] == 1 and a.counters['stale_inputs'] >= 1


@pytest.mark.parametrize('bad', [dict(theta_d=math.nan), dict(accel=math.inf), dict(alpha=0.0)])
def test_fallback_on_invalid_inputs(bad):
    a = arb()
    a.set_pedal(0.1)
    before = a.step(0.0, inp(0.0))
    x = inp(0.01, **bad)
    if not bad.get('alpha', 1.0) == 0.0:
        x = dataclasses.replace(x, valid=False)
    out = a.step(0.01, x)
    assert out.controller == 'industrial' and out.fallback
    # industrial follows the driver's demand (pedal 0.1: a_ref -0.6 m/s^2 at the last valid speed,
    # 15 m/s wheel speed: -24.03 Nm), which the contact law requested the period before: the
    # fallback neither jumps nor takes anything from the bad input
    assert out.demand == pytest.approx(before.demand, abs=1e-9) == pytest.approx(-24.0266, abs=1e-3)
    assert out.u == pytest.approx(out.demand, abs=1e-9) and out.u == pytest.approx(before.u, abs=1e-9)
    assert V.u_min <= out.u <= V.T_m_max


def test_recovers_after_recover_time_and_only_in_contact():
    a = arb(recover_time=0.1)
    a.set_pedal(0.1)
    a.step(0.0, None)
    assert a.active == 'industrial'
    outs = [a.step(0.01 * k, inp(0.01 * k)) for k in range(1, 20)]
    first = next(k for k, o in enumerate(outs, 1) if o.controller == 'switching_mod')
    assert first * 0.01 >= 0.1 + 0.01 - 1e-9
    # inputs good but the powertrain in the gap: stay on the fallback
    b = arb(recover_time=0.0)
    b.step(0.0, None)
    assert b.step(0.01, inp(0.01, theta_d=0.0)).controller == 'industrial'
    assert b.step(0.02, inp(0.02, theta_d=-0.04)).controller == 'switching_mod'


def test_bumpless_bound_at_every_switch():
    """A tip-in with the switching law: at each switch of law or mode the request
    moves at most switch_rate * dt per period."""
    rate = 2000.0
    a = arb(switch_rate=rate, stale_after=0.03)
    dt = a.dt
    a.set_pedal(0.0)
    u_prev, steps = None, []
    td = -0.04
    for k in range(120):
        t = k * dt
        if k == 10:
            a.set_pedal(0.6)                      # tip-in
        # theta_d sweeps through the gap: contact -> backlash -> contact
        td = min(td + (0.004 if k >= 15 else 0.0), 0.06)
        x = inp(t, theta_d=td, accel=0.0 if abs(td) < 0.029 else 0.5)
        if 60 <= k < 64:
            x = inp(t - 0.1, theta_d=td)          # stale: fallback and back
        out = a.step(t, x)
        if u_prev is not None and out.decision and ('->' in out.decision):
            steps.append(abs(out.u - u_prev))
        u_prev = out.u
    assert a.counters['mode_switches'] >= 2 and a.counters['fallbacks'] == 1
    assert steps and max(steps) <= rate * dt + 1e-9


class Scripted:
    """A law whose outputs are given (Nm), one per period."""

    name, switching, mode, params, last_status = 'scripted', False, 'contact', None, None

    def __init__(self, outs):
        self.outs = list(outs)

    def reset(self, inp, u_prev):
        pass

    def update(self, inp, a_ref, demand, mode='contact', side=1):
        return self.outs.pop(0)

    def track(self, u):
        pass


def test_bumpless_slew_ends_when_the_law_comes_back_across_the_request():
    """After a switch the request slews towards the law's output; when that output
    turns and crosses the slewed request (a gap law that first drives the engine
    hard one way, then brakes), the transfer is complete and the law is followed
    at once -- the slew must not hold back its braking."""
    a = arb('pid', recover_time=0.0)      # switch_rate 10000 Nm/s at 100 Hz: 100 Nm per period
    a.set_pedal(0.3)
    a.force_industrial_until = 0.05
    for k in range(5):
        u0 = a.step(k * 0.01, inp(k * 0.01)).u
    a.laws['pid'] = Scripted([u0 - 800.0, u0 - 700.0, u0 + 150.0, u0 + 20.0])
    us = [a.step(k * 0.01, inp(k * 0.01)).u for k in range(5, 9)]
    assert us[0] == pytest.approx(u0 - 100.0)     # the switch: one bounded step
    assert us[1] == pytest.approx(u0 - 200.0)     # still slewing towards the law
    assert us[2] == pytest.approx(u0 + 150.0)     # the law came back across: followed
    assert us[3] == pytest.approx(u0 + 20.0)


def test_mode_hysteresis_no_chatter():
    """theta_d jittering around the gap edge: the hysteresis keeps the mode."""
    a = arb(mode_hysteresis=0.002, min_dwell=0.02)
    a.set_pedal(0.6)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    rng = np.random.default_rng(0)
    for k in range(1, 200):
        td = -0.029 + 0.0008 * rng.standard_normal()   # within the hysteresis band
        a.step(0.01 * k, inp(0.01 * k, theta_d=td))
    assert a.counters['mode_switches'] == 0


def test_gap_mode_only_during_a_manoeuvre():
    """A gap that opens with no tip-in/out (shuffle) stays with the contact law."""
    a = arb()
    a.set_pedal(0.6)                   # positive demand from the start: no sign change
    for k in range(60):
        a.step(0.01 * k, inp(0.01 * k, theta_d=0.05 if k < 20 else 0.0))
    assert a.counters['mode_switches'] == 0 and a.mode == 'contact'


def test_request_always_within_limits_whatever_the_inputs():
    rng = np.random.default_rng(1)
    specials = [math.nan, math.inf, -math.inf, 1e300, -1e300, 0.0]
    for name in ('industrial', 'pid', 'pid_comp', 'switching', 'switching_mod', 'lq'):
        a = arb(name)
        for k in range(400):
            vals = {f: (rng.choice(specials) if rng.random() < 0.2 else rng.normal(0, 1e3))
                    for f in ('theta_m', 'omega_m', 'theta_l', 'omega_l', 'accel', 't_m', 't_l', 'theta_d')}
            a.set_pedal(rng.choice([rng.random(), math.nan, 3.0, -1.0]))
            x = ControlInput(t=0.01 * k, alpha=abs(rng.normal(0.03, 0.05)), **vals)
            from backlash_controller.signals import _checked
            out = a.step(0.01 * k, _checked(x) if rng.random() < 0.9 else None)
            assert V.u_min <= out.u <= V.T_m_max, (name, k, out)
            assert math.isfinite(out.u)


def test_parameters_validated_by_name():
    with pytest.raises(ValueError, match="'controller'"):
        ArbiterParams.from_mapping({'controller': 'fuzzy'})
    with pytest.raises(ValueError, match="'rate'"):
        ArbiterParams.from_mapping({'rate': 0.0})
    with pytest.raises(ValueError, match='unknown parameter'):
        ArbiterParams.from_mapping({'rat': 100.0})
    # a count is a whole number: 2.5 attempts refused by name; 3.0 (as YAML or a ROS double gives it) is 3
    with pytest.raises(ValueError, match="'max_gap_attempts': expected a whole number, got 2.5"):
        ArbiterParams.from_mapping({'max_gap_attempts': 2.5})
    p = ArbiterParams.from_mapping({'max_gap_attempts': 3.0, 'min_traverses': 4})
    assert (p.max_gap_attempts, p.min_traverses) == (3, 4) and type(p.max_gap_attempts) is int


def test_runs_at_1_khz():
    a = arb(rate=1000.0)
    assert a.dt == pytest.approx(0.001)
    a.set_pedal(0.6)
    for k in range(50):
        out = a.step(0.001 * k, inp(0.001 * k))
    assert out.controller == 'switching_mod' and math.isfinite(out.u)


def test_switching_law_waits_for_alpha_to_be_learnt():
    a = arb(min_traverses=3)
    a.set_pedal(0.1)
    out = a.step(0.0, dataclasses.replace(inp(0.0), source='estimate', traverses=1))
    assert out.controller == 'industrial' and 'not learnt' in out.decision
    a2 = arb(min_traverses=3, recover_time=0.0)
    a2.step(0.0, None)
    out = a2.step(0.01, dataclasses.replace(inp(0.01), source='estimate', traverses=3))
    assert out.controller == 'switching_mod'


@pytest.mark.parametrize('controller', ['switching_mod', 'lq'])
def test_an_implausible_alpha_hat_falls_back(controller):
    """A size estimate beyond the vehicle file's alpha x/÷ alpha_band (4): the law tuned on it does not run."""
    a = arb(controller, recover_time=0.0, alpha_band=4.0)
    a.set_pedal(0.1)
    a.step(0.0, None)
    assert a.step(0.01, inp(0.01)).controller == controller
    out = a.step(0.02, inp(0.02, alpha=V.alpha / 4 * 0.99))           # 0.0072 rad: a diverged estimate
    assert out.controller == 'industrial' and out.fallback and 'implausible' in out.decision, out
    assert a.counters['implausible_alpha'] == 1
    out = a.step(0.03, inp(0.03, alpha=V.alpha * 4 * 1.01))
    assert out.controller == 'industrial' and a.counters['implausible_alpha'] == 2
    for k, alpha in enumerate((V.alpha / 4 * 1.01, V.alpha * 4 * 0.99)):   # inside the band: the law runs
        out = a.step(0.04 + 0.01 * k, inp(0.04 + 0.01 * k, alpha=alpha))
        assert out.controller == controller and not out.fallback
    with pytest.raises(ValueError, match='alpha_band'):
        ArbiterParams.from_mapping({'alpha_band': 0.5})


def test_gap_at_tip_takes_the_gap_law_at_the_tip_and_lands_on_the_demanded_side():
    from backlash_controller.laws import CONTROLLERS
    a = Arbiter(V, ArbiterParams.from_mapping({'controller': 'switching_mod', 'min_dwell': 0.0}),
                {'switching_mod': CONTROLLERS['switching_mod'][1](gap_at_tip=True)})
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    assert a.mode == 'contact'
    a.set_pedal(0.6)                                  # tip-in
    a.step(0.01, inp(0.01, theta_d=-0.04))
    assert a.mode == 'backlash' and a.side == 1       # still on the old side, gap law on
    a.step(0.02, inp(0.02, theta_d=-0.035))
    assert a.mode == 'backlash'                       # the old side is not a landing
    a.step(0.03, inp(0.03, theta_d=0.0))
    a.step(0.04, inp(0.04, theta_d=0.03))
    assert a.mode == 'contact' and a.side == 1
    # later shuffle through the gap: no new gap mode without a new tip
    a.step(0.05, inp(0.05, theta_d=0.0))
    assert a.mode == 'contact'


def test_gap_at_tip_gives_up_after_max_gap_time():
    from backlash_controller.laws import CONTROLLERS
    a = Arbiter(V, ArbiterParams.from_mapping({'controller': 'switching_mod', 'min_dwell': 0.0,
                                               'max_gap_time': 0.1}),
                {'switching_mod': CONTROLLERS['switching_mod'][1](gap_at_tip=True)})
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    a.set_pedal(0.6)
    for k in range(1, 20):
        a.step(0.01 * k, inp(0.01 * k, theta_d=-0.04))   # the gap never opens
    assert a.mode == 'contact' and a.counters['mode_switches'] == 2


def test_gap_mode_attempts_limited_per_manoeuvre():
    """Landings that bounce back to the old side: after max_gap_attempts the contact law goes on alone."""
    a = arb(min_dwell=0.0, max_gap_attempts=2)
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    a.set_pedal(0.6)
    td_seq = [-0.04, 0.0, -0.04, 0.0, -0.04, 0.0, -0.04, 0.0]   # gap, bounce back, ...
    for k, td in enumerate(td_seq, 1):
        a.step(0.01 * k, inp(0.01 * k, theta_d=td))
    assert a.counters['mode_switches'] == 4          # two entries, two returns; no third entry
    assert a.mode == 'contact'


def _lq_arbiter(**law):
    from backlash_controller.laws.lq import LQParams
    return Arbiter(V, ArbiterParams.from_mapping({'controller': 'lq', 'min_dwell': 0.0}),
                   {'lq': LQParams(**law)})


def _moving(t, theta_d, omega_d):
    return inp(t, theta_d=theta_d, omega_m=V.i * (15.0 + omega_d))


def test_contact_lead_gives_contact_mode_before_the_predicted_contact():
    """contact_lead = 0.02 s: contact mode once theta_d + omega_d * 0.02 reaches alpha."""
    a = _lq_arbiter(contact_lead=0.02)
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    a.set_pedal(0.6)                                          # tip-in
    a.step(0.01, _moving(0.01, -0.02, 0.6))
    assert a.mode == 'backlash'
    a.step(0.02, _moving(0.02, 0.0, 0.6))                     # 0.0 + 0.012 < 0.029
    assert a.mode == 'backlash'
    a.step(0.03, _moving(0.03, 0.018, 0.6))                   # 0.018 + 0.012 >= 0.029
    assert a.mode == 'contact' and a.side == 1


def test_contact_lead_keeps_the_demanded_side_until_the_contact():
    """A long lead can give contact mode with theta_d still on the old side's half of
    the gap: the law must aim at the demanded side, not at the sign of theta_d."""
    a = _lq_arbiter(contact_lead=0.1)
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    a.set_pedal(0.6)
    a.step(0.01, _moving(0.01, -0.02, 0.3))                   # -0.02 + 0.03 < 0.029: gap
    assert a.mode == 'backlash'
    a.step(0.02, _moving(0.02, -0.01, 0.5))                   # -0.01 + 0.05 >= 0.029: contact mode
    assert a.mode == 'contact' and a.side == 1
    a.step(0.03, _moving(0.03, -0.005, 0.5))
    assert a.mode == 'contact' and a.side == 1                # still closing in on +alpha
    a.step(0.04, _moving(0.04, 0.03, 0.0))
    assert a.mode == 'contact' and a.side == 1


def test_without_contact_lead_contact_mode_waits_for_the_contact():
    a = _lq_arbiter()
    a.set_pedal(0.0)
    a.step(0.0, inp(0.0, theta_d=-0.04))
    a.set_pedal(0.6)
    a.step(0.01, _moving(0.01, -0.02, 0.6))
    a.step(0.02, _moving(0.02, 0.025, 1.0))
    assert a.mode == 'backlash'
    a.step(0.03, _moving(0.03, 0.03, 0.5))
    assert a.mode == 'contact' and a.side == 1


def test_gap_mode_that_never_lands_times_out_towards_the_demanded_side():
    """Estimates that never show the landing (theta_d stuck inside the gap): after
    max_gap_time the gap mode ends, counted and named, and the contact law aims at
    the demanded side -- the arbiter must not hold the engine in the gap for good
    (seen once in the 7-process graph: gap mode from a tip-out to the end of the run)."""
    a = arb(min_dwell=0.0, max_gap_time=0.2)
    a.set_pedal(0.6)
    a.step(0.0, inp(0.0, theta_d=0.04, accel=0.5))
    a.set_pedal(0.0)                                       # tip-out
    a.step(0.01, inp(0.01, theta_d=0.0))
    assert a.mode == 'backlash' and a.side == -1
    outs = [a.step(0.01 * k, inp(0.01 * k, theta_d=-0.01)) for k in range(2, 30)]
    assert a.mode == 'contact' and a.side == -1 and a.counters['gap_timeouts'] == 1
    assert any('timed out' in o.decision for o in outs)
    switch = next(k for k, o in enumerate(outs) if 'timed out' in o.decision)
    assert 0.2 <= outs[switch].t - 0.01 <= 0.2 + 0.011
    assert all(o.mode == 'contact' for o in outs[switch:])   # no re-entry without a new tip
