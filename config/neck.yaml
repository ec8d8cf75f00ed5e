# Benchmark tube 'neck' (vtube-bench): 12 agents, r_s 0.4 m, r_a 0.7 m, speeds 1.0/1.5/2.0 m/s.
tube:
  frame_id: world
  left:
  - [-4.0, 3.5]
  - [6.0, 3.5]
  - [11.0, 1.2]
  - [14.0, 1.2]
  - [19.0, 3.5]
  - [28.0, 3.5]
  right:
  - [-4.0, -3.5]
  - [6.0, -3.5]
  - [11.0, -1.2]
  - [14.0, -1.2]
  - [19.0, -3.5]
  - [28.0, -3.5]
agents:
  safety_radius: 0.4
  avoidance_radius: 0.7
  positions:
  - [-2.5, -1.5]
  - [-2.5, -0.5]
  - [-2.5, 0.5]
  - [-2.5, 1.5]
  - [-1.5, -1.5]
  - [-1.5, -0.5]
  - [-1.5, 0.5]
  - [-1.5, 1.5]
  - [-0.5, -1.5]
  - [-0.5, -0.5]
  - [-0.5, 0.5]
  - [-0.5, 1.5]
  max_speed: [1.0, 2.0, 1.5, 1.0, 2.0, 1.5, 1.0, 2.0, 1.5, 1.0, 2.0, 1.5]
sim: {dt: 0.001, duration: 60.0}
# Past the finishing line every agent parks in the exit area (three rows of five slots, 2 r_a
# apart) and comes to rest: the whole flight is judged, not only the tube.
exit:
  polygon: [[28.0, 3.5], [28.0, -3.5], [32.2, -3.5], [32.2, 3.5]]
