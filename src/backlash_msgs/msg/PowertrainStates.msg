# Powertrain state estimate from the switched EKF (Paper IV).
# Topic: estimation/powertrain/state.

uint8 MODE_CONTACT = 0
uint8 MODE_BACKLASH = 1

std_msgs/Header header

# x = [theta_m (rad), omega_m (rad/s), theta_l (rad), omega_l (rad/s),
#      T_l (Nm), T_m (Nm), theta_b (rad)]
float64[7] x

# Total shaft displacement theta_m/i - theta_l (rad).
float64 theta_d

# Half backlash gap used by the estimator (rad).
float64 alpha

# Estimator mode, MODE_CONTACT or MODE_BACKLASH.
uint8 mode

# Row-major 7x7 covariance of x.
float64[49] covariance
