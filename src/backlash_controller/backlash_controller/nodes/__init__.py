"""ROS 2 nodes of backlash_controller (thin: messages and parameters only)."""
