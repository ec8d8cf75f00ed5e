# Benchmark tube 'crowd' (vtube-campaign): the neck tube of config/neck.yaml with 24 agents
# packed 0.85 m apart (2 r_s = 0.8 m), r_s 0.4 m, r_a 0.7 m, the fastest (2.5 m/s) at the
# back and the slowest (1.0 m/s) in front, as in the paper's scenario: dense traffic that
# must overtake through a 2.4 m wide neck. Q_1 reaches 4.5 m behind the pack, room for the
# ones pushed back by the crowd.
tube:
  frame_id: world
  left:
  - [-8.0, 3.5]
  - [6.0, 3.5]
  - [11.0, 1.2]
  - [14.0, 1.2]
  - [19.0, 3.5]
  - [28.0, 3.5]
  right:
  - [-8.0, -3.5]
  - [6.0, -3.5]
  - [11.0, -1.2]
  - [14.0, -1.2]
  - [19.0, -3.5]
  - [28.0, -3.5]
agents:
  safety_radius: 0.4
  avoidance_radius: 0.7
  positions:
  - [-3.5, -2.125]
  - [-3.5, -1.275]
  - [-3.5, -0.425]
  - [-3.5, 0.425]
  - [-3.5, 1.275]
  - [-3.5, 2.125]
  - [-2.65, -2.125]
  - [-2.65, -1.275]
  - [-2.65, -0.425]
  - [-2.65, 0.425]
  - [-2.65, 1.275]
  - [-2.65, 2.125]
  - [-1.8, -2.125]
  - [-1.8, -1.275]
  - [-1.8, -0.425]
  - [-1.8, 0.425]
  - [-1.8, 1.275]
  - [-1.8, 2.125]
  - [-0.95, -2.125]
  - [-0.95, -1.275]
  - [-0.95, -0.425]
  - [-0.95, 0.425]
  - [-0.95, 1.275]
  - [-0.95, 2.125]
  max_speed: [2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
sim: {dt: 0.001, duration: 90.0}
# Past the finishing line every agent parks in the exit area (five rows of five slots, 2 r_a
# apart) and comes to rest: the whole flight is judged, not only the tube.
exit:
  polygon: [[28.0, 3.5], [28.0, -3.5], [35.0, -3.5], [35.0, 3.5]]
