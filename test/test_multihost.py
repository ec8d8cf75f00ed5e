"""The lab deployment across hosts: a ground host (tube server, sim as the mocap and the
drones, recorder, the operator's vtube-ctl) and one host per agent, on a private virtual LAN
this test builds in network namespaces and always removes. Started the way the README tells
a user to start real machines; judged from the bag. Then the same without multicast, through
a discovery server on the ground host. Needs root (CI runs as root)."""

import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from judge import judge_bag
from netlab import NEIGH, NetLab, leftovers
from rosbags.highlevel import AnyReader

from vtube_bringup.environment import pick_domain_id
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.topics import HEARTBEAT_TOPIC

pytestmark = [
    pytest.mark.live,
    pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None,
                       reason="building network namespaces needs root and iproute2"),
    # The private networks these tests build are one at a time (one test worker).
    pytest.mark.xdist_group("netns"),
]

LAB = load_scenario("config/paper_lab.yaml")


def exe(name: str) -> str:
    """The installed console script, as a user on a real host runs it."""
    return os.path.join(os.path.dirname(sys.executable), name)


def _env(extra: dict) -> dict:
    env = dict(os.environ)
    env.pop("ROS_DISCOVERY_SERVER", None)
    # The one exception to localhost-only discovery: a private LAN this test made.
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", RMW_IMPLEMENTATION="rmw_fastrtps_cpp",
               PYTHONUNBUFFERED="1", **extra)
    return env


def _status(lab, env):
    res = lab.call("ground", [exe("vtube-ctl"), "status", "--timeout", "2"], env)
    return {line.split()[0]: line for line in res.stdout.splitlines()
            if line.startswith("agent_")}


