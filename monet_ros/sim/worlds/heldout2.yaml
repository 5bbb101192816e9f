# Second held-out world, for the final evaluation only (never recorded for training, never used
# for tuning: collect refuses it, see EVALUATION_WORLDS in monet_ros/sim/world.py). An offset
# ("brick") grid, unlike env1's ladder, env2's big loop and heldout's loop with a spine: four
# east-west rows (y = 2, 12, 22, 32) joined by north-south links that are staggered from row to
# row, one column (x = 22) running through every row. About 41 m x 38 m.
name: heldout2
description: >-
  Offset grid: rows south (y=2, 3.0 m), mid (y=12, 1.8 m), upper (y=22, 2.4 m, dead end at its
  west end) and north (y=32, 1.5 m, dead end at its east end); links at x=12 and x=30 between
  south and mid, x=40 between mid and upper, a column x=22 from south to north through two
  four-way crossings, the west side x=2 and a dead-end stub north of x=8.
wall_height: 2.5
corridors:
  - {name: south, start: [2, 2], end: [30, 2], width: 3.0}
  - {name: west, start: [2, 2], end: [2, 32], width: 2.0}
  - {name: north, start: [2, 32], end: [26, 32], width: 1.5}
  - {name: mid, start: [2, 12], end: [40, 12], width: 1.8}
  - {name: upper, start: [12, 22], end: [40, 22], width: 2.4}
  - {name: link12, start: [12, 2], end: [12, 12], width: 1.6}
  - {name: column, start: [22, 2], end: [22, 32], width: 2.0}
  - {name: link30, start: [30, 2], end: [30, 12], width: 2.6}
  - {name: link40, start: [40, 12], end: [40, 22], width: 2.2}
  - {name: stub, start: [8, 32], end: [8, 38], width: 1.6}
# No seeded boxes (no obstacle_areas): a world of evaluation scenarios only, whose CA scenarios
# place their own boxes, so every run seed builds the same scenarios.
spawns:
  - {name: start, x: 5.0, y: 2.0, yaw_deg: 0}
  - {name: west_north, x: 2.0, y: 16.0, yaw_deg: 90}
  - {name: upper_east, x: 37.0, y: 22.0, yaw_deg: 180}
  - {name: column_north, x: 22.0, y: 29.0, yaw_deg: -90}
