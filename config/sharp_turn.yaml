# Benchmark tube 'sharp_turn' (vtube-bench): 12 agents, r_s 0.4 m, r_a 0.7 m, speeds 1.0/1.5/2.0 m/s.
tube:
  frame_id: world
  left:
  - [-4.0, 3.0]
  - [6.0, 3.0]
  - [6.7019, 3.9284]
  - [7.0, 8.0]
  - [7.0, 16.0]
  right:
  - [-4.0, -3.0]
  - [6.0, -3.0]
  - [11.2981, 0.0716]
  - [13.0, 8.0]
  - [13.0, 16.0]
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
# Past the finishing line every agent parks in the exit area (three rows of four slots, 2 r_a
# apart) and comes to rest: the whole flight is judged, not only the tube.
exit:
  polygon: [[7.0, 16.0], [13.0, 16.0], [13.0, 20.2], [7.0, 20.2]]
