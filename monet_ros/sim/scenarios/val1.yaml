# Closed-loop scenarios on the validation world val1 (paper Table 1: ST, SI, LT, RT, CA): where
# recipe choices are tuned. Evaluation only, never recorded for training. Road-graph nodes:
# spine (2,12) dead end, (8,12) (14,12) (20,12) T, (28,12) four-way, (34,12) (44,12) (50,12)
# T, (56,12) dead end; (8,20), (28,20) and (50,18) dead ends; (20,24) and (34,24) corners of
# the back corridor; (14,2) and (44,2) corners and (28,2) T of the front corridor. Widths:
# spine 2.2, rib8 1.6, rib20 2.0, rib34 2.6, back 3.0, rib14 1.8, front 2.4, rib28 1.5,
# rib44 2.0, rib50 1.5.
# The world's random boxes are removed; CA scenarios place their own. "Ahead" is the distance
# from the start pose to the box centre along the route; "left"/"right" are seen from the car.
world: val1
description: Four scenarios per task and seven CA scenarios covering every box placement.
scenarios:
  # ----- ST: straight corridor, no intersection on the way -----
  - {name: st_back_wide, task: ST, spawn: back_east, route: [[20, 24]], goal: [23.5, 24]}
  - {name: st_front_east_bound, task: ST, spawn: front_west, route: [[28, 2]], goal: [25, 2]}
  - {name: st_rib34_north_bound, task: ST, start: [34, 13.5, 90], route: [[34, 24]],
     goal: [34, 20.5]}
  - {name: st_rib28_narrow, task: ST, start: [28, 13.5, 90], route: [[28, 20]],
     goal: [28, 18]}
  # ----- SI: straight through an intersection -----
  - {name: si_spine_fourway_east, task: SI, start: [21.5, 12, 0], route: [[28, 12], [34, 12]],
     goal: [32, 12]}
  - {name: si_rib28_fourway_north, task: SI, start: [28, 3.5, 90], route: [[28, 12], [28, 20]],
     goal: [28, 16.5]}
  - {name: si_front_t_east, task: SI, spawn: front_west, route: [[28, 2], [44, 2]],
     goal: [33, 2]}
  - {name: si_spine_t_west, task: SI, spawn: spine_east, route: [[50, 12], [44, 12]],
     goal: [45.5, 12]}
  # ----- LT: left turn at an intersection or a corner -----
  - {name: lt_front_to_rib44, task: LT, start: [36, 2, 0], route: [[44, 2], [44, 12]],
     goal: [44, 7]}
  - {name: lt_spine_to_rib20, task: LT, start: [15.5, 12, 0], route: [[20, 12], [20, 24]],
     goal: [20, 18]}
  - {name: lt_back_to_rib20, task: LT, spawn: back_east, route: [[20, 24], [20, 12]],
     goal: [20, 17]}
  - {name: lt_rib14_to_front, task: LT, start: [14, 10.5, -90], route: [[14, 2], [28, 2]],
     goal: [20, 2]}
  # ----- RT: right turn at an intersection or a corner -----
  - {name: rt_spine_to_rib14, task: RT, start: [9.5, 12, 0], route: [[14, 12], [14, 2]],
     goal: [14, 7]}
  - {name: rt_rib20_to_back, task: RT, start: [20, 13.5, 90], route: [[20, 24], [34, 24]],
     goal: [27, 24]}
  - {name: rt_front_to_rib28, task: RT, start: [41, 2, 180], route: [[28, 2], [28, 12]],
     goal: [28, 7]}
  - {name: rt_spine_to_rib44, task: RT, start: [36, 12, 0], route: [[44, 12], [44, 2]],
     goal: [44, 6.5]}
  # ----- CA: a box blocks the corridor ahead (seven; every placement once or more) -----
  # Head on: box on the centreline (lateral 0), far ahead (6.0 m), widest corridor (back,
  # 3.0 m), west-bound.
  - name: ca_back_head_on_wide
    task: CA
    spawn: back_east
    route: [[20, 24]]
    goal: [22.5, 24]
    obstacles: [{x: 25, y: 24, length: 0.5, width: 0.5, yaw_deg: 0, height: 0.6}]
  # Off centre to the right (-0.30 m), 5.0 m ahead, narrowest corridor (rib28, 1.5 m).
  - name: ca_rib28_narrow_right
    task: CA
    start: [28, 3.5, 90]
    route: [[28, 12]]
    goal: [28, 10.5]
    obstacles: [{x: 28.3, y: 8.5, length: 0.35, width: 0.35, yaw_deg: 0, height: 0.5}]
  # Close to the start: 1.5 m ahead (collection spawns keep 2 m), off centre to the left
  # (+0.30 m), front (2.4 m).
  - name: ca_front_close_start_left
    task: CA
    spawn: front_west
    route: [[28, 2]]
    goal: [25, 2]
    obstacles: [{x: 18.5, y: 2.3, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.6}]
  # Two boxes in a row, 4.5 m apart: left (+0.35 m) 3.5 m ahead, then right (-0.35 m) 8.0 m
  # ahead, rib34 (2.6 m), north-bound, then a left turn into the back corridor.
  - name: ca_rib34_two_boxes
    task: CA
    start: [34, 13.5, 90]
    route: [[34, 24], [20, 24]]
    goal: [29, 24]
    obstacles:
      - {x: 33.65, y: 17, length: 0.45, width: 0.4, yaw_deg: 15, height: 0.6}
      - {x: 34.35, y: 21.5, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.7}
  # Just after a left turn: the route turns north at the T (20,12); the box stands 2.5 m past
  # it, off centre to the left (+0.20 m), rib20 (2.0 m).
  - name: ca_rib20_after_left_turn
    task: CA
    start: [15.5, 12, 0]
    route: [[20, 12], [20, 24]]
    goal: [20, 19]
    obstacles: [{x: 19.8, y: 14.5, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.6}]
  # Just after a right turn: the route turns south at the T (14,12); the box stands 2.2 m past
  # it, slightly off centre to the left (+0.15 m), rib14 (1.8 m).
  - name: ca_rib14_after_right_turn
    task: CA
    start: [9.5, 12, 0]
    route: [[14, 12], [14, 2]]
    goal: [14, 5]
    obstacles: [{x: 14.15, y: 9.8, length: 0.35, width: 0.35, yaw_deg: 0, height: 0.5}]
  # Far ahead: 7.0 m, off centre to the left (+0.35 m), front (2.4 m), east-bound.
  - name: ca_front_far_left
    task: CA
    start: [29.5, 2, 0]
    route: [[44, 2]]
    goal: [41, 2]
    obstacles: [{x: 36.5, y: 2.35, length: 0.45, width: 0.45, yaw_deg: -15, height: 0.6}]
