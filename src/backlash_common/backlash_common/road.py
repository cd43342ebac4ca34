"""Road load: rolling resistance, aerodynamic drag, grade, random walk.

The load torque on the wheel inertia is T_l = r_wheel * F_l (thesis
section 2.3.1). F_l lumps rolling resistance, aerodynamic drag and climbing
resistance. The estimators model T_l as a random walk (Paper IV eq. 7,
dT_l/dt = v_Tl); the same form can be added here as a disturbance.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numpy as np

__all__ = ['RoadLoad', 'RoadParams', 'road_params_from_mapping', 'GRAVITY']

GRAVITY = 9.81  # m/s^2


@dataclasses.dataclass(frozen=True)
class RoadParams:
    """Parameters of the road load.

    Attributes
    ----------
    mass : float
        Vehicle mass (kg); ``0`` means J_l / r_wheel^2 (the mass that the
        vehicle file's load inertia represents).
    c_rr : float
        Rolling resistance coefficient (-).
    cd_a : float
        Drag coefficient times frontal area (m^2).
    rho : float
        Air density (kg/m^3).
    grade : float
        Road grade (rad, positive uphill).
    v_smooth : float
        Speed below which rolling resistance fades to zero as tanh(v/v_smooth)
        (m/s), so that the vehicle can stand still without chatter.
    random_walk_intensity : float
        Intensity q of the random-walk torque, dT/dt = w, E[w w] = q delta
        (Nm^2/s); 0 disables it.
    """

    mass: float = 0.0
    c_rr: float = 0.010
    cd_a: float = 0.65
    rho: float = 1.2
    grade: float = 0.0
    v_smooth: float = 0.1
    random_walk_intensity: float = 0.0


def road_params_from_mapping(data: Mapping[str, Any] | None, source: str = 'road') -> RoadParams:
    """Validate a mapping of road-load parameters.

    Raises
    ------
    ValueError
        Naming the key, on unknown keys and non-finite or negative values.
    """
    data = dict(data or {})
    fields = {f.name for f in dataclasses.fields(RoadParams)}
    for key in data:
        if key not in fields:
            raise ValueError(f'{source}: unknown key {key!r} (allowed: {", ".join(sorted(fields))})')
    values = {}
    for key, raw in data.items():
        if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
            raise ValueError(f'{source}: key {key!r}: expected a finite number, got {raw!r}')
        if key != 'grade' and raw < 0:
            raise ValueError(f'{source}: key {key!r}: must be >= 0, got {raw!r}')
        values[key] = float(raw)
    if values.get('v_smooth', 1.0) == 0:
        raise ValueError(f'{source}: key \'v_smooth\': must be > 0')
    return RoadParams(**values)


class RoadLoad:
    """Load torque on the wheel inertia as a function of wheel speed.

    Parameters
    ----------
    params : RoadParams
        Road parameters.
    r_wheel : float
        Wheel radius (m).
    J_l : float
        Load inertia (kg m^2), for the default mass.
    seed : int
        Seed of the random-walk component.
    """

    def __init__(self, params: RoadParams, r_wheel: float, J_l: float, seed: int = 0):
        self.params = params
        self.r = r_wheel
        self.mass = params.mass if params.mass > 0 else J_l / r_wheel ** 2
        self._rng = np.random.default_rng(seed)
        self.random_torque = 0.0
        p = params
        self._k_roll = self.r * self.mass * GRAVITY * p.c_rr * math.cos(p.grade)
        self._k_grade = self.r * self.mass * GRAVITY * math.sin(p.grade)
        self._k_aero = self.r * 0.5 * p.rho * p.cd_a * self.r ** 2  # times omega|omega|

    def torque(self, omega_l: float) -> float:
        """Load torque T_l (Nm) at wheel speed ``omega_l`` (rad/s)."""
        v = omega_l * self.r
        return (self._k_roll * math.tanh(v / self.params.v_smooth) + self._k_grade
                + self._k_aero * omega_l * abs(omega_l) + self.random_torque)

    def advance(self, dt: float) -> None:
        """Advance the random-walk component by ``dt`` seconds."""
        q = self.params.random_walk_intensity
        if q > 0.0:
            self.random_torque += math.sqrt(q * dt) * float(self._rng.standard_normal())
