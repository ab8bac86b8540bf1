"""ROS 2 node shells: parameters, topics and diagnostics around the ROS-free driver cores."""
