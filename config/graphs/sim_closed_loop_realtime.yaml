# The closed loop of thesis Fig. 5.1 in REAL TIME: the graph of
# sim_closed_loop.yaml (same nodes, same names, one process each), with the
# plant paced by the wall clock (mode realtime, factor 1) and stamping every
# message on the system clock (epoch + t). The in-vehicle nodes (prefilters,
# size and state estimators, arbiter) run on their own clock, as in the car:
# no /clock, no use_sim_time; nothing waits for a late input longer than the
# arbiter's deadline (input_timeout, half a period). Every process runs
# with the real-time priority SCHED_RR 50 and locked in RAM (lock_memory:
# mlockall), as on an ECU; where that is not permitted, at normal priority
# and unlocked, with a warning. Figures: make bench (graph
# suite) and python -m backlash_controller.demo --realtime.
graph: sim_closed_loop_realtime
nodes:
  - name: plant
    package: powertrain_sim
    executable: plant
    priority: 50
    params: [plant.yaml]
    parameters:
      lock_memory: true
      mode: realtime
      realtime_factor: 1.0
      stamps: wall
      publish_clock: false
      duration: 120.0
      true_alpha: 0.029
      engine_tooth_error: 0.0005
      wheel_tooth_error: 0.0015
      wait_topics: ["powertrain/engine/torque:2", "powertrain/engine/pulses", "powertrain/wheel/pulses",
                    "estimation/engine/angle:2", "estimation/wheel/angle:2",
                    "estimation/backlash/size:2", "estimation/powertrain/state",
                    "powertrain/torque_request:3", "driver/pedal", "sim/scenario_ready"]
  - name: scenario
    package: powertrain_sim
    executable: scenario
    priority: 50
    params: [scenario_closed_loop.yaml]
    parameters: {use_sim_time: false, time_base: counter, seconds: 120.0, lock_memory: true}
  - name: engine_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    priority: 50
    params: [estimator.yaml]
    parameters: {sensor: engine, lock_memory: true}
  - name: wheel_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    priority: 50
    params: [estimator.yaml]
    parameters: {sensor: wheel, lock_memory: true}
  - name: size_estimator
    package: backlash_estimator
    executable: size_estimator
    priority: 50
    params: [estimator.yaml]
    parameters: {initial_alpha: 0.029, lock_memory: true}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    priority: 50
    params: [estimator.yaml]
    parameters: {wait_for_size: false, lock_memory: true}
  - name: arbiter
    package: backlash_controller
    executable: arbiter
    priority: 50
    params: [arbiter.yaml]
    parameters: {lock_memory: true}
