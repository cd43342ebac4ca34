# Parameters of the `scenario` node: estimation drive (SPEC section 6), open loop.
/**:
  ros__parameters:
    scenario: estimation_drive
    seconds: 60.0
    seed: 0
    output: torque
    vehicle_file: ""
    torque_rate_limit: 0.0
    use_sim_time: true
