"""The topics of the project's graphs and their types (SPEC section 4, as Step 4 batched them).

What ``bag_recorder`` records by default and what ``replay BAG`` and ``bag_player`` know how to use.
"""
from __future__ import annotations

__all__ = ['GRAPH_TOPICS', 'ESTIMATOR_INPUTS', 'READY_TOPIC']

#: topic -> message type of every topic the graphs publish (``/diagnostics`` and ``/clock`` apart)
GRAPH_TOPICS = {
    'powertrain/engine/pulses': 'backlash_msgs/msg/PulseEvents',
    'powertrain/wheel/pulses': 'backlash_msgs/msg/PulseEvents',
    'powertrain/engine/torque': 'backlash_msgs/msg/EngineTorque',
    'powertrain/torque_request': 'backlash_msgs/msg/TorqueRequest',
    'driver/pedal': 'backlash_msgs/msg/DriverDemand',
    'estimation/engine/angle': 'backlash_msgs/msg/AngleEstimates',
    'estimation/wheel/angle': 'backlash_msgs/msg/AngleEstimates',
    'estimation/backlash/size': 'backlash_msgs/msg/BacklashSize',
    'estimation/powertrain/state': 'backlash_msgs/msg/PowertrainStates',
    'control/status': 'backlash_msgs/msg/ControllerStatus',
    'sim/truth': 'backlash_msgs/msg/PlantTruth',
}

#: what the estimator chain needs from a bag (the sensors and the engine control system)
ESTIMATOR_INPUTS = ('powertrain/engine/pulses', 'powertrain/wheel/pulses', 'powertrain/engine/torque')

#: the recorder subscribes this topic last: a plant waiting for a subscriber on it starts once the
#: recorder listens to everything else
READY_TOPIC = 'recorder/ready'
