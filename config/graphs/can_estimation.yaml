# The first graph to run on a real car: it ONLY LISTENS. can_bridge (listen-only:
# send_requests false, it never sends a frame and says so in its log and on
# /diagnostics) -> both pulse prefilters -> size and state estimators, in real
# time on the bus's frames (config/can/backlash.dbc); no plant, no arbiter, no
# torque request. The size and state estimators take the ECS's own torque
# request (ECS_TORQUE.TorqueRequest) through the bridge's
# powertrain/torque_request echo (can_bridge.echo_ecs_request).
# Run:
#   python -m powertrain_sim.run_graph --config can_estimation.yaml \
#       --set can_bridge.interface=socketcan --set can_bridge.channel=can0
graph: can_estimation
nodes:
  - name: can_bridge
    package: backlash_estimator
    executable: can_bridge
    params: [can_bridge.yaml]
    parameters: {interface: socketcan, channel: vcan0, autostart: true, send_requests: false,
                 echo_ecs_request: true}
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
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    params: [estimator.yaml]
    parameters: {wait_for_size: false}
