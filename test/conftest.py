"""Test session set-up: an isolated ROS domain with localhost-only discovery, chosen before
any test initialises rclpy, so runs never see each other or the network; and the agents'
compiled kernels built once, so that no test's first step waits on the compiler (on a
fresh clone numba's cache is empty). Under pytest-xdist each worker picks its domains from a
range of its own."""

import os

import pytest

from vtube_agent.hosting import warm_up
from vtube_bringup.environment import pick_domain_id

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# Test workers (pytest-xdist, `make test`) at once: each picks domains from its own range.
_worker = os.environ.get("PYTEST_XDIST_WORKER", "")
if _worker.startswith("gw") and _worker[2:].isdigit():
    _k, _n = int(_worker[2:]), max(int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")), 1)
    _size = 100 // _n
    os.environ["VTUBE_DOMAIN_IDS"] = f"{1 + _k * _size}-{(_k + 1) * _size}"
os.environ["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
# Always picked, never inherited: pytest-xdist's controller imports this file first and its
# workers inherit its environment, so with a default here both workers' in-process nodes
# shared the controller's domain and heard each other (one test's tube or commands in
# another's flight).
os.environ["ROS_DOMAIN_ID"] = str(pick_domain_id())


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels():
    for law in ("modified", "panel"):
        warm_up(law)
