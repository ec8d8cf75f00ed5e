"""ament_python package vtube_planning; also installs with pip (no ROS needed)."""

from setuptools import setup

PACKAGE = "vtube_planning"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "pillow", "vtube_msgs_py"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube planning: tubes and exit areas from occupancy maps",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-plan = vtube_planning.planner:main",
        ],
    },
)
