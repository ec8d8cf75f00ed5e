"""Scenario files: the shipped ones load; every bad input is a one-line ScenarioError."""

import re
import textwrap

import numpy as np
import pytest

from vtube_msgs_py.scenario import ScenarioError, load_scenario, load_tube

GOOD = """
tube:
  left:  [[0, 2], [6, 2]]
  right: [[0, -2], [6, -2]]
agents:
  safety_radius: 0.3
  avoidance_radius: 0.6
  positions: [[1, 0], [1, 1]]
  max_speed: 1.0
"""


def _write(tmp_path, text):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(text))
    return path


def test_paper_scenarios_load():
    sim = load_scenario("config/paper_sim.yaml")
    assert sim.n_agents == 20 and sim.names[0] == "agent_0" and sim.names[-1] == "agent_19"
    assert sorted(set(sim.max_speeds)) == [0.9, 1.6, 2.3, 3.0]
    assert np.all(sim.max_speeds[sim.positions[:, 0] == 0.0] == 3.0)
    assert sim.tube.n_quads == 4 and sim.tube.bottom_trapezoid(1) is None
    lab = load_scenario("config/paper_lab.yaml")
    assert lab.n_agents == 4 and lab.safety_radius == 0.2 and lab.avoidance_radius == 0.4
    assert lab.tube.n_quads == 4 and lab.tube.bottom_trapezoid(1) is None
    assert np.all(lab.max_speeds == 0.4) and lab.duration == 40.0


def test_defaults(tmp_path):
    s = load_scenario(_write(tmp_path, GOOD))
    assert s.dt == 0.001 and s.duration == 60.0 and s.controller == {}
    assert s.names == ("agent_0", "agent_1") and s.tube.frame_id == "world"
    assert s.law == "modified" and s.sim.ideal
    assert s.agent.latency_bound == 0.0 and s.agent.response_time == 0.0


def test_loop_and_what_agents_are_told(tmp_path):
    text = GOOD.replace("max_speed: 1.0", "max_speed: 1.0\n  latency_bound: 0.03\n"
                        "  response_time: 0.25")
    text += ("sim: {control_rate: 50, mocap_rate: 120, latency: 0.03, noise_std: 0.005,\n"
             "      dropout: 0.1, response_time: 0.25, start_spread: 1.0, seed: 7}\n")
    s = load_scenario(_write(tmp_path, text))
    assert (s.agent.latency_bound, s.agent.response_time) == (0.03, 0.25)
    assert (s.sim.control_rate, s.sim.mocap_rate, s.sim.latency, s.sim.noise_std) == \
        (50.0, 120.0, 0.03, 0.005)
    assert (s.sim.dropout, s.sim.response_time, s.sim.start_spread, s.sim.seed) == \
        (0.1, 0.25, 1.0, 7)
    assert not s.sim.ideal
    bad = text.replace("latency_bound: 0.03", "latency_bound: -1")
    with pytest.raises(ScenarioError, match="agents.latency_bound: must be finite and >= 0"):
        load_scenario(_write(tmp_path, bad))


SECTIONS = """
tube:
  sections:
    - {centre: [0, 0], heading: 0.0, half_width: 2}
    - {centre: [6, 1], heading: 0.3, half_width: 2.5}
agents:
  safety_radius: 0.3
  avoidance_radius: 0.6
  positions: [[1, 0]]
  max_speed: 1.0
"""


def test_sections_form_is_the_vertex_form(tmp_path):
    s = load_scenario(_write(tmp_path, SECTIONS))
    c, h = np.cos(0.3), np.sin(0.3)
    # left = centre + w (cos(h + pi/2), sin(h + pi/2)) = centre + w (-sin h, cos h).
    np.testing.assert_allclose(s.tube.left, [[0, 2], [6 - 2.5 * h, 1 + 2.5 * c]])
    np.testing.assert_allclose(s.tube.right, [[0, -2], [6 + 2.5 * h, 1 - 2.5 * c]])
    # The authors' form of the paper's tube gives the vertices of config/paper_sim.yaml.
    vertex = load_scenario("config/paper_sim.yaml").tube
    sections = load_tube("config/paper_sim_sections.yaml")
    np.testing.assert_allclose(sections.left, vertex.left, atol=1e-6)
    np.testing.assert_allclose(sections.right, vertex.right, atol=1e-6)


