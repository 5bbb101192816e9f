# serial_bridge node (monet_ros/nodes/serial_bridge.py, SerialBridgeParams): values equal the
# dataclass defaults (docs/protocol.md, sections 7 and 9). On the car set port to the board's
# /dev/serial/by-id/... path; for replay set dry_run: true (no port is ever opened).
# monet-ros up sim sets port_topic: /sim/serial_port and require_pty: true (the virtual Arduino
# only); up robot opens port and nothing else.
serial_bridge:
  ros__parameters:
    port: /dev/ttyACM0
    port_topic: ''
    require_pty: false
    baudrate: 115200
    dry_run: false
    arm_on_start: false
    rate_hz: 50.0
    command_timeout_s: 0.2
    max_command_age_s: 0.5
    override_timeout_s: 0.2
    status_timeout_s: 0.5
    hello_timeout_s: 3.0
    silence_timeout_s: 1.0
    backoff_initial_s: 0.1
    backoff_max_s: 5.0
    fail_if_absent: false
    frame_id: base_link
