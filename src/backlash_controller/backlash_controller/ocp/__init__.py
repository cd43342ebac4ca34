"""Open-loop optimal backlash traverse (thesis Paper II): multiphase collocation with casadi and IPOPT.

    python -m backlash_controller.ocp --variant soft|jerk|no_oscillation --out FILE.json [--plot PNG]

Modules: :mod:`.collocation` (generic multiphase Hermite-Simpson transcription,
mesh refinement), :mod:`.multiphase` (problem and solution data, defect and
re-integration checks), :mod:`.model` (the powertrain per backlash mode), :mod:`.guess` (a
simulated bang-bang initial guess), :mod:`.problem` (the traverse OCP of
Paper II), :mod:`.traverse` (:func:`solve_traverse`), :mod:`.result`
(figures, trajectories), :mod:`.plot` (Paper II Fig. 2).
"""
from .problem import JERK_ACCEPTED, VARIANTS, OcpInfeasible, impact_speed_for_jerk
from .result import OcpResult
from .traverse import DEFAULT_MESHES, OcpSolverError, solve_traverse

__all__ = ['solve_traverse', 'OcpResult', 'OcpInfeasible', 'OcpSolverError', 'VARIANTS', 'DEFAULT_MESHES',
           'JERK_ACCEPTED', 'impact_speed_for_jerk']
