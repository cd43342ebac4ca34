"""Result of the optimal traverse: SPEC section 5 figures, trajectories, JSON/CSV forms.

Definitions (t0 = 0: the driver's step; with ``with_delay`` the plant
answers from L_e on, and every time below includes it):

- ``t_enter`` end of phase 1 (the gap opens), ``t_contact`` end of phase 2,
  ``traverse_time = t_contact - t_enter``, ``time_to_contact = t_contact``;
- ``impact_speed``: omega_d = omega_m / i - omega_l at contact (rad/s);
- ``total_time``: t_F, the end of phase 3 (a = a_final): the objective;
- ``response_time``: first time a >= a_final (Paper II's "response time";
  = total_time unless a overshoots earlier); ``rise_time``: SPEC's, first
  time a >= 0.9 a_final;
- ``contact_jerk``, ``max_jerk``: this project's jerk measure
  (powertrain_sim.metrics: (a(t) - a(t - 10 ms)) / 10 ms on a 0.1 ms
  resampling, a(t < 0) = the start's), over [t_contact, t_contact + 0.05 s]
  and [0, t_F]; the trajectory ends at t_F, so the contact window is cut there;
- ``contact_jerk_continuous``, ``max_jerk_continuous``: the model's da/dt
  (Paper II's "jerk", without the step of a at contact) just after contact and
  over the collocation points.

Resampling between collocation nodes uses the cubic Hermite interpolant of
the states that Hermite-Simpson collocation itself assumes.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from backlash_common.vehicle import Vehicle
from powertrain_sim.metrics import jerk

from . import model as M
from .collocation import PhaseSolution
from .problem import JERK_WINDOW

__all__ = ['OcpResult', 'DENSE_DT', 'TRAJECTORY_COLUMNS']

#: resampling step of the jerk measure (s)
DENSE_DT = 1e-4
#: the columns of :meth:`OcpResult.trajectory` (units: s, rad, rad/s, Nm, m/s^2, m/s^3, m/s)
TRAJECTORY_COLUMNS = ('t', 'phase', 'theta_d', 'omega_d', 'omega_m', 'omega_l', 'T_m', 'theta_b', 'u', 'request_t',
                      'T_s', 'a', 'jerk', 'v_engine', 'v_wheel')


@dataclasses.dataclass
class OcpResult:
    """Optimal open-loop traverse. ``phases`` hold the collocation points (t absolute, plant time).

    ``u`` is the engine-lag input (eq. 20 without the delay); with the delay
    the request is the same signal sent L_e earlier (``request_t = t - delay_s``).
    """

    vehicle: Vehicle
    variant: str
    a_final: float
    delay_s: float
    phases: list            #: PhaseSolution per phase; a leading 'delay' phase with the delay
    status: str
    iterations: int
    solve_time_s: float     #: sum over the meshes of building the NLP, IPOPT and the checks (s)
    max_defect: float
    max_integration_error: float
    meshes: list
    settings: dict = dataclasses.field(default_factory=dict)
    wall_time_s: float = 0.0   #: whole solve_traverse call: guess, all meshes, post-processing (s)
    figures: dict = dataclasses.field(default_factory=dict, init=False)   #: set from the phases

    def __post_init__(self):
        self.figures = self._figures()

    # -- trajectories ------------------------------------------------------
    def _mode(self, ph: PhaseSolution) -> str:
        return 'contact_neg' if ph.name == 'delay' else ph.name

    def phase(self, name: str) -> PhaseSolution:
        """The phase called ``name`` ('delay', 'contact_neg', 'gap', 'contact_pos')."""
        for ph in self.phases:
            if ph.name == name:
                return ph
        raise KeyError(name)

    def dense(self, dt: float = DENSE_DT) -> dict:
        """States resampled every ``dt`` (phase ends included): t, x (m, 5), phase index, a, jerk, u, and
        ``jerk_window``: this project's contact-jerk measure, (a(t) - a(t - JERK_WINDOW)) / JERK_WINDOW."""
        ts, xs, ks, us, as_, js = [], [], [], [], [], []
        for j, ph in enumerate(self.phases):
            mode = self._mode(ph)
            last = j == len(self.phases) - 1
            tt = np.arange(np.ceil(ph.t_start / dt - 1e-9) * dt, ph.t_end - 1e-12, dt)
            tt = tt[tt >= ph.t_start - 1e-12]
            if last:
                tt = np.append(tt, ph.t_end)
            if len(tt) == 0:
                continue
            tn, xn = ph.t[0::2], ph.x[0::2]                             # the mesh points
            fn = M.dynamics(self.vehicle, mode, xn.T, ph.u[0::2].T).T
            k = np.clip(np.searchsorted(tn, tt, side='right') - 1, 0, len(tn) - 2)
            h = tn[k + 1] - tn[k]
            s = ((tt - tn[k]) / np.where(h > 0, h, 1.0))[:, None]
            h = h[:, None]
            x = ((2 * s ** 3 - 3 * s ** 2 + 1) * xn[k] + (s ** 3 - 2 * s ** 2 + s) * h * fn[k]
                 + (-2 * s ** 3 + 3 * s ** 2) * xn[k + 1] + (s ** 3 - s ** 2) * h * fn[k + 1])
            ts.append(tt)
            xs.append(x)
            ks.append(np.full(len(tt), j))
            us.append(np.interp(tt, ph.t, ph.u[:, 0]))
            as_.append(M.acceleration(self.vehicle, mode, x.T))
            js.append(M.jerk(self.vehicle, mode, x.T))
        t, a = np.concatenate(ts), np.concatenate(as_)
        jw = jerk(t, a, JERK_WINDOW)
        return {'t': t, 'x': np.vstack(xs), 'phase': np.concatenate(ks), 'a': a, 'jerk': np.concatenate(js),
                'jerk_window': jw, 'u': np.concatenate(us)}

    def trajectory(self) -> dict:
        """Collocation points as columns (:data:`TRAJECTORY_COLUMNS`)."""
        v = self.vehicle
        cols = {c: [] for c in TRAJECTORY_COLUMNS}
        for ph in self.phases:
            mode = self._mode(ph)
            x = ph.x.T
            wm = M.omega_m(v, x)
            rows = {'t': ph.t, 'phase': [ph.name] * len(ph.t), 'omega_m': wm, 'u': ph.u[:, 0],
                    'request_t': ph.t - self.delay_s, 'T_s': M.shaft_torque(v, mode, x) + 0 * ph.t,
                    'a': M.acceleration(v, mode, x), 'jerk': M.jerk(v, mode, x),
                    'v_engine': wm / v.i * v.r_wheel, 'v_wheel': x[M.OMEGA_L] * v.r_wheel}
            for j, name in enumerate(M.STATE_NAMES):
                rows[name] = x[j]
            for c in TRAJECTORY_COLUMNS:
                cols[c].extend(list(rows[c]))
        return {c: (vals if c == 'phase' else [float(z) for z in vals]) for c, vals in cols.items()}

    def csv_text(self) -> str:
        """The trajectory as CSV (header :data:`TRAJECTORY_COLUMNS`)."""
        tr = self.trajectory()
        lines = [','.join(TRAJECTORY_COLUMNS)]
        for r in range(len(tr['t'])):
            lines.append(','.join(tr[c][r] if c == 'phase' else f'{tr[c][r]:.10g}' for c in TRAJECTORY_COLUMNS))
        return '\n'.join(lines) + '\n'

    # -- figures -----------------------------------------------------------
    def _figures(self) -> dict:
        v = self.vehicle
        p1, p2, p3 = self.phase('contact_neg'), self.phase('gap'), self.phase('contact_pos')
        d = self.dense()
        t, a, jw = d['t'], d['a'], d['jerk_window']
        t_enter, t_contact, t_f = p1.t_end, p2.t_end, p3.t_end
        a_f = self.a_final

        def first(mask) -> Optional[float]:
            idx = np.flatnonzero(mask)
            return float(t[idx[0]]) if len(idx) else None
        win = (t >= t_contact) & (t <= t_contact + 0.05) & (d['phase'] == len(self.phases) - 1)
        xc, xf = p2.x[-1], p3.x[-1]
        jc_abs = max(float(np.max(np.abs(M.jerk(v, self._mode(ph), ph.x.T)))) for ph in self.phases)
        return {
            't0': 0.0, 't_enter': float(t_enter), 't_contact': float(t_contact),
            'traverse_time': float(t_contact - t_enter), 'time_to_contact': float(t_contact),
            'impact_speed': float(xc[M.OMEGA_D]),
            'contact_jerk': float(np.max(np.abs(jw[win]))) if np.any(win) else None,
            'contact_jerk_window_s': float(min(0.05, t_f - t_contact)),
            'contact_jerk_continuous': float(M.jerk(v, 'contact_pos', p3.x[0])),
            'max_jerk': float(np.max(np.abs(jw))), 'max_jerk_continuous': jc_abs,
            'rise_time': first(a >= 0.9 * a_f), 'response_time': first(a >= a_f * (1 - 1e-6)),
            'total_time': float(t_f), 'delay_s': float(self.delay_s),
            'phase_durations': {ph.name: float(ph.duration) for ph in self.phases},
            'at_contact': {'theta_d': float(xc[M.THETA_D]), 'theta_b': float(xc[M.THETA_B]),
                           'omega_d': float(xc[M.OMEGA_D]), 'omega_b': float(M.omega_b(v, xc)),
                           'T_m': float(xc[M.T_M])},
            'at_end': {'a': float(M.acceleration(v, 'contact_pos', xf)), 'omega_d': float(xf[M.OMEGA_D]),
                       'T_m': float(xf[M.T_M]), 'u': float(p3.u[-1, 0]),
                       'theta_d': float(xf[M.THETA_D])},
            'start': {'a': float(M.acceleration(v, 'contact_neg', self.phases[0].x[0])),
                      'v': float(self.phases[0].x[0][M.OMEGA_L] * v.r_wheel),
                      'T_m': float(self.phases[0].x[0][M.T_M]), 'theta_d': float(self.phases[0].x[0][M.THETA_D])},
        }

    def summary(self, trajectory: bool = True) -> dict:
        """JSON-ready dict: settings, figures, solver facts and (optionally) the trajectory columns."""
        out = {'vehicle': self.vehicle.name, 'variant': self.variant, 'a_final': self.a_final,
               'settings': dict(self.settings)}
        out.update(self.figures)
        out.update({'ipopt_status': self.status, 'iterations': self.iterations, 'solve_time_s': self.solve_time_s,
                    'wall_time_s': self.wall_time_s,
                    'max_defect': self.max_defect, 'max_integration_error': self.max_integration_error,
                    'meshes': self.meshes,
                    'mesh_intervals': {ph.name: ph.n_intervals for ph in self.phases if ph.name != 'delay'}})
        if trajectory:
            out['trajectory'] = self.trajectory()
        return out
