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
    # Frames (REP-105): map -> odom -> base_link on /tf; odom -> base_link carries the
    # localised motion, map -> odom takes the jumps (steps over odom_jump_m / odom_jump_rad).
    frame_id: map
    odom_frame_id: odom
    base_frame_id: base_link
    publish_tf: true
    odom_jump_m: 0.5
    odom_jump_rad: 0.5
    # /tf_static mounts in base_link. Laser x, y, yaw: lidar_x_m, lidar_y_m, lidar_yaw_rad below.
    laser_frame_id: laser
    laser_z_m: 0.1
    laser_roll_rad: 0.0
    laser_pitch_rad: 0.0
    # Camera body mount (the sim's: 0.25 m ahead, 0.2 m high, level); camera_optical: the
    # camera frame of the images is optical (z forward, x right, y down).
    camera_frame_id: camera
    camera_x_m: 0.25
    camera_y_m: 0.0
    camera_z_m: 0.2
    camera_roll_rad: 0.0
    camera_pitch_rad: 0.0
    camera_yaw_rad: 0.0
    camera_optical: true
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
