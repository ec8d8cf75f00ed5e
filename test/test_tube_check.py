"""vtube-tube: the margins it prints against hand computations, the vertex form it writes,
its figure, and its errors."""

import subprocess
import sys

import numpy as np
import pytest

from vtube_msgs_py.scenario import load_tube

SECTIONS = """
tube:
  sections:
    - {centre: [0, 0], heading: 0.0, half_width: 2.0}
    - {centre: [8, 0], heading: 0.0, half_width: 2.0}
    - {centre: [14, 4], heading: 0.7853981633974483, half_width: 2.5}
agents:
  safety_radius: 0.3
  avoidance_radius: 0.6
  positions: [[1, 0], [1, 1], [2, -1]]
  max_speed: 1.0
"""


def _run(*args):
    return subprocess.run([sys.executable, "-m", "vtube_analysis.tube_check", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_margins_vertex_form_and_figure(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(SECTIONS)
    res = _run(scenario, "--out", tmp_path / "out")
    assert res.returncode == 0, res.stderr
    rows = {int(line.split()[0]): line.split() for line in res.stdout.splitlines()
            if line.strip()[:1].isdigit()}
    # Q1 is a rectangle 4 m wide: r'_s = r_s = 0.3, r_t = 2, margin 1.7 (Q2 next to it
    # asks no more: its legs against t_c,2 need 0.3 / cos(theta), see Proposition 1).
    q1 = rows[1]
    assert float(q1[1]) == pytest.approx(0.3, abs=1e-3)
    assert float(q1[3]) == pytest.approx(2.0, abs=1e-3)
    tube = load_tube(tmp_path / "out" / "tube.yaml")
    from_sections = load_tube(scenario)
    np.testing.assert_allclose(tube.left, from_sections.left, atol=1e-9)
    np.testing.assert_allclose(tube.right, from_sections.right, atol=1e-9)
    c = from_sections.clearance(0.3)
    assert float(rows[2][1]) == pytest.approx(c[1].revised_radius, abs=1e-3)
    assert float(rows[2][4]) == pytest.approx(c[1].margin, abs=1e-3)
    assert float(q1[4]) == pytest.approx(2.0 - max(0.3, c[1].revised_radius), abs=1e-3)
    png = (tmp_path / "out" / "tube.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    assert "suits these agents" in res.stdout


def test_a_tube_too_narrow_is_reported(tmp_path):
    scenario = tmp_path / "s.yaml"
    # r_a just above r_s: the turn's slanted legs need a revised radius above r_a.
    scenario.write_text(SECTIONS.replace("avoidance_radius: 0.6", "avoidance_radius: 0.31"))
    res = _run(scenario, "--out", tmp_path / "out")
    assert res.returncode == 1
    assert "does not suit these agents: quadrangle 2: revised safety radius" in res.stderr
    assert (tmp_path / "out" / "tube.png").exists(), "the figure is still drawn, to see why"


def test_bad_input_is_one_line(tmp_path):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(SECTIONS.replace("half_width: 2.5", "half_width: -2"))
    res = _run(scenario, "--out", tmp_path / "out")
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "tube.sections[2].half_width" in lines[0]
