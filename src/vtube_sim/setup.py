"""ament_python package vtube_sim; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_sim"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=['setuptools', 'numpy', 'scipy', 'rosbags', 'matplotlib', 'tqdm'],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube simulation: sim node, batch simulator, recorder, launcher, reports",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-batch = vtube_sim.batch:main",
            "vtube-report = vtube_sim.report:main",
            "vtube-sim = vtube_sim.sim_node:main",
            "vtube-record = vtube_sim.recorder:main",
            "vtube-launch = vtube_sim.launch:main",
            "vtube-bench = vtube_sim.bench:main",
        ],
    },
)
