"""The driver's feed-forward torque: engine torque for a chassis acceleration.

Used by the arbiter (the driver's demand from the pedal map) and by the
simulator's open-loop driver.
"""
from __future__ import annotations

from .road import RoadLoad
from .vehicle import Vehicle

__all__ = ['feedforward_torque']


def feedforward_torque(vehicle: Vehicle, road: RoadLoad, a: float, v: float) -> float:
    """Engine torque (Nm) that gives chassis acceleration ``a`` at speed ``v``.

    Rigid-body balance of eqs. 2.5-2.7 in contact:
    T_m = J_m i a/r + b_m i w_l + (J_l a/r + b_l w_l + T_l(w_l)) / i.
    """
    w_l = v / vehicle.r_wheel
    dw = a / vehicle.r_wheel
    t_s = vehicle.J_l * dw + vehicle.b_l * w_l + road.torque(w_l)
    return vehicle.J_m * vehicle.i * dw + vehicle.b_m * vehicle.i * w_l + t_s / vehicle.i
