# Office floor plan of issue 10: 12 m x 8 m, rectangles only, robot_radius 0 (a point
# robot, or one whose size is already in the walls). Two 0.2 m partition walls touch
# the outer wall and leave a 1 m passage at their far end, so the three rooms form a
# serpentine; a table, a pillar and a cabinet (against the outer wall) stand in them.
# No training overrides: the map suite (ahpf_nav_ros/core/map_suite.py) judges the
# trainer's defaults on it.
name: office
robot_radius: 0.0
boundary: [[0.0, 0.0], [12.0, 0.0], [12.0, 8.0], [0.0, 8.0]]
obstacles:
  - [[4.0, 0.0], [4.2, 0.0], [4.2, 7.0], [4.0, 7.0]]      # partition wall, passage at the top
  - [[8.0, 1.0], [8.2, 1.0], [8.2, 8.0], [8.0, 8.0]]      # partition wall, passage at the bottom
  - [[1.2, 3.0], [2.8, 3.0], [2.8, 3.8], [1.2, 3.8]]      # table
  - [[5.9, 3.8], [6.3, 3.8], [6.3, 4.2], [5.9, 4.2]]      # pillar
  - [[11.4, 5.0], [12.0, 5.0], [12.0, 6.2], [11.4, 6.2]]  # cabinet against the outer wall
waypoints:
  - {id: 1, center: [1.0, 1.0], size: [0.4, 0.4]}         # room 1, by the door side
  - {id: 2, center: [2.0, 6.5], size: [0.4, 0.4]}         # room 1, behind the table
  - {id: 3, center: [6.1, 1.2], size: [0.4, 0.4]}         # room 2, bottom
  - {id: 4, center: [6.1, 6.8], size: [0.4, 0.4]}         # room 2, top
  - {id: 5, center: [10.0, 2.0], size: [0.4, 0.4]}        # room 3, bottom
  - {id: 6, center: [10.5, 7.0], size: [0.4, 0.4]}        # room 3, top
cost: {alpha: 0.5, beta: 0.5}
