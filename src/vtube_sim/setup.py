"""ament_python package vtube_sim; also installs with pip."""

from setuptools import setup

PACKAGE = "vtube_sim"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    install_requires=["setuptools", "numpy", "scipy", "pyyaml", "matplotlib", "tqdm",
                      "vtube_msgs_py", "vtube_agent", "vtube_analysis"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube simulation: vehicle and motion capture models, the sim node, the "
                "batch simulator and the benchmarks",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "vtube-batch = vtube_sim.batch:main",
            "vtube-sim = vtube_sim.sim_node:main",
            "vtube-bench = vtube_sim.bench:main",
            "vtube-campaign = vtube_sim.campaign:main",
        ],
    },
)
