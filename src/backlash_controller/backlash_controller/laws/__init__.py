"""The control laws of thesis chapter 3 / Paper I (and the LQ of Paper III §4).

Each law by its CLI name: ``industrial``, ``pid``, ``pid_comp``,
``switching``, ``switching_mod``, ``lq``, and the MPC laws of Paper III
``mpc_b``, ``mpc_c`` (:mod:`.mpc`); see :data:`CONTROLLERS`.
"""
from .industrial import Industrial, IndustrialParams
from .lq import LQ, LQParams
from .mpc import MPCB, MPCC, MPCParams
from .pid import PID, PIDComp, PIDCompParams, PIDParams
from .switching import Switching, SwitchingMod, SwitchingModParams, SwitchingParams

#: name -> (law class, parameter class)
CONTROLLERS = {
    'industrial': (Industrial, IndustrialParams),
    'pid': (PID, PIDParams),
    'pid_comp': (PIDComp, PIDCompParams),
    'switching': (Switching, SwitchingParams),
    'switching_mod': (SwitchingMod, SwitchingModParams),
    'lq': (LQ, LQParams),
    'mpc_b': (MPCB, MPCParams),
    'mpc_c': (MPCC, MPCParams),
}

__all__ = ['CONTROLLERS', 'Industrial', 'IndustrialParams', 'PID', 'PIDParams', 'PIDComp',
           'PIDCompParams', 'Switching', 'SwitchingParams', 'SwitchingMod', 'SwitchingModParams',
           'LQ', 'LQParams', 'MPCB', 'MPCC', 'MPCParams', 'make_controller']


def make_controller(name: str, vehicle, params=None, dt: float = 0.01):
    """The law ``name`` with ``params`` (a mapping or its parameter class; None: defaults)."""
    if name not in CONTROLLERS:
        raise ValueError(f'unknown controller {name!r} (known: {", ".join(CONTROLLERS)})')
    cls, pcls = CONTROLLERS[name]
    if params is None or isinstance(params, dict):
        params = pcls.from_mapping(params or {}, f'controller {name}')
    return cls(vehicle, params, dt)
