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
