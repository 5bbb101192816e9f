# Held-out world for evaluation only (never used to collect training data): a layout unlike
# env1 and env2, with narrow and wide corridors, an inner loop and a dead end. About 50 m x 31 m.
name: heldout
description: >-
  A west-south loop of wide corridors, an inner rectangle through a four-way crossing at
  (20, 20), a narrow link at y=10 and two dead ends (north of x=20, north of x=48).
wall_height: 2.5
corridors:
  - {name: south, start: [1.2, 1.2], end: [40, 1.2], width: 2.4}
  - {name: west, start: [1.2, 1.2], end: [1.2, 20], width: 2.4}
  - {name: upper, start: [1.2, 20], end: [48, 20], width: 1.7}
  - {name: spine, start: [20, 1.2], end: [20, 29], width: 2.0}
  - {name: east, start: [40, 1.2], end: [40, 20], width: 2.6}
  - {name: link, start: [20, 10], end: [40, 10], width: 1.6}
  - {name: tail, start: [48, 20], end: [48, 30], width: 1.8}
obstacle_areas:
  - {corridor: south, along: [4, 16], count: [0, 2]}
  - {corridor: south, along: [23, 36], count: [0, 1]}
  - {corridor: upper, along: [4, 16], count: [0, 1]}
  - {corridor: east, along: [12, 17], count: [0, 1]}
  - {corridor: link, along: [4, 16], count: [0, 1]}
  - {corridor: tail, along: [3, 8], count: [0, 1]}
obstacles:
  size_min: [0.3, 0.3]
  size_max: [0.6, 0.6]
  height: [0.4, 0.8]
  yaw_max_deg: 20
  min_gap: 1.0
spawns:
  - {name: start, x: 3.5, y: 1.2, yaw_deg: 0}
  - {name: spine_north, x: 20.0, y: 27.0, yaw_deg: -90}
  - {name: east, x: 40.0, y: 5.0, yaw_deg: 90}
  - {name: upper_west, x: 4.0, y: 20.0, yaw_deg: 0}
