# The closed loop of thesis Fig. 5.1: plant -> prefilters -> size and state
# estimators -> arbiter -> plant, the scenario node as the driver's pedal.
# Every node is its own process; the plant runs in lockstep with the arbiter.
# The same loop in real time: sim_closed_loop_realtime.yaml.
graph: sim_closed_loop
nodes:
  - name: plant
    package: powertrain_sim
    executable: plant
    params: [plant.yaml]
    parameters:
      duration: 30.0
      true_alpha: 0.029
      engine_tooth_error: 0.0005
      wheel_tooth_error: 0.0015
      wait_topics: ["powertrain/engine/torque:2", "powertrain/engine/pulses", "powertrain/wheel/pulses",
                    "estimation/engine/angle:2", "estimation/wheel/angle:2",
                    "estimation/backlash/size:2", "estimation/powertrain/state",
                    "powertrain/torque_request:3", "driver/pedal", "sim/scenario_ready",
                    "sim/prefilter_ready:2", "sim/estimator_ready:2", "sim/arbiter_ready"]
  - name: scenario
    package: powertrain_sim
    executable: scenario
    params: [scenario_closed_loop.yaml]
  - name: engine_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    params: [estimator.yaml]
    parameters: {sensor: engine, use_sim_time: true, wait_subscribers: 2}
  - name: wheel_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    params: [estimator.yaml]
    parameters: {sensor: wheel, use_sim_time: true, wait_subscribers: 2}
  - name: size_estimator
    package: backlash_estimator
    executable: size_estimator
    params: [estimator.yaml]
    parameters: {initial_alpha: 0.029, use_sim_time: true, wait_subscribers: 2}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    params: [estimator.yaml]
    parameters: {use_sim_time: true, wait_subscribers: 1}
  - name: arbiter
    package: backlash_controller
    executable: arbiter
    params: [arbiter.yaml]
    # lockstep: simulated time, and each tick waits for its inputs (reproducible)
    parameters: {use_sim_time: true, input_timeout: 1.0, wait_subscribers: 3}
