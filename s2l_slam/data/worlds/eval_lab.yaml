# Evaluation world (hand-made, never used for training): an L-shaped lab, about 16 m x 15.5 m,
# with angled outer walls, a curved north wall, a long bench island and a diagonal bench.
# Smoke (sigma 1.5 /m) fills the bend of the L, which the route crosses twice per lap.
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_lab
laps: 2
start: {x: 2.0, y: 1.3, heading_deg: 0.0}
walls:
  - [[16, 5], [12, 7], [8, 7], [8, 14], [7.598076, 14.0]]
  - [[2.401924, 14.0], [2, 14], [0, 12], [0, 0], [16, 0], [16, 5]]
arcs:
  - {centre: [5.0, 12.5], radius: 3.0, from_deg: 30, to_deg: 150}
blocks:
  - [[4, 2.5], [11, 2.5], [11, 4.2], [4, 4.2]]                 # bench island
  - [[3.6, 8.0], [4.4, 7.6], [5.4, 10.4], [4.6, 10.8]]         # diagonal bench
  - [[14.6, 0.2], [15.8, 0.2], [15.8, 2.2], [14.6, 2.2]]       # cabinet
  - [[0.2, 9.5], [1.0, 9.5], [1.0, 11.0], [0.2, 11.0]]         # shelf
columns:
  - {centre: [12.5, 4.0], radius: 0.25}
smoke:
  - {polygon: [[0, 4.5], [8, 4.5], [8, 9], [0, 9]], sigma: 1.5}
waypoints:
  - [13.0, 1.3]
  - [13.5, 5.0]
  - [6.5, 5.5]
  - [6.5, 12.0]
  - [2.5, 12.0]
  - [2.5, 5.5]
  - [2.0, 1.3]
