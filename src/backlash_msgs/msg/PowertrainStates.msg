# Powertrain state estimates from the switched EKF (Paper IV), batched: every
# estimate (1 kHz) computed since the previous message, oldest first;
# normally the 10 samples of one 10 ms pulse batch.
# Topic: estimation/powertrain/state (SPEC section 4's row of that name, one
# estimate per message there).

uint8 MODE_CONTACT = 0
uint8 MODE_BACKLASH = 1

# header.stamp: instant of the last sample (s, ns).
std_msgs/Header header

# Message counter (-): +1 per message, wraps at 2^32.
uint32 seq

# Sample instants (ns), increasing.
int64[] stamps_ns

# State per sample, sample-major (7 values per sample):
# x = [theta_m (rad), omega_m (rad/s), theta_l (rad), omega_l (rad/s),
#      T_l (Nm), T_m (Nm), theta_b (rad)]
float64[] x

# Total shaft displacement theta_m/i - theta_l (rad), per sample.
float64[] theta_d

# Half backlash gap used by the estimator (rad), per sample.
float64[] alpha

# Estimator mode per sample, MODE_CONTACT or MODE_BACKLASH.
uint8[] mode

# Row-major 7x7 covariance of x at the LAST sample.
float64[49] covariance
