# Plant -> prefilters -> size and state estimators (thesis Fig. 4.1), driven
# open loop by the scenario node on the estimation drive. Every node is its
# own process; the plant runs in lockstep with the scenario.
graph: sim_estimation
nodes:
  - name: plant
    package: powertrain_sim
    executable: plant
    params: [plant.yaml]
    parameters:
      duration: 60.0
      true_alpha: 0.029
      engine_tooth_error: 0.0005
      wheel_tooth_error: 0.0015
      # start once every estimator is subscribed (angles: size and state) and every publisher
      # has matched them (sim/*_ready: backlash_common.match_gate)
      wait_topics: ["powertrain/engine/torque", "powertrain/engine/pulses", "powertrain/wheel/pulses",
                    "estimation/engine/angle:2", "estimation/wheel/angle:2",
                    "estimation/backlash/size", "powertrain/torque_request:3", "sim/scenario_ready",
                    "sim/prefilter_ready:2"]
  - name: scenario
    package: powertrain_sim
    executable: scenario
    params: [scenario_estimation_drive.yaml]
    parameters: {wait_subscribers: 3}    # plant, size and state estimators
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
    parameters: {initial_alpha: 0.0145, use_sim_time: true}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    params: [estimator.yaml]
    parameters: {use_sim_time: true}
