# Driver demand from the accelerator pedal.
# Topic: driver/pedal.

std_msgs/Header header

# Message counter (-): +1 per message, wraps at 2^32 (0 if the source has none).
uint32 seq

# Accelerator pedal position (-), 0 released .. 1 fully pressed.
float64 pedal

# Requested chassis acceleration (m/s^2) when the source gives one directly
# (scenario, test driver); NaN when only the pedal is known and the arbiter's
# pedal map is to be used.
float64 acceleration_request
