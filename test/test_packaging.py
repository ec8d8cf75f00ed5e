"""Each package declares exactly what its code imports: in setup.py (pip) and package.xml
(rosdep, colcon), and imports only point down the layers."""

import ast
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PACKAGES = sorted(p.name for p in SRC.iterdir() if (p / "setup.py").exists())

#: import name: (pip distribution, rosdep key or None where there is none)
THIRD_PARTY = {
    "numpy": ("numpy", "python3-numpy"),
    "scipy": ("scipy", "python3-scipy"),
    "yaml": ("pyyaml", "python3-yaml"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "PIL": ("pillow", "python3-pil"),
    "tqdm": ("tqdm", "python3-tqdm"),
    "numba": ("numba", None),
    "rosbags": ("rosbags", None),
    "mcap": ("mcap", None),
    "quadprog": ("quadprog", None),
    "pyrvo": ("pyrvo", None),
    "foxglove": ("foxglove-sdk", None),
}
#: ROS packages: in package.xml only (pip cannot install them; requirements.txt does).
ROS = {"rclpy", "rcl_interfaces", "builtin_interfaces", "rosgraph_msgs", "std_msgs", "std_srvs",
       "geometry_msgs", "diagnostic_msgs", "visualization_msgs", "nav_msgs", "trajectory_msgs"}
#: Which packages may import which (the layers: imports only point down).
MAY_IMPORT = {
    "vtube_msgs_py": set(),
    "vtube_agent": {"vtube_msgs_py"},
    "vtube_planning": {"vtube_msgs_py"},
    "vtube_tube_server": {"vtube_msgs_py", "vtube_planning"},
    "vtube_analysis": {"vtube_msgs_py", "vtube_planning"},
    "vtube_baselines": {"vtube_msgs_py", "vtube_agent"},
    "vtube_sim": {"vtube_msgs_py", "vtube_agent", "vtube_analysis"},
    "vtube_bringup": {"vtube_msgs_py", "vtube_agent", "vtube_analysis", "vtube_sim"},
}


def _imports(package: str) -> set[str]:
    names = set()
    for path in (SRC / package / package).rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return {n for n in names if n not in sys.stdlib_module_names and n != "__future__"}


def _install_requires(package: str) -> set[str]:
    tree = ast.parse((SRC / package / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "install_requires":
            return {ast.literal_eval(e) for e in node.value.elts} - {"setuptools"}
    return set()


def _exec_depends(package: str) -> set[str]:
    root = ET.parse(SRC / package / "package.xml").getroot()
    return {e.text for e in root.iter("exec_depend")}


def test_the_layout_is_the_seven_packages():
    assert PACKAGES == sorted(MAY_IMPORT)


@pytest.mark.parametrize("package", PACKAGES)
def test_setup_py_declares_exactly_the_imports(package):
    imported = _imports(package)
    unknown = imported - set(THIRD_PARTY) - ROS - set(MAY_IMPORT)
    assert not unknown, f"{package} imports {unknown}: add them to THIRD_PARTY or ROS here"
    needed = {THIRD_PARTY[n][0] for n in imported if n in THIRD_PARTY}
    needed |= {n for n in imported if n in MAY_IMPORT and n != package}
    assert _install_requires(package) == needed


@pytest.mark.parametrize("package", PACKAGES)
def test_package_xml_declares_exactly_the_imports(package):
    imported = _imports(package)
    needed = {THIRD_PARTY[n][1] for n in imported if n in THIRD_PARTY and THIRD_PARTY[n][1]}
    needed |= {n for n in imported if n in ROS}
    needed |= {n for n in imported if n in MAY_IMPORT and n != package}
    declared = _exec_depends(package)
    # The launcher also runs the nodes of the packages it starts (by module name).
    if package == "vtube_bringup":
        declared -= {"vtube_tube_server", "vtube_sim"} - needed
    assert declared == needed


@pytest.mark.parametrize("package", PACKAGES)
def test_imports_only_point_down(package):
    first_party = {n for n in _imports(package) if n in MAY_IMPORT and n != package}
    assert first_party <= MAY_IMPORT[package]


def test_the_analysis_and_the_maths_never_import_rclpy():
    for package in ("vtube_analysis",):
        assert not _imports(package) & ROS
    for module in ("tube", "scenario", "settings", "cdr", "topics"):
        text = (SRC / "vtube_msgs_py/vtube_msgs_py" / f"{module}.py").read_text()
        assert not {n for n in ROS if f"import {n}" in text or f"from {n}" in text}, module
    for module in ("barrier", "vehicle_model", "own_model", "tracker", "guard",
                   "neighbourhood", "agent_core", "laws/__init__", "laws/paper"):
        text = (SRC / "vtube_agent/vtube_agent" / f"{module}.py").read_text()
        assert "rclpy" not in text.split('"""', 2)[-1], module
