# CollectConfig (monet_ros/sim/collect.py): what `monet-ros collect` records. Values equal the
# dataclass defaults (test_collect.py checks it); fields not listed keep their defaults (the
# full resolved config is written into every recording as BAG/collect.yaml). E.g.
#   monet-ros collect --config config/collect.yaml --world env2 --minutes 30 --seed 7 --out bags/env2_s7
world: env1
seed: 0              # routes, driver noise, sensor noise; and the world's boxes unless world_seed
world_seed: null
minutes: 10.0        # sim time
storage: mcap        # mcap or sqlite3 (rosbag2 version 9)
compression: none    # none or zstd (MCAP chunks)
fsync: true          # flushed data survives power loss
min_leg_m: 8.0       # each leg between random goal nodes at least this long
horizon_m: 40.0      # the route always reaches this far past the next goal
pass_goal_m: 1.0     # re-plan (keeping the goals ahead) this far past each goal
stall_s: 5.0         # a car that moved less than stall_m in stall_s gets a new route
stall_m: 0.05
restart_gap_s: 1.0   # sim time between a collision and the respawn
# DAgger (docs/model.md): a .pt, an .onnx or `controller` drives, the expert labels /rc/command
# (needs expert.perturb_rate_hz: 0); driver_mix legs out of 1 the expert drives itself.
driver: null
driver_mix: 0.0
driver_threads: 1    # inference threads of a network driver (0 = torch's default)
safety:
  # SafetyDriverConfig (sim/safety_driver.py): with a driver, the person who takes the car.
  enabled: false
  takeover_offset_m: 0.45      # off the expert's path by more than this
  takeover_heading_deg: 40.0   # or pointing away from it by more than this
  takeover_ttc_s: 2.0          # or a wall or box within this on its arc, steering unlike the expert
  takeover_steering_gap: 0.25
  hold_s: 2.0                  # drives at least this long, then hands back once on the path
  handback_offset_m: 0.15
  handback_heading_deg: 12.0
  ttc_steps: 8
  grace_m: 1.5                 # the path rules wait until the car has driven this since a spawn
topics:
  camera: /camera/image_raw
  scan: /scan
  pose: /localization/pose
  topology_map: /topology_map
  command: /rc/command
  task: /sim/task              # sim only: the task label per camera frame (evaluation)
  perturbing: /sim/perturbing  # sim only: true while the driver is pushed off its path
  driven: /sim/driven_command  # sim only, with a driver: the command the car executed
  monet_command: /monet/command  # with the safety driver: the driver's (MoNet's) command
  vehicle_mode: /vehicle/mode  # with the safety driver: armed, or rc_override while it drives
episode:
  # EpisodeConfig (sim/episode.py); 12 Hz camera = policy rate, like the car's IR stream.
  physics_hz: 120.0
  control_hz: 12.0
  lidar_hz: 40.0
expert:
  # ExpertConfig (sim/expert.py): collect turns on its human-like imperfection (seeded from
  # `seed`); sizes and durations of perturbations are the expert's defaults.
  steering_noise_std: 0.04
  throttle_noise_std: 0.02
  perturb_rate_hz: 0.05        # a perturbation (then its recovery) every 20 s on average
