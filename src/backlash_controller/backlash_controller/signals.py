"""What a controller sees: one :class:`ControlInput` per control period.

The controllers of Paper I assume the positions, speeds and accelerations of
engine and wheels, and the engine torque, measured. Here they come either
from the plant's truth (as in Paper I) or from the estimators (thesis Fig.
5.1: prefilters, size and state estimators, from the pulse sensors and the
ECS only). Both paths fill the same record, so every control law runs
unchanged on either.

Units: rad, rad/s, m/s^2, Nm, s. ``accel`` is the chassis acceleration
``r_wheel * d omega_l / dt``; ``theta_d = theta_m / i - theta_l`` the total
shaft displacement (twist plus position in the gap).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional, Sequence

from backlash_common.vehicle import Vehicle

__all__ = ['ControlInput', 'from_truth', 'from_estimate']


@dataclasses.dataclass(frozen=True)
class ControlInput:
    """Signals available to a control law at one instant.

    Attributes
    ----------
    t : float
        Time (s).
    theta_m, omega_m : float
        Engine angle (rad) and speed (rad/s).
    theta_l, omega_l : float
        Wheel angle (rad) and speed (rad/s), in the frame where contact is at
        theta_d = +-alpha.
    accel : float
        Chassis acceleration (m/s^2).
    t_m : float
        Delivered engine torque (Nm).
    t_l : float
        Road load torque at the wheels (Nm); NaN if unknown.
    theta_d : float
        theta_m / i - theta_l (rad).
    alpha : float
        Half gap in use (rad): true, or the size estimator's.
    source : str
        'truth' or 'estimate'.
    traverses : int
        Traverses the size estimator has seen (-1: not estimated, alpha known).
    valid : bool
        False if a value is missing or not finite (the arbiter falls back).
    """

    t: float
    theta_m: float
    omega_m: float
    theta_l: float
    omega_l: float
    accel: float
    t_m: float
    t_l: float
    theta_d: float
    alpha: float
    source: str = 'truth'
    traverses: int = -1
    valid: bool = True

    def omega_d(self, i: float) -> float:
        """Relative speed omega_m / i - omega_l (rad/s)."""
        return self.omega_m / i - self.omega_l


_CORE = ('theta_m', 'omega_m', 'theta_l', 'omega_l', 'accel', 't_m', 'theta_d', 'alpha')


def _checked(inp: ControlInput) -> ControlInput:
    ok = all(math.isfinite(getattr(inp, k)) for k in _CORE) and inp.alpha >= 0
    return inp if ok else dataclasses.replace(inp, valid=False)


def from_truth(sample, vehicle: Vehicle) -> ControlInput:
    """A :class:`ControlInput` from a plant truth sample (``TruthSample`` or mapping)."""
    g = sample._asdict() if hasattr(sample, '_asdict') else dict(sample)
    return _checked(ControlInput(
        t=float(g['t']), theta_m=float(g['theta_m']), omega_m=float(g['omega_m']),
        theta_l=float(g['theta_l']), omega_l=float(g['omega_l']), accel=float(g['accel']),
        t_m=float(g['t_m']), t_l=float(g['t_l']), theta_d=float(g['theta_d']),
        alpha=float(g.get('alpha', vehicle.alpha)), source='truth'))


def from_estimate(t: float, x: Sequence[float], in_contact: bool, alpha: float,
                  vehicle: Vehicle, t_m: Optional[float] = None, traverses: int = -1) -> ControlInput:
    """A :class:`ControlInput` from the state estimator (Paper IV).

    Parameters
    ----------
    t : float
        Time of the estimate (s).
    x : sequence of 7 float
        [theta_m omega_m theta_l omega_l T_l T_m theta_b] (eq. 26), wheel
        angle in the contact frame.
    in_contact : bool
        The estimator's mode.
    alpha : float
        Half gap in use (rad), the size estimator's filtered alpha_hat.
    vehicle : Vehicle
        The estimators' model.
    t_m : float, optional
        Engine torque (Nm), e.g. the ECS's; default the estimate x[5].
    traverses : int
        Traverses the size estimator has counted (-1: unknown).

    Notes
    -----
    The acceleration follows from the estimated state through the model
    (eq. 2 and eq. 4): ``accel = r (T_s - T_l - b_l omega_l) / J_l`` with
    ``T_s = k (theta_d - theta_b) + c omega_d`` in contact and 0 in the gap
    (the physical backlash model transmits no torque there).
    """
    v = vehicle
    th_m, om_m, th_l, om_l, t_l, t_m_hat, th_b = (float(e) for e in x)
    th_d = th_m / v.i - th_l
    om_d = om_m / v.i - om_l
    t_s = v.k * (th_d - th_b) + v.c * om_d if in_contact else 0.0
    accel = v.r_wheel * (t_s - t_l - v.b_l * om_l) / v.J_l
    return _checked(ControlInput(
        t=float(t), theta_m=th_m, omega_m=om_m, theta_l=th_l, omega_l=om_l, accel=accel,
        t_m=t_m_hat if t_m is None else float(t_m), t_l=t_l, theta_d=th_d, alpha=float(alpha),
        source='estimate', traverses=int(traverses)))
