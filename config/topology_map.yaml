# Topology-map node (monet_ros/nodes/topology_map.py); values equal the defaults of
# TopologyMapParams, RouteTrackerConfig and TopologyMapConfig (test/test_node_params.py checks it).
# The renderer settings mirror config/navigation.yaml's topology_map section.
topology_map:
  ros__parameters:
    # Road graph: a simulator world's, or graph_file (YAML nodes + edges) instead.
    world: env1
    graph_file: ''
    # Pose source: the pose node's, or an external localiser's, e.g. AMCL's
    # pose_topic /amcl_pose, pose_type geometry_msgs/PoseWithCovarianceStamped, pose_qos latched.
    pose_topic: /localization/pose
    pose_type: geometry_msgs/PoseStamped
    pose_qos: sensor
    map_frame: map
    output_frame_id: base_link
    max_pose_age_s: 1.0
    # A goal from the start (up replay --goal X,Y sets these); /route/goal replaces it.
    use_goal: false
    goal_x: 0.0
    goal_y: 0.0
    # RouteTrackerConfig (monet_ros/navigation/route_tracker.py): goals farther than
    # goal_tolerance_m from every node are refused; off-route poses replan.
    goal_tolerance_m: 3.0
    replan_distance_m: 1.5
    progress_back_m: 0.5
    progress_ahead_m: 2.0
    # TopologyMapConfig (monet_ros/navigation/topology_map.py).
    px_per_m: 10.0
    ahead_m: 6.0
    behind_m: 4.0
    side_m: 5.0
    output_size: 64
    lookahead_m: 25.0
    route_behind_m: 0.0
    view_origin: pose
    road_width_px: 7
    route_width_px: 7
    ego_radius_px: 4
    road_rgb: [255, 255, 255]
    route_rgb: [255, 0, 0]
    ego_rgb: [0, 255, 0]
    background_rgb: [0, 0, 0]
    antialias: true
    interpolation: linear
