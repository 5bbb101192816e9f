# Validation world for tuning recipe choices (evaluation only, never recorded for training:
# collect refuses it, see EVALUATION_WORLDS in monet_ros/sim/world.py). A fishbone: one long
# east-west spine with ribs north and south of it, two of each pair closed into loops by a back
# corridor (north) and a front corridor (south), the others dead ends. About 56 m x 25 m.
name: val1
description: >-
  Fishbone: spine y=12 (2.2 m, dead ends at both ends); north ribs x=8 and x=50 (dead ends),
  x=20 and x=34 closed by the back corridor y=24 (3.0 m); south ribs x=14 and x=44 closed by
  the front corridor y=2 (2.4 m); a 1.5 m rib x=28 from the front corridor through a four-way
  crossing with the spine to a dead end at y=20.
wall_height: 2.5
corridors:
  - {name: spine, start: [2, 12], end: [56, 12], width: 2.2}
  - {name: rib8, start: [8, 12], end: [8, 20], width: 1.6}
  - {name: rib20, start: [20, 12], end: [20, 24], width: 2.0}
  - {name: rib34, start: [34, 12], end: [34, 24], width: 2.6}
  - {name: back, start: [20, 24], end: [34, 24], width: 3.0}
  - {name: rib14, start: [14, 12], end: [14, 2], width: 1.8}
  - {name: front, start: [14, 2], end: [44, 2], width: 2.4}
  - {name: rib28, start: [28, 2], end: [28, 20], width: 1.5}
  - {name: rib44, start: [44, 2], end: [44, 12], width: 2.0}
  - {name: rib50, start: [50, 12], end: [50, 18], width: 1.5}
# No seeded boxes (no obstacle_areas): a world of evaluation scenarios only, whose CA scenarios
# place their own boxes, so every run seed builds the same scenarios.
spawns:
  - {name: start, x: 4.5, y: 12.0, yaw_deg: 0}
  - {name: spine_east, x: 53.0, y: 12.0, yaw_deg: 180}
  - {name: front_west, x: 17.0, y: 2.0, yaw_deg: 0}
  - {name: back_east, x: 31.0, y: 24.0, yaw_deg: 180}
