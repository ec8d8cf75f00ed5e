"""The documentation stays true: the parameter tables (in ``docs/parameters.md``, or wherever
a ``<!-- table: Name -->`` block stands in the README or ``docs/``) are generated from the
settings dataclasses (declared once), and every link of the README resolves, to a file of
the repository and, with ``#anchor``, to one of its headings. ``python test/test_readme.py
--write`` rewrites the tables in place."""

import re
import sys
from pathlib import Path

from vtube_agent.laws.paper import PaperSettings
from vtube_agent.laws.vtube import VtubeSettings
from vtube_agent.neighbours.pose_array import PoseArraySettings
from vtube_agent.neighbours.pose_topics import PoseTopicsSettings
from vtube_agent.node import AgentNodeParams
from vtube_baselines.laws import CbfSettings, OrcaSettings
from vtube_bringup.foxglove_bridge import FoxgloveParams
from vtube_bringup.recorder import RecorderParams
from vtube_msgs_py.settings import AgentSettings, LoopSettings, table
from vtube_sim.sim_node import SimParams
from vtube_tube_server.node import TubeServerParams

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = [README, *sorted((ROOT / "docs").glob("*.md"))]
TABLES = {cls.__name__: cls for cls in (
    AgentNodeParams, AgentSettings, PaperSettings, VtubeSettings, CbfSettings, OrcaSettings,
    PoseArraySettings, PoseTopicsSettings, LoopSettings, SimParams, TubeServerParams,
    RecorderParams, FoxgloveParams)}
BLOCK = re.compile(r"<!-- table: (\w+) -->\n(.*?)<!-- end table -->\n", re.S)
LINK = re.compile(r"\]\(([^)\s]+)\)")


def rendered(text: str) -> str:
    return BLOCK.sub(lambda m: f"<!-- table: {m[1]} -->\n{table(TABLES[m[1]])}\n"
                     f"<!-- end table -->\n", text)


def anchors(path: Path) -> set:
    """GitHub's heading anchors of a Markdown file."""
    out = set()
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", title)))
    return out


def test_parameter_tables_are_generated_from_the_settings():
    found = [name for path in DOCS for name, _ in BLOCK.findall(path.read_text())]
    assert sorted(found) == sorted(TABLES), "every settings table exactly once"
    for path in DOCS:
        text = path.read_text()
        assert text == rendered(text), f"{path.name}: run: python test/test_readme.py --write"


def test_every_link_of_the_readme_and_docs_resolves():
    for path in DOCS:
        for target in LINK.findall(path.read_text()):
            if target.startswith(("http://", "https://")):
                continue
            file, _, anchor = target.partition("#")
            dest = (path.parent / file).resolve() if file else path
            assert dest.exists(), f"{path.name}: link to {target}: no such file"
            if anchor:
                assert anchor in anchors(dest), f"{path.name}: link to {target}: no heading"


def test_the_readme_is_a_front_door():
    """What vtube does, the two commands, the architecture and how to fly, in a page a
    newcomer reads in ten minutes; the depth lives in docs/."""
    text = README.read_text()
    for heading in ("## Two commands", "## Architecture", "### Where to change what",
                    "## Topics", "## Running a scenario", "## Running a real lab",
                    "## Flying real drones", "## Headline figures"):
        assert heading in text
    assert len(text.splitlines()) <= 300


if __name__ == "__main__" and "--write" in sys.argv:
    for doc in DOCS:
        doc.write_text(rendered(doc.read_text()))


def test_the_readme_scenario_example_is_a_valid_scenario():
    import yaml

    from vtube_msgs_py.scenario import scenario_from_dict

    text = README.read_text()
    block = text[text.index("## Running a scenario"):]
    block = block[block.index("```yaml") + len("```yaml"):]
    scenario = scenario_from_dict(yaml.safe_load(block[:block.index("```")]), "README")
    assert scenario.on_arrival == "park" and len(scenario.exit_area.slots) >= scenario.n_agents
