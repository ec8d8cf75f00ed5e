"""ament_python package vtube_bringup; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_bringup"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "pyyaml", "rosbags", "foxglove-sdk",
                      "vtube_msgs_py", "vtube_agent", "vtube_analysis", "vtube_sim"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube bringup: the launcher and the recorder",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-launch = vtube_bringup.launch:main",
            "vtube-record = vtube_bringup.recorder:main",
            "vtube-ctl = vtube_bringup.ctl:main",
            "vtube-foxglove = vtube_bringup.foxglove_bridge:main",
            "vtube-discovery-server = vtube_bringup.discovery:main",
        ],
    },
)
