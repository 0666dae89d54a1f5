# The paper's scenario (§IV-A); these are also the built-in defaults.
scenario:
  world_size_m: 20.0
  step_time_s: 0.1
  max_steps: 400
  robot_half_length_m: 0.30
  robot_half_width_m: 0.25
  v_max_mps: 1.0
  omega_max_radps: 3.141592653589793
  accel_v_min_mps2: 0.5
  accel_v_max_mps2: 5.0
  accel_omega_min_radps2: 0.5235987755982988
  accel_omega_max_radps2: 6.283185307179586
  n_obstacles: 20
  n_obstacles_consider_robot: 12
  speed_limits_mps: [1.0, 2.0, 3.0]
  min_start_goal_distance_m: 2.0
  min_start_clearance_m: 0.5
  goal_threshold_m: 0.2
  lidar_beams: 540
  lidar_range_min_m: 0.02
  lidar_range_max_m: 15.0
  range_noise_uniform_m: 0.01
  range_noise_relative_std: 0.01
