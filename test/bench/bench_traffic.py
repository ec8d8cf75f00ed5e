"""Network traffic of the lab deployment, measured on a virtual LAN (prints figures, asserts
nothing; needs root, like test_multihost).

For each case it builds the lab of ``test/netlab.py``: a ground host that runs the mocap
(``vtube-sim`` at ``--mocap-rate``, 120 Hz by default) and the tube server, and one host per
agent running ``vtube-agent`` (each on its own host, as on drones). Agents wait for go: they
subscribe and publish exactly what they do in flight (own pose, neighbours, a velocity
command at the control rate, diagnostics), so the traffic is the flight's. Once the first
and the last drone receive every body's pose at the mocap rate, it reads each host's
``eth0`` counters over ``--window`` seconds and prints bytes and packets per second: the
ground host's send (everything the LAN carries from the mocap), a drone's receive and send,
and the LAN's total, and what a drone receives per mocap frame. It also counts the mocap
frames on the ground host during the window: on an overloaded machine the rate achieved
is below the one asked for, and the figures are for the rate achieved.

Cases: neighbours from the aggregated ``PoseArray`` (``neighbours:=poses``) or from one
``PoseStamped`` topic per body (``neighbours:=topics``, as ``vrpn_mocap`` publishes them),
for 4, 20 and 50 agents. Above ``--real-up-to`` (20) agents the drones are stand-ins
(``STAND_IN``: the agent's subscriptions, QoS and publications without its computation;
fifty real agent processes overload 2 cores), validated against real agents at 20.
``topics`` at 50 agents is not run (fifty drones each taking 50 topics at 120 Hz is
300 000 messages per second); it is extrapolated from the bytes per message at 20.

    sudo .venv/bin/python test/bench/bench_traffic.py [--agents 4 20 50] [--window 10]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from netlab import NetLab  # noqa: E402

from vtube_bringup.environment import pick_domain_id  # noqa: E402

BIN = Path(sys.executable).parent


def scenario(n: int, path: Path) -> Path:
    """A straight 60 m tube with ``n`` agents on a grid 1.1 m apart (r_s 0.5 m)."""
    rows = 5
    positions = [[-1.0 - 1.1 * (i // rows), -2.2 + 1.1 * (i % rows)] for i in range(n)]
    path.write_text(yaml.safe_dump({
        "tube": {"left": [[-60.0, 4.0], [0.0, 4.0], [60.0, 4.0]],
                 "right": [[-60.0, -4.0], [0.0, -4.0], [60.0, -4.0]]},
        "agents": {"safety_radius": 0.5, "avoidance_radius": 1.5, "max_speed": 1.0,
                   "positions": positions}}))
    return path


def counters(lab: NetLab, host: str) -> dict:
    out = subprocess.run(["ip", "-n", lab.hosts[host], "-s", "-j", "link", "show", "eth0"],
                         capture_output=True, text=True, check=True).stdout
    s = json.loads(out)[0]["stats64"]
    return {"rx_bytes": s["rx"]["bytes"], "rx_packets": s["rx"]["packets"],
            "tx_bytes": s["tx"]["bytes"], "tx_packets": s["tx"]["packets"]}


def rx_rate(lab: NetLab, host: str, seconds: float) -> float:
    """Bytes per second ``host`` receives, over ``seconds``."""
    before, t0 = counters(lab, host)["rx_bytes"], time.monotonic()
    time.sleep(seconds)
    return (counters(lab, host)["rx_bytes"] - before) / (time.monotonic() - t0)


#: Counts /vtube/poses frames (raw, no deserialisation) for argv[1] seconds after 2 s of
#: discovery, and prints the rate [Hz].
PROBE = """
import sys, time, rclpy
from geometry_msgs.msg import PoseArray
from rclpy.qos import QoSProfile, ReliabilityPolicy
rclpy.init()
node = rclpy.create_node("traffic_probe")
count = []
node.create_subscription(PoseArray, "/vtube/poses", lambda m: count.append(1),
                         QoSProfile(depth=50, reliability=ReliabilityPolicy.BEST_EFFORT),
                         raw=True)
end = time.monotonic() + 2.0
while time.monotonic() < end:
    rclpy.spin_once(node, timeout_sec=0.05)
count.clear()
t0 = time.monotonic()
while time.monotonic() - t0 < float(sys.argv[1]):
    rclpy.spin_once(node, timeout_sec=0.05)
