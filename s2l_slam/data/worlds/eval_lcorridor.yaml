# Evaluation world (hand-made in session 31 by a reviewer acting as a user with their own
# building, never used for training or for choosing any parameter): an L-shaped corridor, 2 m
# wide, that leads north through a 1 m door into a 6 m x 5 m smoke-filled room with a cabinet
# and a column; the route loops in the room and comes back the way it went. Coming back, the
# LiDAR looks down the bare corridor it saw from the other end on the way in: the case where a
# loop closure aliases along a corridor (docs/SLAM.md, back end).
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_lcorridor
laps: 1
start: {x: 1.0, y: 1.0, heading_deg: 0.0}
walls:
  - [[12.5, 10], [12, 10], [12, 2], [0, 2], [0, 0], [14, 0], [14, 10], [13.5, 10]]   # L corridor, door 12.5..13.5
  - [[12.5, 10], [10, 10], [10, 15], [16, 15], [16, 10], [13.5, 10]]                  # room
blocks:
  - [[14.5, 13.8], [15.8, 13.8], [15.8, 14.8], [14.5, 14.8]]   # cabinet in the room
  - [[4, 0.2], [5, 0.2], [5, 0.5], [4, 0.5]]                   # bench in the corridor
columns:
  - {centre: [11.0, 11.0], radius: 0.2}
smoke:
  - {polygon: [[10, 10], [16, 10], [16, 15], [10, 15]], sigma: 2.0}
waypoints:
  - [13.0, 1.0]
  - [13.0, 12.5]
  - [11.5, 12.5]
  - [11.5, 14.0]
  - [14.0, 14.0]
  - [14.0, 12.0]
  - [13.0, 12.0]
  - [13.0, 1.0]
  - [1.0, 1.0]
