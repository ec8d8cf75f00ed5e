# The lab of paper_lab.yaml, flown whole: four Tello quadcopters under OptiTrack,
# r_s = 0.2 m, r_a = 0.4 m, v_m = 0.4 m/s, four quadrangles (the first a trapezoid).
# The back row starts r_a = 0.4 m ahead of the start line (the entry is a wall).
# section centres (x, y, heading) (-2.5, 0, 0), (-1, 0, 0), (0.4, 0.35, 20 deg),
# (1.7, 0.35, -15 deg), (3, 0, 0) with half-widths 0.9, 0.8, 0.85, 0.8, 0.9 m.
tube:
  frame_id: world
  left:  [[-2.5, 0.9], [-1.0, 0.8], [0.109283, 1.148739], [1.907055, 1.122741], [3.0, 0.9]]
  right: [[-2.5, -0.9], [-1.0, -0.8], [0.690717, -0.448739], [1.492945, -0.422741], [3.0, -0.9]]
agents:
  safety_radius: 0.2
  avoidance_radius: 0.4
  positions: [[-1.6, 0.3], [-1.6, -0.3], [-2.1, 0.3], [-2.1, -0.3]]
  max_speed: 0.4
controller: {k2: 1.0, k3: 1.0, eps_m: 1.0e-6, eps_s: 1.0e-6, eps_t: 1.0e-6}
# Past the finishing line (x = 3) the drones park in an exit area 1.6 m deep, as wide as
# the line: two rows of two slots, 2 r_a apart (the flight area is then 7.5 m x 3 m), and
# come to rest there (on_arrival: park, the default where there is an exit area).
exit:
  polygon: [[3.0, 0.9], [3.0, -0.9], [4.6, -0.9], [4.6, 0.9]]
sim: {dt: 0.001, duration: 40.0}
