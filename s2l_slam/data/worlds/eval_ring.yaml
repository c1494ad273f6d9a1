# Evaluation world (hand-made, never used for training or for choosing any parameter): a ring
# corridor, 2.5 m wide, around a 19 m x 9 m block, about 24 m x 14 m, with door recesses in the
# outer walls, a notch in the block and a column. Smoke (sigma 1.5 /m) fills 14 m of the north
# corridor, a nearly featureless stretch the route runs along once per lap: the case where
# matching aliases along a corridor.
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_ring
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
  - {polygon: [[6, 11.5], [20, 11.5], [20, 14.5], [6, 14.5]], sigma: 1.5}
waypoints:
  - [22.75, 1.25]
  - [22.75, 12.75]
  - [1.25, 12.75]
  - [1.25, 1.25]
