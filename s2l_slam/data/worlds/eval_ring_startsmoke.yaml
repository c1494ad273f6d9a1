# Evaluation world (hand-made, never used for training or for choosing any parameter): eval_ring
# with its smoke moved onto the start. The robot starts inside smoke (sigma 1.5 /m, 8.5 m x 3 m
# across the south-west corner) and drives 7 m of it before it first sees a wall clearly, and
# each lap ends by driving back into it: the case where the map frame, anchored at the start
# pose, can only be carried out of the smoke by dead reckoning or by predicted scans.
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_ring_startsmoke
laps: 2
start: {x: 1.25, y: 1.25, heading_deg: 0.0}
walls:
  - [[0, 0], [5, 0], [5, -0.5], [6, -0.5], [6, 0], [14, 0], [14, -0.5], [15.2, -0.5], [15.2, 0],
     [24, 0], [24, 14], [19, 14], [19, 14.5], [18, 14.5], [18, 14], [10.5, 14], [10.5, 14.5],
     [9, 14.5], [9, 14], [0, 14], [0, 0]]
blocks:
  - [[2.5, 2.5], [10, 2.5], [10, 3.2], [12, 3.2], [12, 2.5], [21.5, 2.5], [21.5, 11.5], [2.5, 11.5]]
columns:
  - {centre: [23.5, 7.0], radius: 0.2}
smoke:
  - {polygon: [[-0.5, -0.5], [8, -0.5], [8, 2.5], [-0.5, 2.5]], sigma: 1.5}
waypoints:
  - [22.75, 1.25]
  - [22.75, 12.75]
  - [1.25, 12.75]
  - [1.25, 1.25]
