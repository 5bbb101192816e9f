# Closed-loop evaluation scenarios on the second held-out world (paper Table 1: ST, SI, LT, RT,
# CA). Final evaluation only: run once per candidate, at the end; never tune on it (val1 is the
# tuning world). Road-graph nodes: (2,2) SW corner, (12,2) and (22,2) T, (30,2) SE corner,
# (2,12) T, (12,12) T, (22,12) four-way, (30,12) T, (40,12) corner, (12,22) dead end, (22,22)
# four-way, (40,22) corner, (2,32) NW corner, (8,32) T, (22,32) T, (26,32) and (8,38) dead
# ends. Corridor widths: south 3.0, west 2.0, north 1.5, mid 1.8, upper 2.4, link12 1.6,
# column 2.0, link30 2.6, link40 2.2, stub 1.6.
# The world's random boxes are removed; CA scenarios place their own. "Ahead" is the distance
# from the start pose to the box centre along the route; "left"/"right" are seen from the car.
world: heldout2
description: Seven scenarios per task; the seven CA scenarios cover every box placement.
scenarios:
  # ----- ST: straight corridor, no intersection on the way -----
  - {name: st_south_wide, task: ST, spawn: start, route: [[12, 2]], goal: [10, 2]}
  - {name: st_north_narrow, task: ST, start: [10, 32, 0], route: [[22, 32]], goal: [19, 32]}
  - {name: st_west_north_bound, task: ST, spawn: west_north, route: [[2, 32]], goal: [2, 28]}
  - {name: st_upper_west_bound, task: ST, spawn: upper_east, route: [[22, 22]],
     goal: [25, 22]}
  - {name: st_column_south_bound, task: ST, spawn: column_north, route: [[22, 22]],
     goal: [22, 24]}
  - {name: st_link40_north_bound, task: ST, start: [40, 13.5, 90], route: [[40, 22]],
     goal: [40, 19]}
  - {name: st_link12_narrow, task: ST, start: [12, 3.5, 90], route: [[12, 12]], goal: [12, 9]}
  # ----- SI: straight through an intersection -----
  - {name: si_column_fourway_north, task: SI, start: [22, 4.5, 90],
     route: [[22, 12], [22, 22]], goal: [22, 18]}
  - {name: si_mid_fourway_east, task: SI, start: [14.5, 12, 0], route: [[22, 12], [30, 12]],
     goal: [27, 12]}
  - {name: si_upper_fourway_west, task: SI, spawn: upper_east, route: [[22, 22], [12, 22]],
     goal: [16, 22]}
  - {name: si_south_t_east, task: SI, spawn: start, route: [[12, 2], [22, 2]], goal: [18, 2]}
  - {name: si_west_t_north, task: SI, start: [2, 5, 90], route: [[2, 12], [2, 32]],
     goal: [2, 20]}
  - {name: si_north_t_narrow, task: SI, start: [3.5, 32, 0], route: [[8, 32], [22, 32]],
     goal: [17, 32]}
  - {name: si_mid_t_west, task: SI, start: [37.5, 12, 180], route: [[30, 12], [22, 12]],
     goal: [25.5, 12]}
  # ----- LT: left turn at an intersection or a corner -----
  - {name: lt_south_to_column, task: LT, start: [15, 2, 0], route: [[22, 2], [22, 12]],
     goal: [22, 7]}
  - {name: lt_se_corner, task: LT, start: [24, 2, 0], route: [[30, 2], [30, 12]],
     goal: [30, 7.5]}
  - {name: lt_mid_to_link40, task: LT, start: [32, 12, 0], route: [[40, 12], [40, 22]],
     goal: [40, 17]}
  - {name: lt_upper_to_column, task: LT, spawn: upper_east, route: [[22, 22], [22, 12]],
     goal: [22, 16.5]}
  - {name: lt_column_to_upper, task: LT, spawn: column_north, route: [[22, 22], [40, 22]],
     goal: [28, 22]}
  - {name: lt_nw_corner_narrow, task: LT, start: [6.5, 32, 180], route: [[2, 32], [2, 12]],
     goal: [2, 27]}
  - {name: lt_link12_to_mid, task: LT, start: [12, 4.5, 90], route: [[12, 12], [2, 12]],
     goal: [6, 12]}
  # ----- RT: right turn at an intersection or a corner -----
  - {name: rt_nw_corner, task: RT, spawn: west_north, route: [[2, 32], [22, 32]],
     goal: [6.5, 32]}
  - {name: rt_south_to_link12, task: RT, start: [19, 2, 180], route: [[12, 2], [12, 12]],
     goal: [12, 7]}
  - {name: rt_column_to_mid, task: RT, start: [22, 4.5, 90], route: [[22, 12], [30, 12]],
     goal: [27, 12]}
  - {name: rt_upper_ne_corner, task: RT, start: [28, 22, 0], route: [[40, 22], [40, 12]],
     goal: [40, 16]}
  - {name: rt_mid_to_link30, task: RT, start: [24, 12, 0], route: [[30, 12], [30, 2]],
     goal: [30, 6.5]}
  - {name: rt_column_to_south, task: RT, start: [22, 9.5, -90], route: [[22, 2], [12, 2]],
     goal: [16, 2]}
  - {name: rt_north_to_column, task: RT, start: [13, 32, 0], route: [[22, 32], [22, 22]],
     goal: [22, 27]}
  # ----- CA: a box blocks the corridor ahead (exactly seven; every placement once or more) ---
  # Head on: box on the centreline (lateral 0), far ahead (6.0 m), widest corridor (3.0 m).
  - name: ca_south_head_on_wide
    task: CA
    start: [13.5, 2, 0]
    route: [[22, 2], [30, 2]]
    goal: [26, 2]
    obstacles: [{x: 19.5, y: 2.0, length: 0.5, width: 0.5, yaw_deg: 0, height: 0.6}]
  # Off centre to the left (+0.30 m), 5.5 m ahead, narrowest corridor (north, 1.5 m).
  - name: ca_north_narrow_left
    task: CA
    start: [10, 32, 0]
    route: [[22, 32]]
    goal: [19.5, 32]
    obstacles: [{x: 15.5, y: 32.3, length: 0.35, width: 0.35, yaw_deg: 0, height: 0.5}]
  # Close to the start: 1.6 m ahead (collection spawns keep 2 m), off centre to the right
  # (-0.25 m), mid (1.8 m).
  - name: ca_mid_close_start_right
    task: CA
    start: [14.5, 12, 0]
    route: [[22, 12]]
    goal: [20.5, 12]
    obstacles: [{x: 16.1, y: 11.75, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.6}]
  # Two boxes in a row, 4.5 m apart: right (-0.35 m) 5.0 m ahead, then left (+0.35 m) 9.5 m
  # ahead, upper (2.4 m), west-bound.
  - name: ca_upper_two_boxes
    task: CA
    spawn: upper_east
    route: [[22, 22]]
    goal: [24, 22]
    obstacles:
      - {x: 32, y: 22.35, length: 0.45, width: 0.4, yaw_deg: 10, height: 0.6}
      - {x: 27.5, y: 21.65, length: 0.4, width: 0.45, yaw_deg: -10, height: 0.7}
  # Just after a left turn: the route turns north at the T (22,2); the box stands 2.5 m past
  # it, off centre to the right (-0.25 m), column (2.0 m).
  - name: ca_column_after_left_turn
    task: CA
    start: [15, 2, 0]
    route: [[22, 2], [22, 12]]
    goal: [22, 8.5]
    obstacles: [{x: 22.25, y: 4.5, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.6}]
  # Far ahead: 7.0 m, off centre to the left (+0.35 m), west side (2.0 m), north-bound.
  - name: ca_west_far_left
    task: CA
    start: [2, 13.5, 90]
    route: [[2, 32]]
    goal: [2, 27]
    obstacles: [{x: 1.65, y: 20.5, length: 0.45, width: 0.45, yaw_deg: 15, height: 0.6}]
  # Just after a right turn: the route turns south at the T (30,12); the box stands 2.5 m past
  # it, off centre to the left (+0.30 m), link30 (2.6 m).
  - name: ca_link30_after_right_turn
    task: CA
    start: [24, 12, 0]
    route: [[30, 12], [30, 2]]
    goal: [30, 5.5]
    obstacles: [{x: 30.3, y: 9.5, length: 0.5, width: 0.45, yaw_deg: 0, height: 0.7}]
