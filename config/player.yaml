# player: bag replay (see s2l_slam/nodes/player_node.py, PlayerConfig)
player:
  ros__parameters:
    bag: ''
    rate: 1.0
    fast: false                      # as fast as reliable subscribers take batches of 64 (see PlayerConfig)
    topics: []
    exclude: []
    publish_clock: true
    exclude_transforms_from: []
    start_delay_s: 5.0               # at most; playback starts once every topic has a subscriber
    static_first: false              # every /tf_static message before anything else