def _wait(condition, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
    return False


def _fly_lab(tmp_path, multicast: bool, discovery_server: bool, cut: float = 0.0):
    """The lab across hosts; with ``cut``, agent_0's host is cut from the LAN for that long
    [s] a few seconds after go: its vehicle stops on its failsafe, the sim names it silent
    and back, and the flight goes on."""
    hosts = ["ground", *[f"h{i}" for i in range(LAB.n_agents)]]
    lab = NetLab(hosts, multicast=multicast)
    extra = {"ROS_DOMAIN_ID": str(pick_domain_id())}
    if discovery_server:
        extra["ROS_DISCOVERY_SERVER"] = f"{lab.address['ground']}:11811"
    env = _env(extra)
    bag = tmp_path / "bag"
    try:
        if discovery_server:
            lab.run("ground", [exe("vtube-discovery-server")], _env({}))
            time.sleep(1.0)
        recorder = lab.run("ground", [exe("vtube-record"), "--ros-args", "-p",
                                      f"out:={bag}", "-p",
                                      f"agents:=[{','.join(LAB.names)}]"], env)
        lab.run("ground", [exe("vtube-tube-server"), "--ros-args", "-p",
                           "tube_file:=config/paper_lab.yaml", "-p", "safety_radius:=0.2",
                           "-p", "avoidance_radius:=0.4"], env)
        sim_log = open(tmp_path / "sim.log", "w")  # noqa: SIM115 (the sim's, to its end)
        lab.run("ground", [exe("vtube-sim"), "--ros-args", "-p",
                           "scenario_file:=config/paper_lab.yaml"], env, stdout=sim_log,
                stderr=subprocess.STDOUT)
        for i, name in enumerate(LAB.names):
            lab.run(f"h{i}", [exe("vtube-agent"), "--ros-args", "-r",
                              f"__node:={name}", "-p", f"name:={name}", "-p", "max_speed:=0.4",
                              "-p", "safety_radius:=0.2", "-p", "avoidance_radius:=0.4",
                              "-p", "autostart:=false", "-p", "heartbeat_timeout:=2.0",
                              "-p", "exit_distance:=0.3"], env)
        assert _wait(lambda: (s := _status(lab, env)) and len(s) == LAB.n_agents and all(
            "waiting for go" in line for line in s.values()), 120), _status(lab, env)
        # The operator's terminal: go, then the heartbeat for as long as the flight lasts.
        operator = lab.run("ground", [exe("vtube-ctl"), "go", "--heartbeat"], env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = operator.stdout.readline()
        assert "confirmed" in line, operator.stderr.read()
        if cut:
            time.sleep(4.0)
            lab.cut("h0", cut)
        # "arrived: hovering" (past exit_distance), not the first "arrived": that is judged
        # on the agent's prediction, which leads the ground truth the recorder is writing.
        assert _wait(lambda: (s := _status(lab, env)) and all(
            "arrived: hovering" in line for line in s.values()), 90), _status(lab, env)
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=30)
        operator.send_signal(signal.SIGINT)
        assert operator.wait(timeout=30) == 0
    finally:
        lab.close()
    assert leftovers() == [], "every namespace is removed"
    traj, passed, min_pair, min_boundary = judge_bag(bag)
    assert traj.source == "ground truth" and traj.go is not None
    with AnyReader([bag]) as reader:  # the heartbeat crossed the LAN and was recorded
        beats = [c for c in reader.connections if c.topic == HEARTBEAT_TOPIC]
        assert beats and sum(c.msgcount for c in beats) > 10
    assert passed.all()
    assert min_pair > 2 * LAB.safety_radius
    assert min_boundary > LAB.safety_radius
    if cut:
        log = (tmp_path / "sim.log").read_text()
        assert "agent_0 is silent" in log and "agent_0 commands again" in log, log[-2000:]
        assert log.index("agent_0 is silent") < log.index("agent_0 commands again")


def test_the_lab_across_hosts(tmp_path):
    """With one agent's host cut from the LAN for 2 s in flight."""
    _fly_lab(tmp_path, multicast=True, discovery_server=False, cut=2.0)


def test_without_multicast_nobody_is_found(tmp_path):
    """The premise of the next test: with multicast gone, default discovery finds nobody."""
    lab = NetLab(["ground", "h0"], multicast=False)
    env = _env({"ROS_DOMAIN_ID": str(pick_domain_id())})
    try:
        lab.run("h0", [exe("vtube-agent"), "--ros-args", "-p", "name:=agent_0"], env)
        time.sleep(8.0)
        assert _status(lab, env) == {}
    finally:
        lab.close()


def test_the_lab_without_multicast_through_a_discovery_server(tmp_path):
    _fly_lab(tmp_path, multicast=False, discovery_server=True)


def test_the_lab_is_removed_even_when_a_command_fails():
    lab = NetLab(["ground", "h0"])
    names = set(lab.hosts.values()) | {lab.bridge}
    try:
        with pytest.raises(subprocess.CalledProcessError):
            lab.exec_ip(lab.hosts["h0"], "link", "set", "nosuchdevice", "up")
    finally:
        lab.close()
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert not any(n in listed for n in names)


#: Each host: listen on a UDP port, send one datagram to every other host, then count what
#: arrives (sends that fail, ENOBUFS from a full ARP table, are counted too).
_EVERYONE = """
import socket, sys, time
me, others = sys.argv[1], sys.argv[2:]
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind((me, 9999))
s.settimeout(0.2)
time.sleep(2.0)
failed = 0
for peer in others:
    try:
        s.sendto(b"x", (peer, 9999))
    except OSError:
        failed += 1
heard, end = set(), time.monotonic() + 4.0
while time.monotonic() < end:
    try:
        heard.add(s.recvfrom(16)[1][0])
    except socket.timeout:
        pass
print(len(heard), failed)
"""


def test_a_lab_of_many_hosts_carries_every_pair():
    """The kernel's ARP table is shared by every namespace; 40 hosts talking to each other
    overflow its default limits (1024 entries), which the lab raises while it runs and puts
    back when it closes."""
    names = [f"h{k}" for k in range(40)]
    before = [(NEIGH / f"gc_thresh{k}").read_text() for k in (1, 2, 3)]
    lab = NetLab(names)
    try:
        assert int((NEIGH / "gc_thresh3").read_text()) >= 40 * 40
        procs = [lab.run(h, [sys.executable, "-c", _EVERYONE, lab.address[h],
                             *[lab.address[o] for o in names if o != h]], dict(os.environ),
                         stdout=subprocess.PIPE, text=True) for h in names]
        results = [p.communicate(timeout=60)[0].split() for p in procs]
    finally:
        lab.close()
    assert [(int(heard), int(failed)) for heard, failed in results] == [(39, 0)] * 40
    assert [(NEIGH / f"gc_thresh{k}").read_text() for k in (1, 2, 3)] == before
