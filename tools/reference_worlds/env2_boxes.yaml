name: env2_boxes
description: Outer loop of 3 m corridors, cross corridors at x=30 and x=60, a 2 m
  middle corridor at y=18 with four-way crossings, a dead-end branch north from the
  middle and one east from x=60.
wall_height: 2.5
corridors:
- name: south
  start:
  - 1.5
  - 1.5
  end:
  - 86.5
  - 1.5
  width: 3.0
- name: north
  start:
  - 1.5
  - 33.5
  end:
  - 86.5
  - 33.5
  width: 3.0
- name: west
  start:
  - 1.5
  - 1.5
  end:
  - 1.5
  - 33.5
  width: 3.0
- name: east
  start:
  - 86.5
  - 1.5
  end:
  - 86.5
  - 33.5
  width: 3.0
- name: middle
  start:
  - 1.5
  - 18
  end:
  - 86.5
  - 18
  width: 2.0
- name: cross30
  start:
  - 30
  - 1.5
  end:
  - 30
  - 33.5
  width: 2.0
- name: cross60
  start:
  - 60
  - 1.5
  end:
  - 60
  - 33.5
  width: 2.5
- name: branch45
  start:
  - 45
  - 18
  end:
  - 45
  - 27
  width: 1.6
- name: branch_east
  start:
  - 60
  - 10
  end:
  - 75
  - 10
  width: 1.8
obstacle_areas:
- corridor: south
  along:
  - 6
  - 26
  count:
  - 0
  - 2
- corridor: south
  along:
  - 35
  - 55
  count:
  - 0
  - 2
- corridor: north
  along:
  - 64
  - 82
  count:
  - 0
  - 2
- corridor: middle
  along:
  - 8
  - 25
  count:
  - 0
  - 2
- corridor: middle
  along:
  - 63
  - 82
  count:
  - 0
  - 1
- corridor: cross30
  along:
  - 20
  - 30
  count:
  - 0
  - 1
- corridor: west
  along:
  - 20
  - 30
  count:
  - 0
  - 1
- corridor: branch_east
  along:
  - 4
  - 12
  count:
  - 0
  - 1
obstacles:
  size_min:
  - 0.3
  - 0.3
  size_max:
  - 0.7
  - 0.7
  height:
  - 0.4
  - 0.9
  yaw_max_deg: 25
  min_gap: 1.0
  total: 14
spawns:
- name: start
  x: 4.0
  y: 1.5
  yaw_deg: 0
- name: north_east
  x: 83.0
  y: 33.5
  yaw_deg: 180
- name: middle
  x: 20.0
  y: 18.0
  yaw_deg: 0
- name: cross60
  x: 60.0
  y: 28.0
  yaw_deg: -90
- name: west
  x: 1.5
  y: 10.0
  yaw_deg: 90
