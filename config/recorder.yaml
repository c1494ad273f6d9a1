# recorder: rosbag2 MCAP recording (see s2l_slam/nodes/recorder_node.py, RecorderConfig)
recorder:
  ros__parameters:
    output: ''
    topics: []
    exclude:
    - /rosout
    - /parameter_events
    compress: true
    discovery_period_s: 0.5
