# player: bag replay (see s2l_slam/nodes/player_node.py, PlayerConfig)
player:
  ros__parameters:
    bag: ''
    rate: 1.0
    fast: false
    topics: []
    exclude: []
    publish_clock: true
    exclude_transforms_from: []
    start_delay_s: 0.5
    static_first: false              # every /tf_static message before anything else
