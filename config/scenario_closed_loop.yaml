# Parameters of the `scenario` node in the closed loop: the driver's pedal
# on an estimation drive of tip-ins and tip-outs (SPEC section 6).
/**:
  ros__parameters:
    scenario: estimation_drive
    seconds: 30.0
    seed: 0
    output: pedal
    vehicle_file: ""
    use_sim_time: true
