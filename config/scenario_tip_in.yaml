# Parameters of the `scenario` node: open-loop tip-in as in thesis Fig. 3.1
# (a step in requested torque from engine braking at t0).
/**:
  ros__parameters:
    scenario: tip_in
    seconds: 4.0
    t0: 1.0
    output: torque              # torque (open loop) | pedal (for the arbiter)
    vehicle_file: ""
    torque_rate_limit: 0.0      # Nm/s; 0 = step
    use_sim_time: true
