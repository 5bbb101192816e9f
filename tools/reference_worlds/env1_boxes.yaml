name: env1_boxes
description: 'Two long corridors (south y=1, north y=15) joined by five cross corridors
  and a partial middle corridor (y=8): corners, T junctions, four-way crossings and
  one dead end.'
wall_height: 2.5
corridors:
- name: south
  start:
  - 1
  - 1
  end:
  - 70
  - 1
  width: 2.0
- name: north
  start:
  - 1
  - 15
  end:
  - 70
  - 15
  width: 2.0
- name: middle
  start:
  - 15
  - 8
  end:
  - 56
  - 8
  width: 1.8
- name: west
  start:
  - 1
  - 1
  end:
  - 1
  - 15
  width: 2.0
- name: east
  start:
  - 70
  - 1
  end:
  - 70
  - 15
  width: 2.0
- name: cross15
  start:
  - 15
  - 1
  end:
  - 15
  - 15
  width: 1.6
- name: cross28
  start:
  - 28
  - 1
  end:
  - 28
  - 15
  width: 2.4
- name: cross42
  start:
  - 42
  - 1
  end:
  - 42
  - 8
  width: 2.0
- name: cross56
  start:
  - 56
  - 8
  end:
  - 56
  - 15
  width: 2.0
- name: stub63
  start:
  - 63
  - 1
  end:
  - 63
  - 6
  width: 1.5
obstacle_areas:
- corridor: south
  along:
  - 5
  - 12
  count:
  - 0
  - 1
- corridor: south
  along:
  - 30
  - 39
  count:
  - 0
  - 2
- corridor: south
  along:
  - 45
  - 60
  count:
  - 0
  - 2
- corridor: north
  along:
  - 17
  - 25
  count:
  - 0
  - 1
- corridor: north
  along:
  - 58
  - 67
  count:
  - 0
  - 2
- corridor: middle
  along:
  - 16
  - 25
  count:
  - 0
  - 1
- corridor: cross28
  along:
  - 9
  - 12
  count:
  - 0
  - 1
- corridor: west
  along:
  - 3
  - 11
  count:
  - 0
  - 1
obstacles:
  size_min:
  - 0.3
  - 0.3
  size_max:
  - 0.6
  - 0.6
  height:
  - 0.4
  - 0.8
  yaw_max_deg: 20
  min_gap: 1.0
  total: 14
spawns:
- name: start
  x: 3.0
  y: 1.0
  yaw_deg: 0
- name: south_east
  x: 66.0
  y: 1.0
  yaw_deg: 180
- name: north_west
  x: 5.0
  y: 15.0
  yaw_deg: 0
- name: middle
  x: 35.0
  y: 8.0
  yaw_deg: 0
- name: west
  x: 1.0
  y: 12.0
  yaw_deg: -90
- name: east
  x: 70.0
  y: 4.0
  yaw_deg: 90
