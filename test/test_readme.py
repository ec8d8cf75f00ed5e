"""The README's parameter tables are generated from the settings dataclasses (declared once):
this test fails when one is out of date. ``python test/test_readme.py --write`` rewrites
them in place."""

import re
import sys
from pathlib import Path

from vtube_agent.laws.paper import PaperSettings
from vtube_agent.neighbours.pose_array import PoseArraySettings
from vtube_agent.neighbours.pose_topics import PoseTopicsSettings
from vtube_agent.node import AgentNodeParams
from vtube_baselines.laws import CbfSettings, OrcaSettings
from vtube_bringup.foxglove_bridge import FoxgloveParams
from vtube_bringup.recorder import RecorderParams
from vtube_msgs_py.settings import AgentSettings, LoopSettings, table
from vtube_sim.sim_node import SimParams
from vtube_tube_server.node import TubeServerParams

README = Path(__file__).resolve().parents[1] / "README.md"
TABLES = {cls.__name__: cls for cls in (
    AgentNodeParams, AgentSettings, PaperSettings, CbfSettings, OrcaSettings,
    PoseArraySettings, PoseTopicsSettings, LoopSettings, SimParams, TubeServerParams,
    RecorderParams, FoxgloveParams)}
BLOCK = re.compile(r"<!-- table: (\w+) -->\n(.*?)<!-- end table -->\n", re.S)


def rendered(text: str) -> str:
    return BLOCK.sub(lambda m: f"<!-- table: {m[1]} -->\n{table(TABLES[m[1]])}\n"
                     f"<!-- end table -->\n", text)


def test_readme_tables_are_generated_from_the_settings():
    text = README.read_text()
    assert set(BLOCK.findall(text) and [m[0] for m in BLOCK.findall(text)]) == set(TABLES)
    assert text == rendered(text), "run: python test/test_readme.py --write"


if __name__ == "__main__" and "--write" in sys.argv:
    README.write_text(rendered(README.read_text()))
