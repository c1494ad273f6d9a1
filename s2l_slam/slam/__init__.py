"""ROS-free SLAM: scan matching, gtsam pose graph, occupancy grid, CARMEN IO."""
