"""What the in-vehicle nodes and the simulator share (no other project package needed).

ROS-free modules: :mod:`.vehicle`, :mod:`.design`, :mod:`.road`,
:mod:`.pedal`, :mod:`.feedforward`, :mod:`.dataset_format`, :mod:`.yamlio`,
:mod:`.cli`, :mod:`.inputs`; the node helpers that import rclpy are in
:mod:`.ros`.
"""
