# Evaluation world (hand-made, never used for training): an 18 m x 12 m hall with a 3 x 4 grid
# of round columns and a small annex to the east. The annex is full of dense smoke
# (sigma 2.5 /m); a thin haze (sigma 0.1 /m) hangs over the east half of the hall.
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_hall
laps: 2
start: {x: 1.5, y: 1.5, heading_deg: 0.0}
walls:
  - [[18, 5], [18, 0], [0, 0], [0, 12], [18, 12], [18, 6.2]]
  - [[18, 5], [18, 3], [22, 3], [22, 9], [18, 9], [18, 6.2]]     # annex, door at y 5..6.2
columns:
  - {centre: [3.5, 3.0], radius: 0.3}
  - {centre: [7.0, 3.0], radius: 0.3}
  - {centre: [10.5, 3.0], radius: 0.3}
  - {centre: [14.0, 3.0], radius: 0.3}
  - {centre: [3.5, 6.0], radius: 0.3}
  - {centre: [7.0, 6.0], radius: 0.3}
  - {centre: [10.5, 6.0], radius: 0.3}
  - {centre: [14.0, 6.0], radius: 0.3}
  - {centre: [3.5, 9.0], radius: 0.3}
  - {centre: [7.0, 9.0], radius: 0.3}
  - {centre: [10.5, 9.0], radius: 0.3}
  - {centre: [14.0, 9.0], radius: 0.3}
blocks:
  - [[20.5, 3.2], [21.8, 3.2], [21.8, 4.4], [20.5, 4.4]]       # crates in the annex
  - [[0.3, 10.5], [2.5, 10.5], [2.5, 11.7], [0.3, 11.7]]       # a table in the hall
smoke:
  - {polygon: [[18, 3], [22, 3], [22, 9], [18, 9]], sigma: 2.5}
  - {polygon: [[9, 0], [18, 0], [18, 12], [9, 12]], sigma: 0.1}
waypoints:
  - [16.0, 1.5]
  - [16.0, 5.6]
  - [20.5, 5.6]
  - [16.0, 5.6]
  - [16.0, 10.5]
  - [8.75, 10.5]
  - [8.75, 4.5]
  - [1.5, 4.5]
  - [1.5, 1.5]
