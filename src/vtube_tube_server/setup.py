"""ament_python package vtube_tube_server; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_tube_server"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "vtube_msgs_py", "vtube_planning"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube tube server: publishes the latched tube and its markers",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-tube-server = vtube_tube_server.node:main",
        ],
    },
)
