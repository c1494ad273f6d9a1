# Evaluation world (hand-made in session 34 as a check of `s2l experiment --world` on a building
# the project never saw; never used for training): a ring corridor, 1.8 m wide, around a block
# of two offices, an open-plan bay off its east side; smoke fills the north corridor and half the
# bay. Start facing north, a few metres short of the north corridor. Its plain corridors showed
# a loop closure biased 0.14 m along the corridor, made from behind the first submap's view
# (docs/SLAM.md, back end). Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: eval_wing
laps: 2
start: {x: 1.0, y: 2.0, heading_deg: 90.0}
walls:
  - [[0, 0], [18, 0], [18, 4], [24, 4], [24, 10], [18, 10], [18, 12], [0, 12], [0, 0]]   # outer shell with the open-plan bay
  - [[1.8, 1.8], [16.2, 1.8], [16.2, 10.2], [1.8, 10.2], [1.8, 1.8]]                    # central block
  - [[9, 1.8], [9, 10.2]]                                                                 # wall between the two offices
  - [[18, 5.5], [18, 8.5]]                                                                # pillar wall at the bay's mouth
blocks:
  - [[21, 8.8], [23.5, 8.8], [23.5, 9.6], [21, 9.6]]    # desks in the bay
  - [[22.5, 4.4], [23.8, 4.4], [23.8, 5.0], [22.5, 5.0]]
columns:
  - {centre: [6.0, 11.6], radius: 0.15}
smoke:
  - {polygon: [[0, 10.2], [18, 10.2], [18, 12], [0, 12]], sigma: 2.0}
  - {polygon: [[21, 4], [24, 4], [24, 10], [21, 10]], sigma: 1.5}
waypoints:
  - [1.0, 11.0]
  - [17.1, 11.0]
  - [17.1, 9.25]
  - [20.0, 9.25]
  - [22.5, 7.0]
  - [20.0, 4.75]
  - [17.1, 4.75]
  - [17.1, 1.0]
  - [1.0, 1.0]
