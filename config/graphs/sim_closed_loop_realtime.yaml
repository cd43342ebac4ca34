# The closed loop of thesis Fig. 5.1 in REAL TIME: the graph of
# sim_closed_loop.yaml (same nodes, same names, one process each), with the
# plant paced by the wall clock (mode realtime, factor 1) and stamping every
# message on the system clock (epoch + t). The in-vehicle nodes (prefilters,
# size and state estimators, arbiter) run on their own clock, as in the car:
# no /clock, no use_sim_time; nothing waits for a late input longer than the
# arbiter's deadline (input_timeout, half a period). Figures: make bench
# (graph suite) and python -m backlash_controller.demo --realtime.
graph: sim_closed_loop_realtime
nodes:
  - name: plant
    package: powertrain_sim
    executable: plant
    params: [plant.yaml]
    parameters:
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
                    "powertrain/torque_request:3", "driver/pedal"]
  - name: scenario
    package: powertrain_sim
    executable: scenario
    params: [scenario_closed_loop.yaml]
    parameters: {use_sim_time: false, time_base: counter, seconds: 120.0}
  - name: engine_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    params: [estimator.yaml]
    parameters: {sensor: engine}
  - name: wheel_prefilter
    package: backlash_estimator
    executable: pulse_prefilter
    params: [estimator.yaml]
    parameters: {sensor: wheel}
  - name: size_estimator
    package: backlash_estimator
    executable: size_estimator
    params: [estimator.yaml]
    parameters: {initial_alpha: 0.029}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    params: [estimator.yaml]
    parameters: {wait_for_size: false}
  - name: arbiter
    package: backlash_controller
    executable: arbiter
    params: [arbiter.yaml]