print(len(count) / (time.monotonic() - t0))
"""


#: A drone's network behaviour without its computation (for 50 agents, whose real agent
#: processes overload 2 cores): the agent's subscriptions with its QoS (own pose; the
#: PoseArray or every per-body pose topic), a reliable Twist at 50 Hz and diagnostics at
#: 1 Hz. Validated against real agents at 20 (the table prints both).
STAND_IN = """
import sys, time, rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import PoseArray, PoseStamped, Twist
from vtube_msgs_py import qos
name, n, mode = sys.argv[1], int(sys.argv[2]), sys.argv[3]
rclpy.init()
node = rclpy.create_node(name)
sink = lambda m: None
node.create_subscription(PoseStamped, f"/{name}/pose", sink, qos.POSE_QOS, raw=True)
if mode == "poses":
    node.create_subscription(PoseArray, "/vtube/poses", sink, qos.POSE_QOS, raw=True)
else:
    for k in range(n):
        if f"agent_{k}" != name:
            node.create_subscription(PoseStamped, f"/agent_{k}/pose", sink, qos.POSE_QOS,
                                     raw=True)
cmd = node.create_publisher(Twist, f"/{name}/cmd_vel", qos.CMD_QOS)
diag = node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS_QOS)
status = DiagnosticStatus(name=f"vtube_agent: {name}", hardware_id=name,
                          message="hovering: waiting for go")
tick, beat = time.monotonic(), time.monotonic()
while True:
    rclpy.spin_once(node, timeout_sec=max(0.0, tick - time.monotonic()))
    now = time.monotonic()
    if now >= tick:
        cmd.publish(Twist())
        tick += 0.02
    if now >= beat:
        diag.publish(DiagnosticArray(status=[status]))
        beat += 1.0
