# Closed-loop scenarios on env2 (a training world: a check of the stack, not a held-out score).
# Nodes used: (1.5,18) T, (30,1.5) T, (30,18) four-way, (30,33.5) T, (45,18) T, (60,33.5) T,
# (60,18) four-way, (60,10) T. The world's boxes are removed.
world: env2
description: Two scenarios per task on env2.
scenarios:
  - {name: st_south_wide, task: ST, spawn: start, route: [[30, 1.5]], goal: [20, 1.5]}
  - {name: st_middle, task: ST, spawn: middle, route: [[30, 18]], goal: [26, 18]}
  - {name: si_fourway_30, task: SI, spawn: middle, route: [[30, 18], [45, 18]], goal: [36, 18]}
  - {name: si_fourway_60, task: SI, spawn: cross60, route: [[60, 18], [60, 10]],
     goal: [60, 13]}
  - {name: lt_north_to_cross60, task: LT, start: [68, 33.5, 180], route: [[60, 33.5], [60, 18]],
     goal: [60, 28]}
  - {name: lt_fourway_30, task: LT, spawn: middle, route: [[30, 18], [30, 33.5]],
     goal: [30, 28]}
  - {name: rt_west_to_middle, task: RT, spawn: west, route: [[1.5, 18], [30, 18]],
     goal: [10, 18]}
  - {name: rt_fourway_60, task: RT, spawn: cross60, route: [[60, 18], [30, 18]], goal: [52, 18]}
  - name: ca_south_wide
    task: CA
    spawn: start
    route: [[30, 1.5]]
    goal: [20, 1.5]
    obstacles: [{x: 12, y: 1.9, length: 0.6, width: 0.6, yaw_deg: 15, height: 0.8}]
  - name: ca_middle
    task: CA
    spawn: middle
    route: [[30, 18]]
    goal: [27, 18]
    obstacles: [{x: 24, y: 17.8, length: 0.5, width: 0.4, yaw_deg: 0, height: 0.6}]
