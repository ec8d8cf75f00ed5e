# The paper's simulation tube in the authors' own form (QuadrangleMain.m): cross-section
# centres, headings [rad] and half-widths [m]; the same tube as config/paper_sim.yaml.
tube:
  frame_id: world
  sections:
    - {centre: [-5.0, 2.0], heading: 0.0, half_width: 3.0}
    - {centre: [5.0, 2.0], heading: 0.0, half_width: 4.0}
    - {centre: [15.0, -3.0], heading: -0.17453292519943295, half_width: 3.0}
    - {centre: [25.0, 4.0], heading: 0.17453292519943295, half_width: 5.0}
    - {centre: [35.0, 2.0], heading: 0.0, half_width: 3.0}
