# The paper's 20-agent simulation flown whole (make demo): config/paper_sim.yaml, the
# paper's run, with an exit area past the finishing line (x = 35), where every agent parks
# instead of flying on into open space (in paper_sim.yaml they overlap there).
# The paper's 20-agent simulation (Gao, Bai, Quan), recovered from the authors' MATLAB
# (QuadrangleMain.m): section centres (x, y, heading) (-5, 2, 0), (5, 2, 0),
# (15, -3, -pi/18), (25, 4, pi/18), (35, 2, 0) with half-widths 3, 4, 3, 5, 3;
# left = centre + d (cos(h + pi/2), sin(h + pi/2)), right = centre + d (cos(h - pi/2), ...).
# Q_1 is a trapezoid. Start grid 4 x 5 with spacing 1.05 m (just over 2 r_s = 1 m, so that
# Assumption 1 holds strictly). One speed group per column; the 3.0 m/s group is the last
# column (x = 0), the 0.9 m/s group leads.
tube:
  frame_id: world
  left:  [[-5.0, 5.0], [5.0, 6.0], [15.520945, -0.045577], [24.131759, 8.924039], [35.0, 5.0]]
  right: [[-5.0, -1.0], [5.0, -2.0], [14.479055, -5.954423], [25.868241, -0.924039], [35.0, -1.0]]
agents:
  safety_radius: 0.5
  avoidance_radius: 0.8
  positions: [[0.0, -0.1], [0.0, 0.95], [0.0, 2.0], [0.0, 3.05], [0.0, 4.1],
              [1.05, -0.1], [1.05, 0.95], [1.05, 2.0], [1.05, 3.05], [1.05, 4.1],
              [2.1, -0.1], [2.1, 0.95], [2.1, 2.0], [2.1, 3.05], [2.1, 4.1],
              [3.15, -0.1], [3.15, 0.95], [3.15, 2.0], [3.15, 3.05], [3.15, 4.1]]
  max_speed: [3.0, 3.0, 3.0, 3.0, 3.0, 2.3, 2.3, 2.3, 2.3, 2.3,
              1.6, 1.6, 1.6, 1.6, 1.6, 0.9, 0.9, 0.9, 0.9, 0.9]
controller: {k2: 1.0, k3: 1.0, eps_m: 1.0e-6, eps_s: 1.0e-6, eps_t: 1.0e-6}
sim: {dt: 0.001, duration: 80.0}
# Past the finishing line: a trapezoid 7 m deep that widens from the line's 6 m to 13.5 m,
# 22 slots 2 r_a = 1.6 m apart.
exit:
  polygon: [[35.0, 5.0], [35.0, -1.0], [42.0, -4.5], [42.0, 8.5]]
