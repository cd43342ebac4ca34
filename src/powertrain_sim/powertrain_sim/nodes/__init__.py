"""ROS 2 nodes of powertrain_sim (thin: they convert messages and parameters)."""
