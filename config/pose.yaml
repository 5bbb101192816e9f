# Pose node (monet_ros/nodes/pose.py); values equal PoseParams' and LocalisationConfig's
# defaults (test/test_node_params.py checks it). The matcher settings mirror config/navigation.yaml.
pose:
  ros__parameters:
    # Map: a simulator world's grid (world, seed, obstacle_count as the sim node has them),
    # or map_file (a YAML naming a .npy grid, resolution and origin) instead.
    world: env1
    seed: 0
    obstacle_count: -1
    map_resolution: 0.05
    map_file: ''
    # Initial pose: initial_* when use_initial_pose, else the world's spawn, else /initialpose.
    spawn: start
    use_initial_pose: false
    initial_x: 0.0
    initial_y: 0.0
    initial_yaw: 0.0
    frame_id: map
    max_scan_age_s: 1.0
    # LocalisationConfig (monet_ros/navigation/localisation.py).
    max_beams: 270
    min_beams: 20
    min_range_m: 0.1
    lidar_x_m: 0.0
    lidar_y_m: 0.0
    lidar_yaw_rad: 0.0
    scan_sigma_m: 0.05
    effective_beams: 50
    huber_m: 0.05
    max_correspondence_m: 0.5
    max_iterations: 12
    convergence_m: 0.0001
    convergence_rad: 0.0001
    prior_translation_sigma_m: 0.3
    prior_rotation_sigma_rad: 0.1
    search_on_init: true
    recovery_quality: 0.3
    search_linear_window_m: 0.5
    search_angular_window_rad: 0.2618
    search_linear_step_m: 0.1
    search_angular_step_rad: 0.0349
    search_sigma_m: 0.1
    search_beams: 90
    inlier_distance_m: 0.1
    degenerate_constraint: 0.05
    use_constant_velocity: true
    velocity_smoothing: 0.3
    max_speed_mps: 5.0
    max_yaw_rate_rps: 4.0
    nominal_scan_period_s: 0.025
