"""The ROS environment of a run: a free ``ROS_DOMAIN_ID`` and the variables every child
process gets (no ROS imports).

Room: process set-up. Nothing here changes this process's own environment; the launcher
hands the returned mapping to its children.
"""

from __future__ import annotations

import os
import random
import socket
import sys

#: Fast DDS's discovery ports of a domain: 7400 + 250 d, unicast from +10, 2 per participant.
_PORT_BASE, _DOMAIN_GAIN, _UNICAST_OFFSET = 7400, 250, 10


def domain_is_free(domain: int) -> bool:
    """Whether no local DDS participant holds the first unicast discovery ports of a domain
    (Fast DDS: 7410 + 250 d + 2 i)."""
    for i in range(4):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", _PORT_BASE + _UNICAST_OFFSET + _DOMAIN_GAIN * domain
                        + 2 * i))
            except OSError:
                return False
    return True


def udp_port_is_free(port: int) -> bool:
    """Whether nobody on this host holds UDP ``port`` on any interface."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return False
    return True


#: Where :func:`pick_domain_id` picks, as ``LOW-HIGH`` (default 1-100): runs that share a
#: machine at once (test workers) pick from ranges of their own.
DOMAIN_IDS_VARIABLE = "VTUBE_DOMAIN_IDS"


def pick_domain_id(rng: random.Random | None = None) -> int:
    """A free ROS_DOMAIN_ID in 1..100 (or ``$VTUBE_DOMAIN_IDS``), tried in random order.

    Raises:
        RuntimeError: none is free, or ``$VTUBE_DOMAIN_IDS`` is not ``LOW-HIGH`` in 0..232.
    """
    text = os.environ.get(DOMAIN_IDS_VARIABLE, "1-100")
    low, _, high = text.partition("-")
    if not (low.isdigit() and high.isdigit() and 0 <= int(low) <= int(high) <= 232):
        raise RuntimeError(f"{DOMAIN_IDS_VARIABLE}: expected LOW-HIGH within 0-232, got "
                           f"{text!r}")
    candidates = list(range(int(low), int(high) + 1))
    (rng or random.Random()).shuffle(candidates)
    for domain in candidates:
        if domain_is_free(domain):
            return domain
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {text}")


def ros_environment(domain: int, discovery_range: str = "LOCALHOST", base=None) -> dict:
    """The children's environment: an isolated domain, the discovery range, Fast DDS,
    unbuffered output, and this interpreter's ``bin`` on the PATH."""
    env = dict(os.environ if base is None else base)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE=discovery_range,
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", PYTHONUNBUFFERED="1")
    bindir = os.path.dirname(sys.executable)
    if bindir not in env.get("PATH", "").split(os.pathsep):
        env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    return env
