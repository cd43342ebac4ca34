# Parameters of the `plant` node (powertrain_sim). Every key is declared by
# the node with a description: `ros2 param describe /plant <key>`.
/**:
  ros__parameters:
    vehicle_file: ""            # empty: config/vehicles/reference_car.yaml
    mode: lockstep              # lockstep | realtime
    realtime_factor: 1.0        # realtime mode only
    stamps: auto                # sim | wall | auto (wall in real time at factor 1)
    lockstep_timeout: 2.0       # wall s to wait for a period's command
    start_timeout: 30.0         # wall s to wait for subscribers / controller
    wait_topics: ["powertrain/engine/torque"]   # 'topic:N' waits for N subscribers
    start_delay: 0.5            # wall s after all are seen
    duration: 0.0               # simulated s, then exit; 0 = forever
    step: 0.001                 # s
    control_period: 0.01        # s (ECS period)
    pulse_batch_period: 0.01    # s (one batch per sensor and control period)
    wheel_stamp_offset: 0.0     # s, wheel batch stamps vs the engine's (two ECU timers)
    pulse_stamp_jitter: 0.0     # s, half-width of the uniform batch stamp jitter
    pulse_drop_rate: 0.0        # probability of a lost pulse batch message
    backlash_model: physical    # physical | deadzone | deadzone_damped
    true_alpha: -1.0            # rad; < 0: vehicle file's alpha
    initial_speed: 5.0          # m/s
    initial_accel: -0.5         # m/s^2 (engine braking, negative contact)
    engine_tooth_error: 0.0     # rad
    wheel_tooth_error: 0.0      # rad
    edge_jitter: 0.0            # s
    seed: 0
    ecs_torque_gain: 1.0
    ecs_torque_offset: 0.0      # Nm
    ecs_torque_noise: 0.0       # Nm
    road_mass: 0.0              # kg; 0 = J_l / r_wheel^2
    road_c_rr: 0.010
    road_cd_a: 0.65             # m^2
    road_grade: 0.0             # rad
    road_random_walk: 0.0       # Nm^2/s
    publish_clock: true
    exit_linger: 1.0            # wall s after the duration before the process exits
    exit_ack_timeout: 10.0      # then wall s at most until every reader acknowledged the reliable messages
    diagnostics_period: 1.0     # wall s
    timing_log: ""              # folder for plant_timing.npz; empty: none