@pytest.mark.parametrize("edit, message", [
    (("half_width: 2.5", "half_width: -1"), "tube.sections[1].half_width: must be finite and > 0"),
    (("heading: 0.3", "heading: east"), "tube.sections[1].heading: must be a number"),
    (("centre: [6, 1]", "centre: [6]"), "tube.sections[1].centre: expected"),
    (("heading: 0.3, ", ""), "tube.sections[1]: missing key 'heading'"),
    (("    - {centre: [6, 1], heading: 0.3, half_width: 2.5}\n", ""),
     "tube.sections: needs a list of at least two sections"),
])
def test_bad_sections(tmp_path, edit, message):
    text = SECTIONS.replace(*edit)
    assert text != SECTIONS
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, text))
    assert message in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("edit, message", [
    (("max_speed: 1.0", "max_speed: [1.0]"), "agents.max_speed: 1 speeds for 2 agents"),
    (("max_speed: 1.0", "max_speed: -1"), "agents.max_speed: must be finite and > 0, got -1"),
    (("max_speed: 1.0", "max_speed: fast"), "agents.max_speed: must be a number, got 'fast'"),
    (("avoidance_radius: 0.6", "avoidance_radius: 0.3"), "must be greater than safety_radius"),
    (("[1, 1]]", "[1, 0.5]]"), "agents agent_0 and agent_1: safety discs overlap, distance 0.5"),
    (("[1, 1]]", "[1, 1.8]]"), "agents.positions[1] (agent_1) at (1, 1.8) is too close"),
    (("[1, 1]]", "[1, 3]]"), "agents.positions[1] (agent_1) at (1, 3) is outside the tube"),
    (("[1, 1]]", "[7, 0]]"), "is outside the tube"),
    (("max_speed: 1.0", "max_speed: 1.0\n  colour: red"), "agents: unknown key 'colour'"),
    (("  max_speed: 1.0", ""), "agents: missing key 'max_speed'"),
    (("right: [[0, -2], [6, -2]]", "right: [[0, -2], [6, 2]]"), "section 1: zero width"),
    (("left:  [[0, 2], [6, 2]]", "left:  [[0, 2]]"), "tube.left: needs at least two"),
])
def test_bad_scenarios(tmp_path, edit, message):
    text = GOOD.replace(*edit)
    assert text != GOOD
    with pytest.raises(ScenarioError) as err:
        load_scenario(_write(tmp_path, text))
    assert message in str(err.value)
    assert "\n" not in str(err.value) and str(tmp_path) in str(err.value)


@pytest.mark.parametrize("extra, message", [
    # Unknown law settings ('gain') are the law's to refuse: test_laws.py.
    ("controller: {k2: one}", "controller.k2: must be a number, got 'one'"),
    ("controller: {law: 3}", "controller.law: must be the name of a control law, got 3"),
    ("sim: {control_rate: -50}", "sim.control_rate: must be finite and > 0, got -50"),
    ("sim: {dropout: 1.5}", "sim.dropout: must be <= 0.99, got 1.5"),
    ("sim: {seed: 1.5}", "sim.seed: must be an integer, got 1.5"),
    ("sim: {dt: 0}", "sim.dt: must be finite and > 0, got 0"),
    ("sim: {steps: 10}", "sim: unknown key 'steps'"),
    ("extra: 1", "scenario: unknown key 'extra'"),
    ("faults: {agent: agent_0}", "faults: expected a list"),
    ("faults: [{agent: agent_9, at: 1}]", "faults[0].agent: no agent named 'agent_9'"),
    ("faults: [{agent: agent_0}]", "faults[0]: missing key 'at'"),
    ("faults: [{agent: agent_0, at: -1}]", "faults[0].at: must be >= 0, got -1"),
    ("faults: [{agent: agent_0, at: 1, for: 0}]", "faults[0].for: must be finite and > 0"),
    ("faults: [{agent: agent_0, at: 1, kind: x}]", "faults[0]: unknown key 'kind'"),
])
def test_bad_optional_sections(tmp_path, extra, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(_write(tmp_path, GOOD + extra + "\n"))


def test_faults(tmp_path):
    s = load_scenario(_write(tmp_path, GOOD + "faults: [{agent: agent_1, at: 2.5},\n"
                             "  {agent: agent_0, at: 1, for: 2}]\n"))
    dead, link = s.faults
    assert (dead.agent, dead.at, dead.duration) == ("agent_1", 2.5, None)
    assert not dead.down(2.4) and dead.down(2.5) and dead.down(1e6)
    assert not link.down(0.9) and link.down(1.0) and link.down(2.9) and not link.down(3.0)
    assert load_scenario(_write(tmp_path, GOOD)).faults == ()


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.yaml")
    with pytest.raises(ScenarioError, match="not valid YAML at line"):
        load_scenario(_write(tmp_path, "tube: [\n"))
    with pytest.raises(ScenarioError, match="scenario: expected a mapping"):
        load_scenario(_write(tmp_path, "- 1\n"))


def test_load_tube_accepts_a_bare_tube_file(tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text("left: [[0, 1], [3, 1]]\nright: [[0, -1], [3, -1]]\nframe_id: map\n")
    tube = load_tube(path)
    assert tube.frame_id == "map" and tube.n_quads == 1
    assert load_tube("config/paper_sim.yaml").n_quads == 4
