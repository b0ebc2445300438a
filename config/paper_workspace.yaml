name: paper_synthetic
robot_radius: 0.0            # obstacles grown, outer boundary shrunk by this
boundary: [[0, 0], [5, 0], [5, 5], [0, 5]]
obstacles:
  - [[0.0, 2.35], [1.9, 2.35], [1.9, 2.65], [0.0, 2.65]]
  - [[2.4, 1.6], [3.2, 1.6], [3.2, 2.9], [2.4, 2.9]]
waypoints:
  - {id: 1, center: [4.0, 1.0], size: [0.4, 0.4]}   # S_i: rectangle around center
  - {id: 2, center: [1.0, 1.0], size: [0.4, 0.4]}
  - {id: 3, center: [1.0, 4.0], size: [0.4, 0.4]}
  - {id: 4, center: [4.0, 4.0], size: [0.4, 0.4]}
cost: {alpha: 0.5, beta: 0.5}
training: {}                 # optional overrides of the trainer's documented defaults
