# Sim node (monet_ros/nodes/sim.py); values equal SimParams' defaults
# (test/test_node_params.py checks it).
sim:
  ros__parameters:
    # World and start: world name or YAML, seed (boxes + sensor noise), boxes (-1: the world's).
    world: env1
    seed: 0
    obstacle_count: -1
    # A named spawn, or spawn_x/y/yaw when use_spawn_pose.
    spawn: start
    use_spawn_pose: false
    spawn_x: 0.0
    spawn_y: 0.0
    spawn_yaw: 0.0
    # Rates: physics_hz must be a whole multiple of the camera and LiDAR rates.
    physics_hz: 120.0
    camera_rate_hz: 15.0
    lidar_rate_hz: 40.0
    publish_camera: true
    publish_localization: false
    # Commands older than this drive neutral (the Arduino watchdog's 250 ms).
    command_timeout_s: 0.25
    map_frame_id: map
    camera_frame_id: camera
    laser_frame_id: laser
    # Bridge-in-the-loop: drive from a virtual Arduino's PWM (run serial_bridge on its port).
    bridge: false
    port_file: ''
    # Scenario mode: a scenario file (shipped name or YAML path; its world = world above), run
    # one after the other with outcomes on /sim/outcome; empty = free driving. Filters are
    # comma-separated (empty: all).
    scenarios: ''
    scenario_names: ''
    tasks: ''
    # Neutral time after each reset before the scenario clock starts.
    settle_s: 2.0
    exit_when_done: false
    # Before the first scenario: wait for pose, topology_map and a /monet/command publisher
    # (bridge mode: the board armed), at most stack_timeout_s.
    wait_for_stack: true
    stack_timeout_s: 120.0
    ack_timeout_s: 5.0
