# Backlash size estimate (Paper V).
# Topic: estimation/backlash/size.

uint8 MODE_WAIT_POS = 0
uint8 MODE_WAIT_NEG = 1
uint8 MODE_EST_POS = 2
uint8 MODE_EST_NEG = 3

std_msgs/Header header

# Message counter (-): +1 per message, wraps at 2^32.
uint32 seq

# Half the backlash gap, raw estimate (theta_o+ - theta_o-)/2 (rad, load side).
float64 alpha_hat
# alpha_hat through the low-pass 1/(T s + 1) used by the state estimator (rad).
float64 alpha_hat_filtered
# Wheel-sensor offsets in positive and negative contact (rad).
float64 theta_o_pos
float64 theta_o_neg

# Estimator mode, one of the MODE_* constants (wait+, wait-, est+, est-).
uint8 mode

# Backlash traverses detected since start (-).
uint32 traverses
