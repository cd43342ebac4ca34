# Output of an event-based pulse prefilter for one rotating shaft, batched:
# the estimate at every output instant (default a 1 kHz grid on the node
# clock) up to the stamp of the pulse batch just processed, oldest first.
# Topics: estimation/engine/angle, estimation/wheel/angle (SPEC section 4's
# rows of the same names, one sample per message there; batched here so
# that the estimators take 100 messages a second instead of 1000).

# header.stamp: instant of the last sample (s, ns); header.frame_id:
# "engine"/"wheel".
std_msgs/Header header

# Message counter (-): +1 per message, wraps at 2^32; a gap is a lost message.
uint32 seq

# Sample instants (ns, the time base of the pulse stamps), increasing.
int64[] stamps_ns

# Angle (rad, cumulative, not wrapped), angular speed (rad/s) and angular
# acceleration (rad/s^2) of the shaft carrying the tooth wheel, per sample.
float64[] theta
float64[] omega
float64[] accel

# Per sample: no edge has arrived for longer than the stale limit, so the
# sample is a prediction only (consumers do not use it as a measurement).
bool[] stale

# Row-major 3x3 covariance of [theta, omega, accel] of the LAST sample
# (rad^2, rad^2/s, ...).
float64[9] covariance

# Edges used in total (-) and seconds since the last edge at the last
# sample (s).
uint64 edges_used
float64 time_since_edge
