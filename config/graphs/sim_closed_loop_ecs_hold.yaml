# sim_closed_loop.yaml with the ECS's actuation timing of a car (and of the CAN plant):
# the plant applies the request answering ECS sample k from the next period on
# (request_delay_periods: 1) and publishes the request in force at each sample on
# powertrain/ecs_request, which the estimators take as their torque input (as in
# can_closed_loop.yaml, where the bridge echoes ECS_TORQUE.TorqueRequest). The
# lockstep reference of make hil (backlash_controller.hil) runs this graph.
graph: sim_closed_loop_ecs_hold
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
      request_delay_periods: 1
      ecs_request_topic: powertrain/ecs_request
      wait_topics: ["powertrain/engine/torque:2", "powertrain/engine/pulses", "powertrain/wheel/pulses",
                    "estimation/engine/angle:2", "estimation/wheel/angle:2",
                    "estimation/backlash/size:2", "estimation/powertrain/state",
                    "powertrain/torque_request", "powertrain/ecs_request:2", "driver/pedal",
                    "sim/scenario_ready",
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
    remap: {powertrain/torque_request: powertrain/ecs_request}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    params: [estimator.yaml]
    parameters: {use_sim_time: true, wait_subscribers: 1}
    remap: {powertrain/torque_request: powertrain/ecs_request}
  - name: arbiter
    package: backlash_controller
    executable: arbiter
    params: [arbiter.yaml]
    # lockstep: simulated time, and each tick waits for its inputs (reproducible)
    parameters: {use_sim_time: true, input_timeout: 1.0, wait_subscribers: 1}
