# Output of an event-based pulse prefilter for one rotating shaft.
# Topics: estimation/engine/angle, estimation/wheel/angle.

# header.stamp: time of the estimate (s, ns); header.frame_id: "engine"/"wheel".
std_msgs/Header header

# Angle (rad, cumulative, not wrapped), angular speed (rad/s) and angular
# acceleration (rad/s^2) of the shaft carrying the tooth wheel.
float64 theta
float64 omega
float64 accel

# Row-major 3x3 covariance of [theta, omega, accel] (rad^2, rad^2/s, ...).
float64[9] covariance

# Edges used in total (-) and seconds since the last edge (s).
uint64 edges_used
float64 time_since_edge

# True when no edge has arrived for longer than the stale limit: the estimate
# is a prediction only.
bool stale
