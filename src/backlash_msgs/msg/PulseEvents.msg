# Tooth-edge events of one tooth-wheel speed sensor (engine 60-2 or ABS wheel),
# batched: every edge detected since the previous message.
# Topics: powertrain/engine/pulses, powertrain/wheel/pulses.

# header.stamp: node-clock time at the end of the batch window (s, ns).
# header.frame_id: sensor name, "engine" or "wheel".
std_msgs/Header header

# Message counter (-): +1 per message (empty batches included), wraps at 2^32;
# a gap is a lost message (its edges show in edge_count).
uint32 seq

# Cumulative number of edges detected since the sensor started, including the
# edges of this message (-). Wraps at 2^32 like a hardware counter; consumers
# handle the wrap. The missing teeth of a 60-2 wheel produce no edges and are
# not counted.
uint32 edge_count

# Time stamps of the edges of this message, oldest first, on the same time base
# as header.stamp, in integer nanoseconds (ns) so that a 2 us timer is exact.
int64[] edge_stamps_ns

# Tooth index of each edge of edge_stamps_ns (-), when the sender counts teeth
# rather than stamping every edge: the CAN bridge (ENGINE_PULSES / WHEEL_PULSES
# give the edge count every 1 ms and the time of its latest edge only, so one
# edge per frame is stamped; the edges in between are counted, not stamped).
# Cumulative from the sender's start, the missing teeth of a 60-2 wheel counted
# (the angle is 2 pi edge_teeth / teeth, eq. 8); a jump of more than a
# revolution marks a restart of the sender's decoder (angle turned unknown).
# Empty: every edge is stamped and the receiver decodes the teeth from the timing.
int64[] edge_teeth

# Tooth geometry: teeth per revolution including the missing ones (-) and the
# number of missing teeth (-). Engine 60 and 2, ABS wheel 48 and 0.
uint16 teeth
uint16 missing_teeth

# Resolution of the edge time stamps (s); 0 if unknown.
float64 timer_resolution
