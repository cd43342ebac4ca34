"""Distance to the limit: each controller's tip-in against the optimal open-loop traverse (Paper II).

The control benchmark's columns ``time_to_contact / limit`` and
``rise_time / limit``: a controller's figure divided by the optimal
traverse's (:func:`backlash_controller.ocp.solve_traverse`) from the same
start (steady retardation -0.5 m/s^2 at 5 m/s, SPEC section 6) to the same
acceleration (a_ref), on the plant's true alpha, with the engine delay, at
the controller's impact speed: the optimum may hit the contact no faster than
the impact speed whose 10 ms contact jerk is the controller's
(:func:`~backlash_controller.ocp.problem.impact_speed_for_jerk`, which
leaves the engine torque at the contact out: the optimum keeps it high, so
below about 20 m/s^3 its contact jerk is higher than the law's -- measured,
reference car: a law's 5.6 / 20 / 35 m/s^3 give optima of 16.7 / 21.2 /
36.7 m/s^3, and a gentle law's ratio is to a harder optimum), or than
the controller's own impact speed where that is higher (a law that cuts
its torque at the contact hits faster than its jerk says); rounded to
:data:`IMPACT_STEP` so that runs of similar jerk share a solve; 0: the
``soft`` traverse, no impact. A ratio of 1 is the limit; a feedback law is
above it (it reacts to what it measures, and the optimum knows the whole
future). Runs on estimated states start from the end of their warm-up
drive (near, not at, the optimum's steady start): a ratio there can come
out a little below 1.

Differences to the closed loop, kept: the optimum's plant has no road load
and the vehicle file's b_l (0 on the reference car: the retardation is all
engine braking), the closed loop's plant has its road load; its contact
jerk is cut at its final time (it ends at a_ref).
"""
from __future__ import annotations

import math
import time
from typing import Callable, Optional

from backlash_common.vehicle import Vehicle

__all__ = ['LimitTable', 'add_limit_columns', 'plot_traverses', 'trace', 'IMPACT_STEP', 'TRACE_WINDOW']

#: impact speeds of the optimum are rounded to this (rad/s)
IMPACT_STEP = 0.02
#: the traces plotted: from t0 - 0.05 s to t0 + this (s)
TRACE_WINDOW = 0.6


class LimitTable:
    """Optimal traverses by (alpha scale, impact-speed bound), solved once each.

    Parameters
    ----------
    vehicle : Vehicle
        The vehicle file's car (the true plant is it with alpha x scale).
    a_final : float
        The tip-in's requested acceleration (m/s^2).
    progress : callable, optional
        Called with a line per solve.
    """

    def __init__(self, vehicle: Vehicle, a_final: float = 1.5, progress: Optional[Callable[[str], None]] = None):
        self.vehicle = vehicle
        self.a_final = float(a_final)
        self.progress = progress
        self.solved: dict = {}
        self.results: dict = {}
        self.solve_time = 0.0

    def impact_bound(self, alpha_scale: float, contact_jerk: float, impact_speed: Optional[float] = None) -> float:
        """Impact-speed bound (rad/s, a multiple of IMPACT_STEP) of the optimum: that of the controller's
        contact jerk (m/s^3), or the controller's ``impact_speed`` (rad/s) where higher."""
        from .ocp.problem import impact_speed_for_jerk
        w = impact_speed_for_jerk(self._vehicle(alpha_scale), contact_jerk)
        if impact_speed is not None and math.isfinite(impact_speed):
            w = max(w, impact_speed)
        return round(round(w / IMPACT_STEP) * IMPACT_STEP, 6)

    def _vehicle(self, alpha_scale: float) -> Vehicle:
        return self.vehicle.replace(alpha=self.vehicle.alpha * alpha_scale)

    def limit(self, alpha_scale: float, contact_jerk: Optional[float],
              impact_speed: Optional[float] = None) -> Optional[dict]:
        """The optimum's figures at the controller's contact jerk (and impact speed); None without a
        contact jerk.

        A solver failure is kept as ``{'status': ..., 'error': ...}`` (no figures), not raised: one
        failed optimum must not cost the benchmark its other rows.
        """
        if contact_jerk is None or not math.isfinite(contact_jerk):
            return None
        w = self.impact_bound(alpha_scale, contact_jerk, impact_speed)
        key = (float(alpha_scale), w)
        if key not in self.solved:
            self.solved[key] = self._solve(alpha_scale, w)
        return self.solved[key]

    def _solve(self, alpha_scale: float, w: float) -> dict:
        from .ocp import OcpInfeasible, OcpSolverError, solve_traverse
        t = time.monotonic()
        variant = 'soft' if w <= 0 else 'jerk'
        try:
            res = solve_traverse(self._vehicle(alpha_scale), variant, self.a_final, with_delay=True,
                                 impact_speed=w if w > 0 else None)
        except (OcpSolverError, OcpInfeasible) as exc:
            out = {'status': getattr(exc, 'status', 'infeasible'), 'error': str(exc)}
        else:
            f = res.figures
            out = {'status': res.status, 'variant': variant, 'impact_speed_bound': w,
                   'time_to_contact': f['time_to_contact'], 'rise_time': f['rise_time'],
                   'traverse_time': f['traverse_time'], 'contact_jerk': f['contact_jerk'],
                   'total_time': f['total_time'], 'solve_time_s': res.solve_time_s}
            self.results[(float(alpha_scale), w)] = res
        dt = time.monotonic() - t
        self.solve_time += dt
        if self.progress:
            self.progress(f'limit: alpha x{alpha_scale:g}, impact <= {w:.2f} rad/s: {out["status"]}, {dt:.1f} s')
        return out


