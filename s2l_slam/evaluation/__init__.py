"""ROS-free evaluation: trajectory and map metrics, relations metric, figures."""
