# Scan-source selector (the `selector` node's ROS parameter file). s2l_slam/selection/selector.py
# (SelectorConfig) and s2l_slam/selection/quality.py (QualityConfig) are the source of truth and
# document each parameter; test/test_selection.py checks the two agree.
selector:
  ros__parameters:
    mode: switch                  # switch | fusion | lidar | odom
    use_smoke_detector: true
    source_timeout_s: 0.5
    degrade_below: 0.5
    recover_above: 0.9
    min_dwell_s: 1.0
    fusion_tolerance: 0.1
    drop_weak_echoes: true
    smoke_shadow_deg: 3.0
    base_frame: base_link
    lidar_frame: lidar_link
    lidar_mount: [0.0, 0.0, 0.0]  # fallbacks until /tf_static gives the mountings
    sonar_mount: [0.0, 0.0, 0.0]
    quality:
      clutter_range: 0.8
      clutter_fraction_good: 0.25
      clutter_fraction_bad: 0.5
      weak_echo_level: 0.5
      weak_fraction_good: 0.25
      weak_fraction_bad: 0.5
      agreement_tolerance: 0.3
      contradicted_fraction_good: 0.2
      contradicted_fraction_bad: 0.5
      min_compared_beams: 20
