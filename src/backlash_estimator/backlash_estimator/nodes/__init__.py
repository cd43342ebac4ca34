"""ROS 2 nodes of backlash_estimator (thin: messages and parameters only)."""
