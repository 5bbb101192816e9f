# DatasetConfig (monet_ros/training/build_dataset.py): how `monet-ros build-dataset` turns bags
# into shards. Values equal the dataclass defaults (test_build_dataset.py checks it). E.g.
#   monet-ros build-dataset bags/run1 --out data/run1 --config config/dataset.yaml
topics:
  camera: /camera/image_raw      # the car: /camera/infra1/image_rect_raw
  topology_map: /topology_map    # absent on the car: maps are then rendered from the poses
  command: /rc/command           # TwistStamped: angular.z = steering (+ left), linear.x = throttle
  pose: /localization/pose       # used only to render maps; PoseStamped, PoseWithCovarianceStamped,
                                 # Odometry, or TF (/tf, with /tf_static) composed map -> base_link
  map_frame: map                 # with a TF pose topic: the chain map_frame -> base_frame
  base_frame: base_link
  task: /sim/task                # evaluation labels (sim only); absent -> task -1
  perturbing: /sim/perturbing    # Bool: the sim driver steers off its path on purpose
match:
  map_tolerance_s: 0.05          # nearest map within this of the frame
  command_tolerance_s: 0.1       # latest command at or before the frame, at most this old
  pose_tolerance_s: 0.05         # poses around the frame (interpolated) within this
  task_tolerance_s: 0.05
  stamps: header                 # header (sensor time) or bag (receive time)
split:
  val_fraction: 0.2              # share of frames in val, in whole blocks
  block_s: 10.0                  # blocks of this many seconds go to train or val whole
  seed: 0                        # seeds the rule that picks the val blocks
label:
  source: command                # command (topics.command) or executed (what the car executed)
  handover: monet                # executed, hybrid controller driving: monet, controller or drop
  keep: all                      # all, or interventions (executed: only the person's frames)
  monet_command: /monet/command  # executed: armed, MoNet (or, in a hand-over, the controller)
  controller_command: /controller/command
  rc_command: /rc/command        # executed: the person's command during an RC override
  vehicle_mode: /vehicle/mode    # String (latched): rc_override, armed, disarmed, ...
  hybrid_source: /hybrid/source  # String (latched): '<source>: <why>'; absent -> no arbiter
map_source: auto                 # auto (topic if present, else render), topic or render
world: ''                        # world whose road graph renders maps (name or YAML path)
min_route_ahead_m: 12.0          # rendering: drop frames with less driven route ahead (bag end)
topology_map:
  # TopologyMapConfig, used only when rendering (config/navigation.yaml has the same values).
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
preprocess:
  # PreprocessConfig (sensors/preprocess.py): the one preprocessing function's crop and size.
  crop_x: 100
  crop_y: 70
  crop_width: 440
  crop_height: 240
  raw_width: 640
  raw_height: 480
  output_size: 224               # the shards' image size; must equal model.image_size
drop_perturbed: true            # drop frames flagged on topics.perturbing (keep the recovery)
source_hash: sha256              # sha256 of every bag file, or stat (size + mtime)
write_batch: 256
camera_hfov_deg: 0.0             # 0: from the bag's CameraInfo beside the camera topic, else the
                                 # training camera or the D435i stream of that size (camera_input.py)
sample_frames: 0                 # keep this many passing frames, drawn uniformly (0: all)
sample_seed: 0
