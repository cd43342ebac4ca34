# Engine control system (ECS) torque signal, one sample per ECS period (10 ms).
# Topic: powertrain/engine/torque.

# header.stamp: time of the ECS sample (s, ns).
std_msgs/Header header

# Rolling counter of ECS samples (-), increments by one per sample and wraps at
# 2^32. A torque request that answers this sample echoes it (lockstep runs).
uint32 counter

# Requested engine torque in force at the sample instant (Nm): the last
# request the ECS received before it (in lockstep, the previous period's
# command; the command for this period answers this sample's counter).
float64 torque_request

# Calculated delivered engine torque Tm as estimated by the ECS (Nm). May carry
# gain, offset and lag errors relative to the true torque.
float64 engine_torque

# The ECS's own engine speed signal (rad/s); NaN when not available.
float64 engine_speed
