"""ament_python package vtube_agent; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_agent"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "numba", "vtube_msgs_py"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube agent: the distributed swarm controller and its rclpy node",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-agent = vtube_agent.node:main",
            "vtube-agent-container = vtube_agent.container:main",
        ],
    },
)
