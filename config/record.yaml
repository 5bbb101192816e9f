# Record node (monet_ros/nodes/record.py); values equal RecordParams' defaults
# (test/test_node_params.py checks it).
record:
  ros__parameters:
    # Bag directory to create (never overwritten); empty: rosbag2_<date>-<time> in the cwd.
    output: ''
    # Comma-separated /name or /name:pkg/msg/Type; empty records every topic seen but these.
    topics: ''
    exclude: /rosout,/parameter_events
    discovery_period_s: 0.5
    storage: mcap
    compression: none
    # Flushed messages survive a killed recorder (and with fsync, power loss).
    flush_period_s: 1.0
    flush_every: 0
    fsync: true
    drain_period_s: 0.02
    queue_depth: 100
    max_queue: 10000
