"""ament_python package vtube_msgs_py; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_msgs_py"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "numba", "pyyaml"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube interface: the tube model, scenario files and settings schemas, "
                "topics, QoS, node glue and conversions to common_interfaces messages",
    license="Apache-2.0",
)
