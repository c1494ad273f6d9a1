"""ROS-free simulator: world model, robot motion, LiDAR with smoke, sonar acoustics."""
