# slam_node's ROS parameter file: the SLAM core's SlamConfig (s2l_slam/slam/config.py, the source
# of truth, documents each one) and the node's SlamNodeConfig; test/test_slam_config.py checks them.
slam_node:
  ros__parameters:
    resolution: 0.05
    max_laser_range: 20.0
    hit_probability: 0.7
    miss_probability: 0.4
    map_update_interval: 5.0
    minimum_valid_points: 20
    sparse_map_window: 1.0
    minimum_travel_distance: 0.2
    minimum_travel_heading: 0.2
    keyframe_time_interval: 10.0
    scan_buffer_size: 10
    scan_buffer_maximum_scan_distance: 10.0
    seen_through_margin: 0.2
    search_resolution: 0.1
    correlation_search_space_smear_deviation: 0.1
    surface_max_point_gap: 0.5
    search_linear_window: 0.6
    search_angular_window: 0.4
    search_levels: 4
    search_beam_width: 24
    search_max_points: 150
    refine_iterations: 6
    refine_max_correspondence: 0.15
    match_point_sigma: 0.03
    match_independent_points: 100.0
    search_prior_weight: 0.2
    search_minimum_gain: 0.1
    minimum_match_response: 0.25
    match_minimum_constraint: 0.08
    match_maximum_weak_correction: 0.3
    match_sparse_gate: 16.3
    match_unobserved_constraint: 0.03
    odometry_translation_sigma: 0.05
    odometry_translation_sigma_per_meter: 0.2
    odometry_rotation_sigma: 0.02
    odometry_rotation_sigma_per_radian: 0.2
    odometry_max_speed: 5.0
    calibrate_odometry: true
    odometry_calibration_memory: 50.0
    odometry_calibration_min_travel: 5.0
    do_loop_closing: true
    loop_search_maximum_distance: 3.0
    loop_minimum_travel_distance: 6.0
    loop_max_candidates: 2
    loop_submap_minimum_fill: 0.5
    loop_closure_spacing: 2
    loop_search_linear_window: 1.5
    loop_search_angular_window: 0.5
    loop_match_minimum_response: 0.55
    loop_match_minimum_inliers: 0.7
    loop_match_maximum_sigma: 0.03
    loop_max_correction: 0.3
    loop_max_correction_per_meter: 0.05
    loop_consistency_translation: 0.3
    loop_consistency_rotation: 0.06
    loop_confirmation_keyframes: 5
    loop_confirmation_travel: 0.5
    loop_robust_kernel_scale: 1.0
    loop_closure_optimizer_iterations: 5
    # --- slam_node itself (s2l_slam/nodes/slam_node.py SlamNodeConfig): topics, frames, saving ---
    map_frame: map
    odom_frame: odom
    base_frame: base_link
    scan_topic: scan
    odom_topic: odom
    sensor_x: 0.0                  # LiDAR mounting while /tf_static has no chain base_frame -> scan frame
    sensor_y: 0.0
    sensor_yaw: 0.0
    deskew: true                   # undo the motion during a sweep (scans with a time_increment)
    publish_tf: true               # map->odom on /tf; false where robot_localization owns it
    transform_timeout: 0.0         # s added to map->odom's stamp (0.2 for nav2, as slam_toolbox)
    odom_max_age_s: 0.5
    scan_timeout_s: 0.5            # no scan this long: map->odom and /pose ride on odometry; 0 = off
    output_directory: out/slam
    resume_state: ''
    map_start_pose: []             # [x, y, yaw] of the robot in the map at its first scan (a resumed map's robot restarted)
