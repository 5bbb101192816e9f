# Closed-loop evaluation scenarios on the held-out world (paper Table 1: ST, SI, LT, RT, CA).
# Road-graph nodes: (1.2,1.2) SW corner, (20,1.2) T, (40,1.2) SE corner, (1.2,20) NW corner,
# (20,20) four-way, (40,20) T, (48,20) corner, (20,10) T, (40,10) T, (20,29) and (48,30) dead
# ends. Corridor widths: south/west 2.4, upper 1.7, spine 2.0, east 2.6, link 1.6, tail 1.8.
# The world's random boxes are removed; CA scenarios place their own.
world: heldout
description: Five to seven scenarios per task, each starting 1.5 m or more past the last node.
scenarios:
  # ----- ST: straight corridor, no intersection on the way -----
  - {name: st_south_east_bound, task: ST, spawn: start, route: [[20, 1.2]], goal: [15, 1.2]}
  - {name: st_south_west_bound, task: ST, start: [18, 1.2, 180], route: [[1.2, 1.2]],
     goal: [5, 1.2]}
  - {name: st_upper_narrow, task: ST, spawn: upper_west, route: [[20, 20]], goal: [15.5, 20]}
  - {name: st_west_north_bound, task: ST, start: [1.2, 4, 90], route: [[1.2, 20]],
     goal: [1.2, 16]}
  - {name: st_link_narrow, task: ST, start: [22, 10, 0], route: [[40, 10]], goal: [36, 10]}
  - {name: st_east_north_bound, task: ST, start: [40, 11.8, 90], route: [[40, 20]],
     goal: [40, 16.5]}
  - {name: st_tail_narrow, task: ST, start: [48, 22.5, 90], route: [[48, 30]],
     goal: [48, 28.5]}
  # ----- SI: straight through an intersection -----
  - {name: si_fourway_north, task: SI, start: [20, 12.5, 90], route: [[20, 20], [20, 29]],
     goal: [20, 25]}
  - {name: si_fourway_south, task: SI, spawn: spine_north, route: [[20, 20], [20, 10]],
     goal: [20, 14]}
  - {name: si_fourway_east, task: SI, start: [8, 20, 0], route: [[20, 20], [40, 20]],
     goal: [27, 20]}
  - {name: si_fourway_west, task: SI, start: [33, 20, 180], route: [[20, 20], [1.2, 20]],
     goal: [12, 20]}
  - {name: si_t_south, task: SI, start: [8, 1.2, 0], route: [[20, 1.2], [40, 1.2]],
     goal: [27, 1.2]}
  - {name: si_t_east, task: SI, spawn: east, route: [[40, 10], [40, 20]], goal: [40, 15]}
  - {name: si_t_spine, task: SI, start: [20, 3.5, 90], route: [[20, 10], [20, 20]],
     goal: [20, 16]}
  # ----- LT: left turn at an intersection or a corner -----
  - {name: lt_south_to_spine, task: LT, start: [8, 1.2, 0], route: [[20, 1.2], [20, 10]],
     goal: [20, 6]}
  - {name: lt_se_corner, task: LT, start: [30, 1.2, 0], route: [[40, 1.2], [40, 10]],
     goal: [40, 6]}
  - {name: lt_fourway_to_west, task: LT, start: [20, 12.5, 90], route: [[20, 20], [1.2, 20]],
     goal: [14, 20]}
  - {name: lt_link_to_east, task: LT, start: [24, 10, 0], route: [[40, 10], [40, 20]],
     goal: [40, 15.5]}
  - {name: lt_corner_to_tail, task: LT, start: [41.5, 20, 0], route: [[48, 20], [48, 30]],
     goal: [48, 25]}
  - {name: lt_sw_corner, task: LT, start: [1.2, 14, -90], route: [[1.2, 1.2], [20, 1.2]],
     goal: [7, 1.2]}
  - {name: lt_east_to_upper, task: LT, start: [40, 12.5, 90], route: [[40, 20], [20, 20]],
     goal: [33, 20]}
  # ----- RT: right turn at an intersection or a corner -----
  - {name: rt_nw_corner, task: RT, start: [1.2, 8, 90], route: [[1.2, 20], [20, 20]],
     goal: [8, 20]}
  - {name: rt_sw_corner, task: RT, start: [14, 1.2, 180], route: [[1.2, 1.2], [1.2, 20]],
     goal: [1.2, 7]}
  - {name: rt_fourway_to_east, task: RT, start: [20, 12.5, 90], route: [[20, 20], [40, 20]],
     goal: [27, 20]}
  - {name: rt_east_to_link, task: RT, start: [40, 18, -90], route: [[40, 10], [20, 10]],
     goal: [33, 10]}
  - {name: rt_upper_to_east, task: RT, start: [27, 20, 0], route: [[40, 20], [40, 10]],
     goal: [40, 14]}
  - {name: rt_spine_to_south, task: RT, start: [20, 7.5, -90], route: [[20, 1.2], [1.2, 1.2]],
     goal: [13, 1.2]}
  - {name: rt_tail_to_upper, task: RT, start: [48, 27, -90], route: [[48, 20], [40, 20]],
     goal: [43, 20]}
  # ----- CA: a box blocks the corridor ahead -----
  - name: ca_south_right_pass
    task: CA
    spawn: start
    route: [[20, 1.2]]
    goal: [15, 1.2]
    obstacles: [{x: 9, y: 1.4, length: 0.5, width: 0.5, yaw_deg: 10, height: 0.6}]
  - name: ca_south_left_pass
    task: CA
    start: [22.5, 1.2, 0]
    route: [[40, 1.2]]
    goal: [36, 1.2]
    obstacles: [{x: 29, y: 0.9, length: 0.45, width: 0.6, yaw_deg: -15, height: 0.7}]
  - name: ca_link_narrow
    task: CA
    start: [22, 10, 0]
    route: [[40, 10]]
    goal: [36, 10]
    obstacles: [{x: 30, y: 9.75, length: 0.35, width: 0.4, yaw_deg: 0, height: 0.5}]
  - name: ca_upper_narrow
    task: CA
    spawn: upper_west
    route: [[20, 20]]
    goal: [16, 20]
    obstacles: [{x: 10, y: 19.7, length: 0.4, width: 0.4, yaw_deg: 0, height: 0.5}]
  - name: ca_east_wide
    task: CA
    start: [40, 11.8, 90]
    route: [[40, 20]]
    goal: [40, 18]
    obstacles: [{x: 40.2, y: 15, length: 0.5, width: 0.5, yaw_deg: 20, height: 0.8}]
  - name: ca_west_center
    task: CA
    start: [1.2, 4, 90]
    route: [[1.2, 20]]
    goal: [1.2, 16]
    obstacles: [{x: 1.1, y: 10, length: 0.6, width: 0.4, yaw_deg: 90, height: 0.6}]
  - name: ca_south_weave
    task: CA
    spawn: start
    route: [[20, 1.2]]
    goal: [17, 1.2]
    obstacles:
      - {x: 7, y: 1.6, length: 0.4, width: 0.5, yaw_deg: 0, height: 0.6}
      - {x: 11.5, y: 0.8, length: 0.4, width: 0.5, yaw_deg: 10, height: 0.6}
