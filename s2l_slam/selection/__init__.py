"""ROS-free scan-source selection policy and LiDAR quality measures."""
