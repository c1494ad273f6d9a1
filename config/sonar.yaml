# sonar: the simulated eRTIS-like sonar (s2l_slam/sim/sonar.py SonarConfig is the source of
# truth; docs/SONAR.md explains the model). Lengths in m, frequencies in Hz, angles in deg.
sonar:
  ros__parameters:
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
