"""ament_python package vtube_baselines; also installs with pip (an optional extra: the
comparison laws and their solvers)."""

from setuptools import setup

PACKAGE = "vtube_baselines"

setup(
    name=PACKAGE,
    version="0.2.0",
    packages=[PACKAGE],
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + PACKAGE]),
        ("share/" + PACKAGE, ["package.xml"]),
    ],
    # pyrvo declares ir-sim, a simulator the binding does not need: the Makefile installs
    # pyrvo and these packages with --no-deps (requirements.txt holds every dependency).
    install_requires=["setuptools", "numpy", "quadprog", "pyrvo", "vtube_agent",
                      "vtube_msgs_py"],
    zip_safe=True,
    maintainer="vtube developers",
    maintainer_email="dev@vtube.local",
    description="vtube baselines: decentralised CBF-QP (quadprog) and ORCA (pyrvo) laws",
    license="Apache-2.0",
    entry_points={
        "vtube.laws": [
            "cbf = vtube_baselines.laws:CbfLaw",
            "orca = vtube_baselines.laws:OrcaLaw",
        ],
    },
)
