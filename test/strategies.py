"""Hypothesis strategies shared by the property tests."""

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from vtube_msgs_py.tube import Tube, TubeError


@st.composite
def tubes_and_agents(draw):
    n = draw(st.integers(1, 4))
    x, y, heading = 0.0, 0.0, 0.0
    centres = [(x, y, heading)]
    for _ in range(n):
        step = draw(st.floats(4.0, 10.0))
        turn = draw(st.floats(-0.5, 0.5))
        x, y = x + step * np.cos(heading + turn / 2), y + step * np.sin(heading + turn / 2)
        heading += turn
        centres.append((x, y, heading))
    widths = [draw(st.floats(1.5, 3.5)) for _ in centres]
    left = [(cx - w * np.sin(h), cy + w * np.cos(h)) for (cx, cy, h), w in zip(centres, widths,
                                                                                 strict=True)]
    right = [(cx + w * np.sin(h), cy - w * np.cos(h)) for (cx, cy, h), w in zip(centres, widths,
                                                                                  strict=True)]
    try:
        tube = Tube(left, right)
        tube.check_clearance(0.3, 0.6)
    except TubeError:
        assume(False)
    m = draw(st.integers(1, 12))
    seeds = draw(st.lists(st.tuples(st.floats(0, 1), st.floats(0.15, 0.85)), min_size=m,
                          max_size=m))
    q = draw(st.integers(1, tube.n_quads))
    quad = tube.quadrangle(q)
    pts = [quad[0] + a * (quad[3] - quad[0]) + b * ((quad[1] + a * (quad[2] - quad[1]))
                                                     - (quad[0] + a * (quad[3] - quad[0])))
           for a, b in seeds]
    pts = np.array(pts)
    speeds = np.array(draw(st.lists(st.floats(0.2, 3.0), min_size=m, max_size=m)))
    return tube, pts, speeds
