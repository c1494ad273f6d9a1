# sim_node's ROS parameter file. The source of truth is the dataclasses: the node's own
# fields (s2l_slam/nodes/sim_node.py SimNodeConfig) and the simulator core's sections
# (s2l_slam/sim/scenario.py SimConfig: world, robot, lidar, smoke, sonar);
# test/test_sim_config.py checks they agree. Units: metres, seconds, radians, Hz, 1/m for
# extinction. See docs/SIMULATOR.md and docs/SONAR.md.
sim_node:
  ros__parameters:
    seed: 0                      # every random stream (odometry, LiDAR and smoke, sonar noise)
    simulate_smoke: true         # false: the clean-air control run
    simulate_sonar: true         # false: no energyscapes (saves time in LiDAR-only runs)
    sonar_process: true          # the sonar in a process of its own, a tick ahead (another core); false: in this thread
    sonar_mount: [0.1, -0.08, 0.0]  # sonar_link in base_link: x, y, yaw (beside the LiDAR)
    realtime_factor: 1.0         # as its own process: simulated seconds per wall second
    start_delay_s: 5.0           # as its own process: wait this long (s) for subscribers to the sensors, at most
    publish_ground_truth: true   # /ground_truth/odom, for evaluation only
    lidar_until: -1.0            # fault injection: the LiDAR falls silent after this sim time (s); < 0: never
    sonar_until: -1.0            # fault injection: the sonar falls silent after this sim time (s); < 0: never
    world:
      path: ''                     # world YAML; empty = the shipped office world
      laps: 0                      # 0 = the world file's own number of laps
    robot:
      speed: 0.7                   # cruise speed (m/s)
      max_turn_rate: 1.0           # rad/s
      heading_gain: 2.0            # turn rate per radian of heading error (1/s)
      waypoint_radius: 0.25        # m
      control_rate_hz: 50.0        # kinematics/odometry rate; a whole multiple of lidar.rate_hz
      distance_scale_error: 0.02   # systematic: measured distance = true * (1 + this)
      heading_bias: 0.004          # systematic heading drift (rad per metre driven)
      distance_noise: 0.01         # random (m per sqrt(m))
      heading_noise: 0.005         # random (rad per sqrt(m))
      turn_noise: 0.01             # random (rad per sqrt(rad) turned)
    lidar:
      rate_hz: 10.0
      max_range: 10.0
      min_range: 0.05
      range_noise: 0.01            # std of each return (m)
      mount: [0.1, 0.0, 0.0]       # lidar_link in base_link: x, y, yaw
      surface_reflectance: 0.6     # Lambertian walls and furniture
      detection_reflectance: 0.1   # a target just detected at max_range (sets the threshold)
    smoke:
      lidar_ratio: 50.0            # extinction-to-backscatter ratio (sr)
      pulse_length: 0.3            # range cell c * tau / 2 (m)
      overlap_range: 0.9           # s0 of the overlap function (m)
      fluctuation_shape: 3.0       # gamma shape of the per-cell smoke return fluctuation
      step: 0.05                   # integration step along beams (m)
      detector_threshold: 0.05     # smoke detector trips above this sigma at the robot (1/m)
      detector_delay: 2.0          # smoke detector response delay (s)
    sonar:
      microphone_count: 32
      array_width: 0.077
      array_height: 0.04
      microphone_min_spacing: 0.004
      layout_seed: 7
      microphone_jitter: 0.0
      emitter_position:
      - 0.0
      - 0.0
      - -0.035
      emitter_radius: 0.003
      microphone_radius: 0.0005
      sweep_start: 80000.0
      sweep_end: 20000.0
      sweep_duration: 0.002
      sweep_taper: 0.2
      sample_rate: 450000.0
      speed_of_sound: 343.0
      speed_of_sound_error: 0.0
      specular_lobe_fwhm_low_deg: 8.0
      specular_lobe_fwhm_high_deg: 5.0
      vertex_lobe_fwhm_deg: 70.0
      wall_patch_length: 0.025
      wall_reflectivity: 12.0
      corner_reflectivity: 1.0
      edge_reflectivity: 0.2
      mirror_reflectivity: 0.8
      absorption_slope: 0.038
      absorption_offset: -0.3
      multipath: true
      min_lobe_gain: 0.003
      min_echo_amplitude: 0.0003
      noise_rms: 0.05
      noise_seed: 0
      db_floor: -90.0
