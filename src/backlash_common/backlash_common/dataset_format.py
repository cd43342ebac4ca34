"""Column names of the raw pulse data set (SPEC section 3).

Shared by the simulator (which writes data sets) and the estimator's
replay (which reads them).
"""
from __future__ import annotations

__all__ = ['TRUTH_COLUMNS', 'ECS_COLUMNS', 'PULSE_COLUMN']

#: truth.csv (simulations only)
TRUTH_COLUMNS = ('t', 'theta_m', 'omega_m', 'theta_l', 'omega_l', 'T_m', 'theta_b',
                 'theta_d', 'alpha')
#: ecs.csv (engine_speed optional)
ECS_COLUMNS = ('t', 'torque_request', 'engine_torque', 'engine_speed')
#: engine_pulses.csv, wheel_pulses.csv
PULSE_COLUMN = 't'
