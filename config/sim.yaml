# Simulator core defaults. The source of truth is s2l_slam/sim/scenario.py:SimConfig (and the
# RobotConfig, LidarConfig, SmokeConfig it holds); test/test_sim_config.py checks they agree.
# Units: metres, seconds, radians, 1/m for extinction. See docs/SIMULATOR.md.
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
