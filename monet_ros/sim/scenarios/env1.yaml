# Closed-loop scenarios on env1 (a training world: a check of the stack, not a held-out score).
# Nodes used: (1,1) SW corner, (15,1), (28,1) T, (63,1) T, (63,6) dead end, (15,15), (28,15) T,
# (28,8) four-way, (56,8) corner, (56,15) T, (70,15) NE corner. The world's boxes are removed.
world: env1
description: Two or three scenarios per task on env1.
scenarios:
  - {name: st_south, task: ST, spawn: start, route: [[15, 1]], goal: [11, 1]}
  - {name: st_north, task: ST, spawn: north_west, route: [[15, 15]], goal: [11, 15]}
  - {name: st_middle_narrow, task: ST, start: [44, 8, 0], route: [[56, 8]], goal: [52, 8]}
  - {name: si_fourway_28, task: SI, start: [28, 3.5, 90], route: [[28, 8], [28, 15]],
     goal: [28, 12]}
  - {name: si_t_south_15, task: SI, spawn: start, route: [[15, 1], [28, 1]], goal: [22, 1]}
  - {name: lt_ne_corner, task: LT, spawn: east, route: [[70, 15], [56, 15]], goal: [64, 15]}
  - {name: lt_middle_corner, task: LT, start: [46, 8, 0], route: [[56, 8], [56, 15]],
     goal: [56, 12.5]}
  - {name: lt_sw_corner, task: LT, spawn: west, route: [[1, 1], [15, 1]], goal: [7, 1]}
  - {name: rt_south_to_stub, task: RT, spawn: south_east, route: [[63, 1], [63, 6]],
     goal: [63, 4.5]}
  - {name: rt_north_to_cross28, task: RT, start: [19, 15, 0], route: [[28, 15], [28, 8]],
     goal: [28, 11]}
  - name: ca_south
    task: CA
    spawn: start
    route: [[15, 1]]
    goal: [12.5, 1]
    obstacles: [{x: 8, y: 1.2, length: 0.5, width: 0.5, yaw_deg: 10, height: 0.6}]
  - name: ca_north
    task: CA
    spawn: north_west
    route: [[15, 15]]
    goal: [12, 15]
    obstacles: [{x: 9.5, y: 14.75, length: 0.45, width: 0.45, yaw_deg: -10, height: 0.5}]
