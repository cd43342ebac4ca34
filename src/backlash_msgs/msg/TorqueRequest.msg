# Requested engine torque u sent by the controller to the engine (ECS or plant).
# Topic: powertrain/torque_request.

# header.stamp: time the request is valid from (s, ns).
std_msgs/Header header

# Requested engine torque (Nm). The receiver bounds it to [u_min, T_m_max].
float64 torque

# ECS sample counter this request answers (-): the counter of the
# EngineTorque message that triggered its computation. Lockstep runs use it
# to know that the command for a control period has arrived.
uint32 counter
