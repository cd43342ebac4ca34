# Simulated powertrain driven open loop by the scenario node (Step 1 demo).
graph: sim_open_loop
nodes:
  - name: plant
    package: powertrain_sim
    executable: plant
    params: [plant.yaml]
    parameters: {duration: 4.0}
  - name: scenario
    package: powertrain_sim
    executable: scenario
    params: [scenario_tip_in.yaml]
