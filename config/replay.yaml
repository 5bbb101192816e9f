# Replay node (monet_ros/nodes/replay.py); values equal ReplayParams' defaults
# (test/test_node_params.py checks it). Replay never drives hardware: run the serial bridge in
# dry_run (or not at all) while replaying.
replay:
  ros__parameters:
    # A rosbag2 directory or one .mcap/.db3 file (required).
    bag: ''
    # 1 = recorded pace, 2 = twice as fast, 0 = as fast as possible.
    rate: 1.0
    loop: false
    max_loops: 0
    # Comma-separated: recorded topics to replay (empty: all), and /old:=/new remaps.
    topics: ''
    remap: ''
    # /clock from the bag time, for nodes run with use_sim_time.
    publish_clock: false
    clock_rate_hz: 100.0
    min_queue_depth: 10
    wait_for_subscribers: 0
    # Comma-separated: topics besides the replayed ones that need those subscribers first.
    wait_for_topics: ''
    wait_timeout_s: 10.0
    ack_timeout_s: 5.0
    # Seconds to wait before the first message (after the wait for subscribers).
    delay_s: 0.0
    # Read and check the whole bag (CRCs, sqlite integrity) before the first message.
    check_integrity: true
