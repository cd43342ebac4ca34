# Status of the driver-pedal arbiter and the active backlash controller.
# Topic: control/status.

std_msgs/Header header

# Active controller name (industrial, pid, pid_comp, switching, switching_mod, lq, ...).
string controller
# Controller mode (for example contact, backlash, wait, follow).
string mode
# Requested chassis acceleration after the pedal map (m/s^2).
float64 a_ref
# Torque request sent (Nm) and the unlimited value before the limits (Nm).
float64 torque_request
float64 torque_unlimited
# True while the arbiter has fallen back to the industrial strategy.
bool fallback
# Last arbitration decision in words (tip-in detected, estimates stale, ...).
string decision
