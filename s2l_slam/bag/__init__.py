"""rosbag2 MCAP recording, replay and recovery."""
