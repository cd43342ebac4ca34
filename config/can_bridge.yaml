# Parameters of the `can_bridge` lifecycle node (backlash_estimator.nodes.can_bridge):
# the vehicle's CAN bus (frames of config/can/backlash.dbc) <-> the topics of SPEC §4.
# These are its defaults; the bus parameters are read at `configure`.
#   ros2 launch backlash_estimator can_bridge.launch.py
#   ros2 run backlash_estimator can_bridge --ros-args --params-file config/can_bridge.yaml
/**:
  ros__parameters:
    interface: virtual          # python-can interface: virtual | socketcan | remote | ...
    channel: vcan0              # vcan0, a virtual channel name, ws://127.0.0.1:54701/ (remote)
    bitrate: 500000             # bit/s, where the interface sets it (socketcan: ip link)
    fd: false                   # CAN FD mode (the DBC frames are classic CAN)
    receive_own_messages: false
    # filters: ["100:7F0"]      # candump's hex id:mask; unset or empty: every frame
    dbc_file: ''                # '' = the shipped config/can/backlash.dbc
    vehicle_file: ''            # '' = the reference car (tooth wheels, torque limits)
    stale_after: 0.05           # s without a valid frame: the stream is reported stale
    send_requests: true         # false: listen-only, nothing is ever sent
    controller_mode: 1          # ControllerMode of TORQUE_REQUEST (raw 0-15, informative)
    receive_stamps: auto        # auto | interface | arrival (see the node's time policy)
    echo_ecs_request: false     # ECS_TORQUE's TorqueRequest on echo_topic (the estimators' torque input)
    echo_topic: powertrain/torque_request   # powertrain/ecs_request in the closed loop (can_closed_loop.yaml)
    publish_raw: false          # every frame on can/rx and can/tx (debug)
    autostart: false            # configure + activate at start (pip-only runner)
    reconnect_min: 0.1          # s, first wait before reopening a failed bus
    reconnect_max: 5.0          # s, longest wait (doubled per failed attempt up to this)
    pulse_batch_frames: 10      # pulse frames (1 ms) per PulseEvents message at most
    batch_on_ecs: true          # an ECS_TORQUE frame closes the pulse batches first (pulses before each tick)
    timer_max_drift_ppm: 500.0  # ppm, the steepest ECU-timer drift the mapping fits (steeper: a sender falling behind)
