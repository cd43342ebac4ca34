"""The MPC laws' own figures for the control benchmark: Paper III's model and the compute per step.

- :func:`pwa_tip_in`: a law in closed loop on the PWA model of Paper III §5.1
  (its own model: dead zone, no damping, no delay, b_l = 5.6; exact
  continuous-time simulation), from the tip-in start; the times the thesis
  gives for approach B (Fig. 5: the almost-contact set at 0.17 s, a >=
  1.5 m/s^2 at 0.28 s).
- :class:`StepTimer`: ``time.perf_counter`` around every ``update()`` of a
  law (the control benchmark times the MPC laws in its own nominal tip-ins,
  from 0.5 s before the tip-in to the end of the scenario): all periods, and
  the periods the MPC itself ran (phase 1 or 2, the LPs), in ms.
"""
from __future__ import annotations

import time

import numpy as np

from backlash_common.vehicle import Vehicle

from .base import CONTACT
from .laws import CONTROLLERS, make_controller
from .laws.mpc_model import PWASimulator, pwa_input, tip_in_state

__all__ = ['pwa_tip_in', 'StepTimer', 'MPC_LAWS']

#: the MPC laws of :data:`~.laws.CONTROLLERS`
MPC_LAWS = ('mpc_b', 'mpc_c')


def pwa_tip_in(vehicle: Vehicle, name: str = 'mpc_b', params=None, t_end: float = 0.5,
               a_ref: float = 1.5, dt: float = 0.01):
    """Run ``name`` (``params``: its parameter object or a mapping) on the PWA model; (law, SimResult, figures).

    The model has no engine delay (Paper III's has none): the law sees the
    vehicle with L_e = 0. Figures (s from the tip-in): ``t_almost_contact``
    (the first period of phase 2), ``t_accel`` (a >= a_ref), ``t_handover``
    (the first period the law's status is 'lq' after phase 2), None if not reached.
    """
    law = make_controller(name, vehicle.replace(L_e=0.0), params, dt)
    m = law.model
    alpha = vehicle.alpha
    x0, u0 = tip_in_state(m, alpha)
    law.reset(pwa_input(m, 0.0, x0, 0.0, alpha, -0.5), u0)
    lo, hi = vehicle.u_min, vehicle.T_m_max

    def control(t, x, theta_l, accel):
        u = law.update(pwa_input(m, t, x, theta_l, alpha, accel), a_ref, 60.0, CONTACT, 1)
        applied = min(max(u, lo), hi)
        law.track(applied)
        return applied, (law.last_status, u)

    res = PWASimulator(m, alpha).run(x0, t_end, control)
    st = [(t, info[0]) for t, info in res.log]
    t2 = next((t for t, s in st if s == 'phase2'), None)
    t_hand = next((t for (t, s), (_, nxt) in zip(st, st[1:]) if s == 'phase2' and nxt == 'lq'), None)
    reached = np.flatnonzero(res.accel >= a_ref)
    figs = {'t_almost_contact': t2, 't_accel': float(res.t[reached[0]]) if len(reached) else None,
            't_handover': None if t_hand is None else t_hand + dt}
    return law, res, figs


def _pct(ms: list) -> dict:
    a = np.asarray(ms)
    if not len(a):
        return {'n': 0, 'p50_ms': None, 'p99_ms': None, 'max_ms': None}
    return {'n': int(len(a)), 'p50_ms': float(np.percentile(a, 50)), 'p99_ms': float(np.percentile(a, 99)),
            'max_ms': float(a.max())}


class StepTimer:
    """Times every ``update()`` of law ``name``'s class while active (``with StepTimer('mpc_b') as tm:``).

    ``time.perf_counter`` around the call (wall time of the law's arithmetic and LPs, ms); the class's
    own ``update`` is put back on exit.
    """

    def __init__(self, name: str):
        self.cls = CONTROLLERS[name][0]
        self.rec: list = []           # (t of the input (s), ms, the law's last_status)

    def __enter__(self) -> 'StepTimer':
        cls, rec = self.cls, self.rec
        self._own = cls.__dict__.get('update')      # None: inherited (MPCC from MPCB)
        orig = cls.update

        def timed(law, inp, *a, **k):
            t = time.perf_counter()
            out = orig(law, inp, *a, **k)
            rec.append((inp.t, (time.perf_counter() - t) * 1e3, law.last_status))
            return out

        cls.update = timed
        return self

    def __exit__(self, *exc) -> None:
        if self._own is None:
            del self.cls.update
        else:
            self.cls.update = self._own

    def summary(self, t_from: float) -> dict:
        """ms per update from ``t_from`` (s) on: ``all`` periods and the ``mpc`` ones (phase 1 or 2, the LPs)."""
        win = [(d, s) for t, d, s in self.rec if t >= t_from]
        return {'all': _pct([d for d, _ in win]), 'mpc': _pct([d for d, s in win if s in ('phase1', 'phase2')])}
