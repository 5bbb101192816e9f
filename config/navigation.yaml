# Navigation cores (monet_ros/navigation): the topology-map renderer and LiDAR localisation.
# Values equal the dataclass defaults (test_topology_map.py and test_localisation.py check it).
topology_map:
  # TopologyMapConfig (topology_map.py). The authors' images show 6 m ahead, 4 m behind and
  # 5 m each side at 10 px/m (100x100 canvas, ego at column 50, row 60); MONET_SPEC's
  # "8 m ahead, 6 m each side" is their point filter, not the image. See the module docstring.
  px_per_m: 10.0
  ahead_m: 6.0
  behind_m: 4.0
  side_m: 5.0
  output_size: 64
  # Red route: from the anchor (the route point nearest the car) up to 25 m ahead.
  lookahead_m: 25.0
  route_behind_m: 0.0
  # pose: the view is centred on the car; anchor: on its nearest route point (authors).
  view_origin: pose
  road_width_px: 7
  route_width_px: 7
  ego_radius_px: 4
  road_rgb: [255, 255, 255]
  route_rgb: [255, 0, 0]
  ego_rgb: [0, 255, 0]
  background_rgb: [0, 0, 0]
  antialias: true
  # linear is cv2.resize's default, as in the authors' renderer.
  interpolation: linear
localisation:
  # LocalisationConfig (localisation.py): correlative search at start-up/recovery, then robust
  # Gauss-Newton on the map's signed distance field with the predicted pose as a prior.
  # Beams per scan (1081 -> 270), and the least for a correction.
  max_beams: 270
  min_beams: 20
  min_range_m: 0.1
  # LiDAR pose in the base frame (metres, radians).
  lidar_x_m: 0.0
  lidar_y_m: 0.0
  lidar_yaw_rad: 0.0
  # Matching: endpoint noise, effective independent beams, robust loss, outlier cut-off.
  scan_sigma_m: 0.05
  effective_beams: 50
  huber_m: 0.05
  max_correspondence_m: 0.5
  max_iterations: 12
  convergence_m: 0.0001
  convergence_rad: 0.0001
  # Trust in the prediction; it decides along a featureless corridor's axis.
  prior_translation_sigma_m: 0.3
  prior_rotation_sigma_rad: 0.1
  # Correlative search: +-0.5 m and +-15 deg in 0.1 m and 2 deg steps.
  search_on_init: true
  recovery_quality: 0.3
  search_linear_window_m: 0.5
  search_angular_window_rad: 0.2618
  search_linear_step_m: 0.1
  search_angular_step_rad: 0.0349
  search_sigma_m: 0.1
  search_beams: 90
  # Quality: inlier distance; below this constraint the match is flagged degenerate.
  inlier_distance_m: 0.1
  degenerate_constraint: 0.05
  # Motion model when no odometry hint is given.
  use_constant_velocity: true
  velocity_smoothing: 0.3
  max_speed_mps: 5.0
  max_yaw_rate_rps: 4.0
  nominal_scan_period_s: 0.025
