# Benchmark tube 'slow_crowd' (vtube-campaign): a 7 m wide straight tube with 12
# agents, r_s 0.35 m, r_a 0.7 m, and one slow agent (0.4 m/s, a drone with a weak battery)
# in front of the others (1.2 m/s), one of them right behind it on the centre line and the
# rest placed symmetrically about it. With the paper's law the one behind trails the slow
# one through the whole tube (an exact equilibrium only noise escapes); vtube's law passes
# it (docs/throughput.md). Past the finishing line everyone parks in the exit area.
tube:
  frame_id: world
  left:
  - [-2.0, 3.5]
  - [26.0, 3.5]
  right:
  - [-2.0, -3.5]
  - [26.0, -3.5]
agents:
  safety_radius: 0.35
  avoidance_radius: 0.7
  positions:
  - [6.0, 0.0]
  - [4.8, 0.0]
  - [4.8, 1.5]
  - [4.8, -1.5]
  - [3.4, 0.75]
  - [3.4, -0.75]
  - [3.4, 2.25]
  - [3.4, -2.25]
  - [2.0, 0.0]
  - [2.0, 1.5]
  - [2.0, -1.5]
  - [0.6, 0.0]
  max_speed: [0.4, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2, 1.2]
sim: {dt: 0.001, duration: 120.0}
exit:
  polygon: [[26.0, 3.5], [26.0, -3.5], [33.0, -3.5], [33.0, 3.5]]
