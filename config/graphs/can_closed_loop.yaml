# The closed loop of thesis Fig. 5.1 on a CAN bus, in REAL TIME (issue 11, HIL):
# the vehicle side (a real car, a HIL bench or python -m powertrain_sim.can_plant)
# sends the frames of config/can/backlash.dbc; can_bridge decodes them onto the
# topics of SPEC section 4 and sends the arbiter's torque request back as
# TORQUE_REQUEST. The in-vehicle nodes are those of sim_closed_loop_realtime.yaml
# (same names, own clock, no /clock), with no plant and no scenario: the
# driver's pedal comes from the bus (DRIVER_PEDAL). The estimators take the torque
# request the ECS says is in force (ECS_TORQUE.TorqueRequest, echoed by the bridge
# on powertrain/ecs_request): the ECS applies the arbiter's request one period after
# the sample it answers, so the arbiter's own message would be 10 ms early for their
# delay model (the offline replay of a HIL bus log uses the ECS's too). The bridge runs as a plain
# node here (autostart: configure + activate at start, as the pip-only runner
# cannot call lifecycle services). The bus: can_bridge.interface/channel
# (default the vcan0 of a bench; make hil sets them).
# Run: python -m backlash_controller.hil (make hil), or
#   python -m powertrain_sim.run_graph --config can_closed_loop.yaml \
#       --set can_bridge.interface=socketcan --set can_bridge.channel=vcan0
graph: can_closed_loop
nodes:
  - name: can_bridge
    package: backlash_estimator
    executable: can_bridge
    priority: 50
    params: [can_bridge.yaml]
    parameters: {interface: socketcan, channel: vcan0, autostart: true, send_requests: true, lock_memory: true,
                 echo_ecs_request: true, echo_topic: powertrain/ecs_request}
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
    remap: {powertrain/torque_request: powertrain/ecs_request}
  - name: state_estimator
    package: backlash_estimator
    executable: state_estimator
    priority: 50
    params: [estimator.yaml]
    parameters: {wait_for_size: false, lock_memory: true}
    remap: {powertrain/torque_request: powertrain/ecs_request}
  - name: arbiter
    package: backlash_controller
    executable: arbiter
    priority: 50
    params: [arbiter.yaml]
    # size_timeout: on CAN the size estimate trails the ECS frame by the pulse horizon (at most
    # the send tick of the last pulse frame) and its own 10 ms grid; at 15 ms (arbiter.yaml) every
    # late one dropped the law for recover_time (4 HIL runs of 30 s: 4-29 such switches, 96-891 fallback
    # periods). alpha_hat is low-passed with T = 2 s: 40 ms old is as good, and a lost size estimator
    # still shows within 4 periods (3 HIL runs at 40 ms: 0 fallback periods after the takeover)
    parameters: {lock_memory: true, size_timeout: 0.04}
