"""``solve_traverse``: the optimal open-loop backlash traverse of Paper II, as a Python call.

    from backlash_common.vehicle import default_vehicle
    from backlash_controller.ocp import solve_traverse
    res = solve_traverse(default_vehicle(), 'soft')      # OcpResult
    res.figures['time_to_contact'], res.summary()

Engine delay (``with_delay``): Paper II leaves L_e out of the optimisation
("it only represents a shift in the time scale for open-loop optimization",
§6) and says it "should be added to these results for a fair comparison".
Here, with ``with_delay``, the request steps at t0 = 0 but the engine lag
sees it only from L_e: during [0, L_e] the plant goes on in its steady
retardation (u = the old request T_m(0); propagated, a leading 'delay'
phase), and the OCP is solved from the state at L_e. Every time of the
result then includes L_e; the request is the engine-lag input shifted L_e
earlier. (With b_m = b_l = 0 only the speeds change during the delay, so the
optimal traverse is exactly the undelayed one shifted by L_e.)

Nothing is cached: each call transcribes and solves (about 1-2 s per mesh).
"""
from __future__ import annotations

import time
from typing import Callable, Optional, Sequence

import numpy as np

from backlash_common.vehicle import Vehicle

from . import model as M
from .collocation import PhaseSolution, SolverError, solve_refined
from .guess import GuessError
from .problem import (A_START, JERK_ACCEPTED, V_START, VARIANTS, OcpInfeasible, build_problem, check_request,
                      initial_state)
from .result import OcpResult

__all__ = ['solve_traverse', 'OcpSolverError', 'OcpInfeasible', 'DEFAULT_MESHES', 'DEFECT_TOL']

#: intervals per phase (negative contact, gap, positive contact): coarse mesh, then the fine one
DEFAULT_MESHES = ((10, 10, 10), (30, 40, 40))
#: largest accepted scaled Hermite-Simpson defect (-)
DEFECT_TOL = 1e-6


class OcpSolverError(SolverError):
    """IPOPT found no solution (``status`` holds its return status); a RuntimeError."""


def solve_traverse(vehicle: Vehicle, variant: str = 'soft', a_final: float = 1.5, with_delay: bool = False,
                   jerk_level: float = JERK_ACCEPTED, impact_speed: Optional[float] = None,
                   a_start: float = A_START, v_start: float = V_START,
                   meshes: Sequence[Sequence[int]] = DEFAULT_MESHES, defect_tol: float = DEFECT_TOL,
                   progress: Optional[Callable[[str], None]] = None, ipopt: Optional[dict] = None) -> OcpResult:
    """Minimum-time traverse from steady retardation to a_final (Paper II eqs. 23-30).

    Parameters
    ----------
    vehicle : Vehicle
        Model parameters and torque limits (T_m_min, T_m_max, u_min).
    variant : {'soft', 'jerk', 'no_oscillation'}
        Contact at zero relative speed (Paper II Fig. 2); with the Paper I jerk
        level at contact (Fig. 3); soft and ending in steady acceleration (Fig. 4).
    a_final : float
        Final chassis acceleration (m/s^2).
    with_delay : bool
        Add the engine delay L_e as a time shift (see the module notes).
    jerk_level : float
        Variant jerk: bound on da/dt just after contact (m/s^3).
    impact_speed : float, optional
        Variant jerk: bound on the impact speed (rad/s) instead of the jerk.
    a_start, v_start : float
        Steady retardation (m/s^2) and vehicle speed (m/s) at t0 (SPEC section 6).
    meshes : sequence of (int, int, int)
        Intervals per phase of each solve, coarse first.
    defect_tol : float
        Largest accepted collocation defect (scaled, -).
    progress : callable, optional
        ``progress(line)`` for each mesh (start, result).
    ipopt : dict, optional
        IPOPT options over the defaults of :func:`.collocation.solve` (e.g. ``{'max_iter': 500}``).

    Returns
    -------
    OcpResult

    Raises
    ------
    OcpInfeasible
        a_final beyond the steady-state torque bound, an impossible start, or
        a phase the bang-bang guess cannot perform (checked before solving).
    ValueError
        Unknown variant, bad a_final / mesh.
    OcpSolverError
        IPOPT failed (its status in the message and in ``.status``).
    """
    wall = time.monotonic()
    if variant not in VARIANTS:
        raise ValueError(f'variant must be one of {", ".join(VARIANTS)}, got {variant!r}')
    for mesh in meshes:
        if len(mesh) != 3 or any(int(n) != n or n < 2 for n in mesh):
            raise ValueError(f'a mesh is 3 interval counts >= 2 (one per phase), got {mesh!r}')
    if not meshes:
        raise ValueError('meshes: at least one mesh')
    if not vehicle.alpha > 0:
        raise ValueError(f'vehicle {vehicle.name or ""}: alpha = {vehicle.alpha:g} rad, no backlash gap to traverse')
    tm_final = check_request(vehicle, a_final, v_start)
    x0 = initial_state(vehicle, a_start, v_start)
    delay = float(vehicle.L_e) if with_delay else 0.0
    pre = []
    if delay > 0:
        xm = M.propagate(vehicle, 'contact_neg', x0, float(x0[M.T_M]), delay / 2)
        x_d = M.propagate(vehicle, 'contact_neg', xm, float(x0[M.T_M]), delay / 2)
        pre = [PhaseSolution('delay', np.array([0.0, delay / 2, delay]), np.vstack([x0, xm, x_d]),
                             np.full((3, 1), x0[M.T_M]), delay, 1)]
        x0 = x_d
    try:
        problem = build_problem(vehicle, x0, variant, a_final, jerk_level=jerk_level, impact_speed=impact_speed)
    except GuessError as exc:
        raise OcpInfeasible(f'{variant} traverse to a_final = {a_final:g} m/s^2: {exc}') from None
    problem.ipopt.update(ipopt or {})
    try:
        sol = solve_refined(problem, meshes, defect_tol, progress)
    except SolverError as exc:
        raise OcpSolverError(f'{variant} traverse to a_final = {a_final:g} m/s^2: {exc}', exc.status) from None
    phases = pre + [PhaseSolution(p.name, p.t + delay, p.x, p.u, p.duration, p.n_intervals) for p in sol.phases]
    settings = {'with_delay': bool(with_delay), 'a_start': a_start, 'v_start': v_start,
                'jerk_level': jerk_level if variant == 'jerk' and impact_speed is None else None,
                'impact_speed_bound': impact_speed if variant == 'jerk' else None,
                'T_m_min': vehicle.T_m_min, 'T_m_max': vehicle.T_m_max, 'u_min': vehicle.u_min,
                'steady_T_m_at_a_final': tm_final, 'defect_tol': defect_tol,
                'meshes': [list(map(int, m)) for m in meshes], 'smoothing': problem.smoothing}
    res = OcpResult(vehicle, variant, float(a_final), delay, phases, sol.status, sol.iterations, sol.solve_time_s,
                    sol.max_defect, sol.max_integration_error, sol.meshes, settings)
    res.wall_time_s = time.monotonic() - wall
    return res
