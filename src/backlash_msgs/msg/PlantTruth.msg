# True state of the simulated plant, for evaluation only, batched: one message
# per plant control period holding every truth sample of that period
# (default 1 kHz sampling). Topic: sim/truth.

# header.stamp: node-clock time of the last sample (s, ns).
std_msgs/Header header

# Message counter (-): +1 per message, wraps at 2^32.
uint32 seq

# Node-clock time (ns) of simulated time 0: 0 when the plant's stamps are
# simulated time (lockstep), the wall-clock start when it stamps in real time
# (stamp = epoch_ns + t).
int64 epoch_ns

# Sample times (s, simulated time since the start; the stamp of a sample is
# epoch_ns + t).
float64[] t
# Engine angle (rad) and speed (rad/s).
float64[] theta_m
float64[] omega_m
# Load (wheel) angle (rad) and speed (rad/s).
float64[] theta_l
float64[] omega_l
# Delivered engine torque (Nm), road load torque (Nm), shaft torque (Nm).
float64[] t_m
float64[] t_l
float64[] t_s
# Position in the backlash gap (rad) and total shaft displacement (rad).
float64[] theta_b
float64[] theta_d
# Chassis acceleration r_wheel * d(omega_l)/dt (m/s^2).
float64[] accel
# Requested torque applied at the engine after the delay (Nm).
float64[] u_delayed

# Half backlash gap of the plant (rad).
float64 alpha
