"""Driver-pedal arbiter and backlash controllers.

Industrial fixed wait, PID, PID with torque compensator, active switching,
LQ, MPC, and open-loop optimal control (Lagerberg 2004, Papers I-III).
"""
