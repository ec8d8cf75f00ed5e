"""ament_python package vtube_analysis; also installs with pip (no ROS needed)."""

from setuptools import setup

PACKAGE = "vtube_analysis"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "rosbags", "mcap",
                      "matplotlib", "vtube_msgs_py", "vtube_planning"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube analysis: rosbag2 I/O, run metrics, reports, figures, vtube-plan",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-report = vtube_analysis.report:main",
            "vtube-tube = vtube_analysis.tube_check:main",
            "vtube-bag = vtube_analysis.bag_tool:main",
            "vtube-plan = vtube_analysis.plan_cli:main",
        ],
    },
)