def _ratio(a: Optional[float], b: Optional[float]) -> Optional[float]:
    return a / b if a is not None and b and b > 0 else None


def add_limit_columns(rows: list[dict], table: LimitTable) -> None:
    """Add ``limit`` (the optimum's figures) and the two ratio columns to every benchmark row."""
    for r in rows:
        lim = table.limit(r['alpha_scale'], r.get('contact_jerk'), r.get('impact_speed'))
        r['limit'] = lim
        ok = lim is not None and 'time_to_contact' in lim
        r['time_to_contact_over_limit'] = _ratio(r.get('time_to_contact'), lim['time_to_contact']) if ok else None
        r['rise_time_over_limit'] = _ratio(r.get('rise_time'), lim['rise_time']) if ok else None


def trace(res, t0: float) -> dict:
    """The part of a closed-loop run's truth (1 kHz) the traverse plot shows, time from t0 (s)."""
    tr = res.truth
    sel = (tr['t'] >= t0 - 0.05) & (tr['t'] <= t0 + TRACE_WINDOW)
    return {'t': tr['t'][sel] - t0, 'accel': tr['accel'][sel], 'theta_b': tr['theta_b'][sel]}


def plot_traverses(traces: dict, table: LimitTable, path, rows: list[dict]) -> None:
    """Each controller's tip-in (true states, nominal alpha, no noise) over its optimum.

    ``traces``: controller name -> :func:`trace`; ``rows``: the benchmark rows (for each
    controller's optimum at its contact jerk).
    """
    from .ocp.model import THETA_B
    from .plots import _mpl, _save
    plt = _mpl()
    names = list(traces)
    cols = min(len(names), 4)
    groups = -(-len(names) // cols)
    fig, axes = plt.subplots(2 * groups, cols, figsize=(3.2 * cols, 3.3 * groups + 0.6), sharex=True, sharey='row',
                             squeeze=False)
    for ax in axes.flat:
        ax.set_visible(False)
    alpha = table.vehicle.alpha
    for n, name in enumerate(names):
        g, j = divmod(n, cols)
        tr = traces[name]
        row = next(r for r in rows if r['controller'] == name and r['states'] == 'true'
                   and r['alpha_scale'] == 1.0 and r['noise'] == 0.0)
        lim = row.get('limit') or {}
        res = table.results.get((1.0, lim.get('impact_speed_bound')))
        ax_a, ax_b = axes[2 * g, j], axes[2 * g + 1, j]
        ax_a.set_visible(True)
        ax_b.set_visible(True)
        ax_a.plot(tr['t'], tr['accel'], color='C0', lw=1.2, label=name)
        ax_b.plot(tr['t'], tr['theta_b'] / alpha, color='C0', lw=1.2)
        if res is not None:
            d = res.dense()
            ax_a.plot(d['t'], d['a'], color='k', ls='--', lw=1.0, label='optimum')
            ax_b.plot(d['t'], d['x'][:, THETA_B] / alpha, color='k', ls='--', lw=1.0)
        tl = row.get('time_to_contact_over_limit')
        rl = row.get('rise_time_over_limit')
        ax_a.set_title(f'{name}\ncontact x{tl:.2f}, rise x{rl:.2f}' if tl and rl else name, fontsize=9)
        ax_a.axhline(table.a_final, color='0.6', lw=0.6, ls=':')
        for ax in (ax_a, ax_b):
            ax.grid(alpha=0.3)
        ax_b.tick_params(labelbottom=True)
        ax_b.set_xlabel('time from the request [s]', fontsize=8)
        if j == 0:
            ax_a.set_ylabel('chassis acc. [m/s$^2$]')
            ax_b.set_ylabel(r'$\theta_b / \alpha$')
        ax_a.legend(fontsize=7, loc='upper left')
    fig.suptitle('Tip-ins (true states, nominal alpha) over the optimal traverse at the same contact jerk\n'
                 '(dashed: Paper II, engine delay included)', fontsize=9)
    fig.tight_layout()
    _save(fig, path, 100)
