"""A virtual lab for the multi-host tests: network namespaces (one per host) joined by veth
pairs to a bridge in a namespace of its own, so nothing touches the host's network. Needs
root. Every namespace, and every process started in one, is removed by :meth:`close`, which
the tests call in ``finally`` (and atexit, for a Ctrl-C)."""

from __future__ import annotations

import atexit
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

SUBNET = "10.77.0"
#: Each host's shared memory lives in a directory of the real /dev/shm (a tmpfs).
SHM_ROOT = Path("/dev/shm/vtube-netlab")
#: The kernel's ARP table is one for every namespace, and its limits (``gc_thresh1..3``,
#: 128 / 512 / 1024 by default) are the machine's: H hosts that all talk to each other need
#: about H^2 entries, so past some 30 hosts the table overflows ("neighbor table
#: overflow!") and sends fail with ENOBUFS (50 stand-in drones' lab carried nothing from
#: the ground host). A lab raises them while it runs, and puts them back.
NEIGH = Path("/proc/sys/net/ipv4/neigh/default")


def _ip(*args, check=True):
    return subprocess.run(["ip", *args], check=check, capture_output=True, text=True)


class NetLab:
    """Hosts on one private LAN (``10.77.0.0/24``; host k has ``10.77.0.(k + 1)``).

    Args:
        hosts: Host names, e.g. ``["ground", "a0", "a1"]``.
        multicast: The LAN carries multicast (DDS's default discovery). Without it, hosts
            have no multicast route and the bridge forwards no multicast, as on the many
            Wi-Fi networks that drop it, so only a discovery server works.
    """

    def __init__(self, hosts: list[str], multicast: bool = True):
        self.tag = f"vt{os.getpid() % 100000}"
        self.bridge = f"{self.tag}-br"
        self.hosts = {h: f"{self.tag}-{h}" for h in hosts}
        self.address = {h: f"{SUBNET}.{k + 1}" for k, h in enumerate(hosts)}
        self.procs: list[subprocess.Popen] = []
        self.multicast = multicast
        self._neigh: dict[str, str] = {}
        atexit.register(self.close)
        try:
            self._raise_neighbour_limits(len(hosts))
            self._build(multicast)
        except subprocess.CalledProcessError as exc:
            self.close()
            raise RuntimeError(f"netlab: {' '.join(exc.cmd)}: {exc.stderr.strip()}") from None

    def _build(self, multicast: bool) -> None:
        _ip("netns", "add", self.bridge)
        self.exec_ip(self.bridge, "link", "add", "br0", "type", "bridge", "mcast_snooping", "0")
        self.exec_ip(self.bridge, "link", "set", "br0", "up")
        for k, (host, ns) in enumerate(self.hosts.items()):
            _ip("netns", "add", ns)
            outer, inner = f"{self.tag}v{k}", f"{self.tag}p{k}"
            _ip("link", "add", outer, "type", "veth", "peer", "name", inner)
            _ip("link", "set", outer, "netns", ns)
            _ip("link", "set", inner, "netns", self.bridge)
            self.exec_ip(self.bridge, "link", "set", inner, "master", "br0", "up")
            if not multicast:
                subprocess.run(["ip", "netns", "exec", self.bridge, "bridge", "link", "set",
                                "dev", inner, "mcast_flood", "off"], check=True,
                               capture_output=True, text=True)
            self.exec_ip(ns, "link", "set", outer, "name", "eth0")
            self.exec_ip(ns, "addr", "add", f"{self.address[host]}/24", "dev", "eth0")
            self.exec_ip(ns, "link", "set", "eth0", "up", "multicast", "on")
            self.exec_ip(ns, "link", "set", "lo", "up")
            if multicast:
                self.exec_ip(ns, "route", "add", "224.0.0.0/4", "dev", "eth0")

    def _raise_neighbour_limits(self, hosts: int) -> None:
        need = 4 * hosts * hosts
        for k, name in enumerate(("gc_thresh1", "gc_thresh2", "gc_thresh3")):
            path = NEIGH / name
            value = path.read_text().strip()
            if int(value) < need << k:
                self._neigh[name] = value
                path.write_text(str(need << k))

    def cut(self, host: str, seconds: float) -> None:
        """Cut ``host`` from the LAN for ``seconds`` (its link down, then up again with its
        routes)."""
        ns = self.hosts[host]
        self.exec_ip(ns, "link", "set", "eth0", "down")
        time.sleep(seconds)
        self.exec_ip(ns, "link", "set", "eth0", "up")
        if self.multicast:
            self.exec_ip(ns, "route", "replace", "224.0.0.0/4", "dev", "eth0")

    @staticmethod
    def exec_ip(ns: str, *args):
        return _ip("-n", ns, *args)

    def _exec(self, host: str, cmd: list[str]) -> list[str]:
        # Separate machines share no memory: each host gets its own /dev/shm (a directory of
        # the real one, bound over it in the mount namespace `ip netns exec` makes), or Fast
        # DDS's shared-memory transport would carry traffic between "hosts" and bypass the
        # LAN under test. Processes on one host share it, as on a real machine.
        shm = SHM_ROOT / self.hosts[host]
        shm.mkdir(parents=True, exist_ok=True)
        return ["ip", "netns", "exec", self.hosts[host], "sh", "-c",
                f'mount --bind {shm} /dev/shm && exec "$@"', "sh", *cmd]

    def run(self, host: str, cmd: list[str], env: dict, **kwargs) -> subprocess.Popen:
        """Start ``cmd`` on ``host``."""
        proc = subprocess.Popen(self._exec(host, cmd), env=env, **kwargs)
        self.procs.append(proc)
        return proc

    def call(self, host: str, cmd: list[str], env: dict, timeout: float = 60.0):
        """Run ``cmd`` on ``host`` to completion."""
        return subprocess.run(self._exec(host, cmd), env=env,
                              capture_output=True, text=True, timeout=timeout)

    def close(self) -> None:
        """Stop every process started in the lab and remove every namespace."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + 10
        for proc in self.procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                proc.kill()
        for ns in [*self.hosts.values(), self.bridge]:
            pids = _ip("netns", "pids", ns, check=False).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            _ip("netns", "del", ns, check=False)
            shutil.rmtree(SHM_ROOT / ns, ignore_errors=True)
        self.procs.clear()
        for name, value in reversed(list(self._neigh.items())):  # thresh3 first: 3 >= 2 >= 1
            (NEIGH / name).write_text(value)
        self._neigh.clear()


def leftovers() -> list[str]:
    """Namespaces of this process's labs that still exist."""
    tag = f"vt{os.getpid() % 100000}-"
    return [line.split()[0] for line in _ip("netns", "list", check=False).stdout.splitlines()
            if line.startswith(tag)]
