# The default office world (hand-made; never produced by the generator, never used for training).
# About 20 m x 15 m: an east-west corridor (y 6.5..8.5) with three rooms to the south and three
# to the north. The middle south room (x 6..14) is filled with dense smoke; the route enters it
# through its west door, crosses it, leaves through its east door, visits the south-east room,
# loops through the middle north room and comes back, so every lap passes through the smoke.
# Schema: s2l_slam/sim/world.py (docs/SIMULATOR.md).
name: office
laps: 2
start: {x: 3.5, y: 7.5, heading_deg: 0.0}
walls:
  - [[0, 0], [20, 0], [20, 15], [0, 15], [0, 0]]        # outer walls
  # south side of the corridor, doors at x 2.5-3.5 (R1), 7.5-8.5 and 11.5-12.5 (smoke room), 16.5-17.5 (R3)
  - [[0, 6.5], [2.5, 6.5]]
  - [[3.5, 6.5], [7.5, 6.5]]
  - [[8.5, 6.5], [11.5, 6.5]]
  - [[12.5, 6.5], [16.5, 6.5]]
  - [[17.5, 6.5], [20, 6.5]]
  # north side of the corridor, doors at x 3-4 (N1), 8-9 and 11.5-12.5 (N2), 15-16 (N3)
  - [[0, 8.5], [3, 8.5]]
  - [[4, 8.5], [8, 8.5]]
  - [[9, 8.5], [11.5, 8.5]]
  - [[12.5, 8.5], [15, 8.5]]
  - [[16, 8.5], [20, 8.5]]
  # partitions between rooms
  - [[6, 0], [6, 6.5]]
  - [[14, 0], [14, 6.5]]
  - [[7, 8.5], [7, 15]]
  - [[13, 8.5], [13, 15]]
  # a recess in the north-west room
  - [[0, 12], [1.5, 12], [1.5, 15]]
blocks:
  # R1 (south-west): desks and a cabinet
  - [[0.5, 0.5], [2.5, 0.5], [2.5, 1.3], [0.5, 1.3]]
  - [[3.5, 0.5], [5.5, 0.5], [5.5, 1.3], [3.5, 1.3]]
  - [[5.3, 3.0], [5.9, 3.0], [5.9, 5.0], [5.3, 5.0]]
  # smoke room: desks along the south wall, a cabinet in the north-east corner
  - [[7.0, 0.4], [9.0, 0.4], [9.0, 1.2], [7.0, 1.2]]
  - [[10.5, 0.4], [12.5, 0.4], [12.5, 1.2], [10.5, 1.2]]
  - [[13.3, 4.5], [13.9, 4.5], [13.9, 6.0], [13.3, 6.0]]
  # R3 (south-east): a meeting table
  - [[15.5, 2.5], [18.5, 2.5], [18.5, 4.0], [15.5, 4.0]]
  # N1 (north-west): desks
  - [[2.5, 13.5], [5.0, 13.5], [5.0, 14.4], [2.5, 14.4]]
  - [[5.8, 10.0], [6.6, 10.0], [6.6, 12.5], [5.8, 12.5]]
  # N2 (north-middle): a desk island and a shelf
  - [[9.5, 13.0], [11.0, 13.0], [11.0, 14.5], [9.5, 14.5]]
  - [[7.1, 13.8], [8.2, 13.8], [8.2, 14.9], [7.1, 14.9]]
  # N3 (north-east): desks
  - [[17.0, 13.8], [19.5, 13.8], [19.5, 14.6], [17.0, 14.6]]
  - [[19.0, 9.5], [19.8, 9.5], [19.8, 12.0], [19.0, 12.0]]
columns:
  - {centre: [10.0, 5.0], radius: 0.2}      # in the smoke room
  - {centre: [15.0, 11.5], radius: 0.25}    # in N3
arcs:
  - {centre: [20, 0], radius: 1.5, from_deg: 90, to_deg: 180}   # rounded corner in R3
smoke:
  - {polygon: [[6, 0], [14, 0], [14, 6.5], [6, 6.5]], sigma: 2.0}
waypoints:
  - [8.0, 7.5]
  - [8.0, 3.5]
  - [12.0, 3.5]
  - [12.0, 7.5]
  - [17.0, 7.5]
  - [17.0, 4.8]
  - [17.0, 7.5]
  - [12.0, 7.5]
  - [12.0, 11.5]
  - [8.5, 11.5]
  - [8.5, 7.5]
  - [3.5, 7.5]