"""


def measure(n: int, neighbours: str, rate: float, window: float, tmp: Path,
            stand_ins: bool = False) -> dict:
    names = [f"agent_{i}" for i in range(n)]
    lab = NetLab(["ground", *names])
    env = dict(os.environ, ROS_DOMAIN_ID=str(pick_domain_id()), PYTHONUNBUFFERED="1",
               ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
    env.pop("ROS_DISCOVERY_SERVER", None)
    file = scenario(n, tmp / f"traffic_{n}.yaml")
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    try:
        lab.run("ground", [str(BIN / "vtube-tube-server"), "--ros-args", "-p",
                           f"tube_file:={file}", "-p", "safety_radius:=0.5", "-p",
                           "avoidance_radius:=1.5"], env, **quiet)
        lab.run("ground", [str(BIN / "vtube-sim"), "--ros-args", "-p",
                           f"scenario_file:={file}", "-p", f"mocap_rate:={rate}"], env, **quiet)
        for name in names:
            if stand_ins:
                lab.run(name, [sys.executable, "-c", STAND_IN, name, str(n), neighbours], env,
                        **quiet)
                continue
            lab.run(name, [str(BIN / "vtube-agent"), "--ros-args", "-r", f"__node:={name}",
                           "-p", f"name:={name}", "-p", "max_speed:=1.0", "-p",
                           "safety_radius:=0.5", "-p", "avoidance_radius:=1.5", "-p",
                           "autostart:=false", "-p", f"neighbours:={neighbours}"], env, **quiet)
        # Ready when every drone receives every body's pose at the mocap rate (a Pose is
        # 56 bytes of CDR: n of them per frame, in one PoseArray or n PoseStamped), and
        # the counts stay there (discovery done, every agent up and subscribed).
        # An overloaded machine cannot hold the rate: then ready once the drones' receive
        # rate is steady, and the rate achieved is measured (and printed) below.
        start, floor, history = time.monotonic(), 0.9 * 56 * n * rate, []
        while True:
            history.append(min(rx_rate(lab, h, 3.0) for h in (names[0], names[-1])))
            print(f"  {n} agents ({neighbours}): drones receive {history[-1] / 1e3:.0f} kB/s",
                  file=sys.stderr, flush=True)
            if history[-1] >= floor:
                break
            last = history[-3:]
            # (50 stand-ins saturate two cores: the mocap then reaches some 20 Hz, and the
            # drones' receive rate wanders by a third from one 3 s window to the next.)
            plateau = len(last) == 3 and min(last) > 0.05 * floor and \
                max(last) < 1.5 * min(last)
            if plateau and time.monotonic() - start > 30 + n:
                break
            if time.monotonic() - start > 120 + 6 * n:
                raise RuntimeError(f"{n} agents ({neighbours}): drones do not receive "
                                   f"{n} poses steadily after {120 + 6 * n} s")
        time.sleep(5.0)
        # The mocap rate achieved: PoseArray frames counted on the ground host itself.
        probe = lab.run("ground", [sys.executable, "-c", PROBE, str(window)], env,
                        stdout=subprocess.PIPE, text=True)
        time.sleep(2.0)  # the probe's start-up
        before, t0 = {h: counters(lab, h) for h in ["ground", *names]}, time.monotonic()
        time.sleep(window)
        after, t1 = {h: counters(lab, h) for h in before}, time.monotonic()
        achieved = float(probe.communicate(timeout=120)[0].split()[-1])
    finally:
        lab.close()
    rate_of = {h: {k: (after[h][k] - before[h][k]) / (t1 - t0) for k in after[h]}
               for h in after}
    drone = rate_of[names[0]]
    return {"agents": n, "neighbours": neighbours + (" (stand-ins)" if stand_ins else ""),
            "mocap_rate": rate, "achieved": achieved,
            "frame_bytes": drone["rx_bytes"] / achieved,
            "ground_tx": rate_of["ground"]["tx_bytes"],
            "ground_tx_packets": rate_of["ground"]["tx_packets"],
            "drone_rx": drone["rx_bytes"], "drone_rx_packets": drone["rx_packets"],
            "drone_tx": drone["tx_bytes"], "drone_tx_packets": drone["tx_packets"],
            "lan_total": sum(r["tx_bytes"] for r in rate_of.values())}


def extrapolate(measured: dict, n: int) -> dict:
    """``topics`` at ``n`` agents from a measured ``topics`` case: bytes per pose message
    are the same, and each drone receives ``n`` per frame."""
    f = measured["achieved"]
    per_msg = measured["drone_rx"] / (measured["drone_rx_packets"])
    drone_rx = per_msg * n * f
    return {"agents": n, "neighbours": "topics (extrapolated)", "mocap_rate": f,
            "achieved": f,
            "frame_bytes": drone_rx / f, "ground_tx": drone_rx * n,
            "ground_tx_packets": n * n * f, "drone_rx": drone_rx, "drone_rx_packets": n * f,
            "drone_tx": measured["drone_tx"], "drone_tx_packets": measured["drone_tx_packets"],
            "lan_total": (drone_rx + measured["drone_tx"]) * n}


def row(r: dict) -> str:
    k = 1e3
    return (f"| {r['agents']} | {r['neighbours']} | {r['achieved']:.0f} Hz | "
            f"{r['frame_bytes']:.0f} B | "
            f"{r['ground_tx'] / k:.0f} kB/s ({r['ground_tx_packets']:.0f} pkt/s) | "
            f"{r['drone_rx'] / k:.1f} kB/s ({r['drone_rx_packets']:.0f} pkt/s) | "
            f"{r['drone_tx'] / k:.1f} kB/s ({r['drone_tx_packets']:.0f} pkt/s) | "
            f"{r['lan_total'] * 8 / 1e6:.2f} Mbit/s |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[4, 20, 50])
    parser.add_argument("--neighbours", nargs="+", default=["poses", "topics"],
                        choices=["poses", "topics"])
    parser.add_argument("--mocap-rate", type=float, default=120.0)
    parser.add_argument("--window", type=float, default=10.0)
    parser.add_argument("--real-up-to", type=int, default=20,
                        help="real agents up to this many; stand-ins above (and, to validate "
                             "them, also at this many)")
    args = parser.parse_args()
    # Ctrl-C and SIGTERM end the run through the labs' cleanup (and a background start,
    # where the shell ignores SIGINT, can still be stopped).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.default_int_handler)
    if os.geteuid() != 0:
        print("bench_traffic: error: building network namespaces needs root", file=sys.stderr)
        return 2
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for neighbours in args.neighbours:
            for n in args.agents:
                if neighbours == "topics" and n > 20:
                    base = [r for r in results if r["neighbours"] == "topics"]
                    print(f"  topics at {n} agents: extrapolated", file=sys.stderr)
                    if base:
                        results.append(extrapolate(base[-1], n))
                    continue
                cases = [n <= args.real_up_to]
                if n == args.real_up_to and neighbours == "poses" and max(args.agents) > n:
                    cases.append(False)
                for real in cases:
                    results.append(measure(n, neighbours, args.mocap_rate, args.window,
                                           Path(tmp), stand_ins=not real))
                    print(row(results[-1]), flush=True)
    print("| agents | neighbours | mocap rate achieved | a drone receives per frame | ground "
          "host sends | a drone receives | a drone sends | LAN total |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(row(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
