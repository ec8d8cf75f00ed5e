"""``vtube-launch SCENARIO --out DIR``: the stand-in for ``ros2 launch``.

Room: process supervision. Picks a free ``ROS_DOMAIN_ID`` with localhost-only discovery,
starts the recorder, the tube server, the sim and one ``vtube-agent`` process per agent,
shows a live progress line, stops when every agent has passed (plus a margin) or at
``--duration``, shuts every child down (SIGINT, then SIGTERM, then SIGKILL; children also die
with the launcher through ``PR_SET_PDEATHSIG``), and writes the report of the recorded bag.
Exit code: 0, or 1 if a child crashed, 2 for bad input, 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray
from rclpy.signals import SignalHandlerOptions

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_pose_array
from vtube_msgs_py.node_support import TickingNode, make_executor, step_nodes
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.tube import TubeError

#: Time the run goes on after every agent has passed [s].
FINISH_MARGIN = 1.0
#: How long a child may take to exit after SIGINT, and after SIGTERM [s].
GRACE = 5.0
#: CPU use is reported from this long after the start on (start-up excluded) [s].
STEADY_AFTER = 10.0
#: Time given to the recorder to discover the graph before the others start [s].
RECORDER_HEAD_START = 1.5


def _set_pdeathsig() -> None:
    """In the child: receive SIGTERM when the launcher dies (Linux), so nothing is orphaned."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def domain_is_free(domain: int) -> bool:
    """Whether no local DDS participant holds the first unicast discovery ports of a domain
    (Fast DDS: 7410 + 250 d + 2 i)."""
    for i in range(4):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", 7410 + 250 * domain + 2 * i))
            except OSError:
                return False
    return True


def pick_domain_id(rng: random.Random | None = None) -> int:
    """A free ROS_DOMAIN_ID in 1..100, tried in random order."""
    candidates = list(range(1, 101))
    (rng or random.Random()).shuffle(candidates)
    for domain in candidates:
        if domain_is_free(domain):
            return domain
    raise RuntimeError("no free ROS_DOMAIN_ID in 1..100")


def ros_environment(domain: int) -> dict:
    """The children's environment: an isolated domain, localhost discovery, Fast DDS."""
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", PYTHONUNBUFFERED="1")
    return env


def _param(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param(v) for v in value) + "]"
    return str(value)


def ros_command(module: str, node_name: str, params: dict, extra=()) -> list[str]:
    """``python -m module --ros-args -r __node:=name -p k:=v ...``."""
    cmd = [sys.executable, "-m", module, *extra, "--ros-args", "-r", f"__node:={node_name}"]
    for key, value in params.items():
        cmd += ["-p", f"{key}:={_param(value)}"]
    return cmd


@dataclass
class Child:
    """A supervised process."""

    name: str
    process: subprocess.Popen
    critical: bool  # its crash ends the run
    stopping: bool = False

    def crashed(self) -> bool:
        code = self.process.poll()
        return code is not None and not (self.stopping and code in (0, -signal.SIGINT,
                                                                    -signal.SIGTERM))


class Supervisor:
    """Starts children with logs in ``logs``, and stops them in order."""

    def __init__(self, env: dict, logs: Path):
        self.env, self.logs = env, logs
        self.children: list[Child] = []
        logs.mkdir(parents=True, exist_ok=True)

    def start(self, name: str, cmd: list[str], critical: bool = True) -> Child:
        log = open(self.logs / f"{name}.log", "wb")  # noqa: SIM115 (kept open for the child)
        process = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self.env,
                                   stdin=subprocess.DEVNULL, start_new_session=True,
                                   preexec_fn=_set_pdeathsig)
        log.close()
        child = Child(name, process, critical)
        self.children.append(child)
        return child

    def stop(self, children: list[Child]) -> None:
        """SIGINT, wait, SIGTERM, wait, SIGKILL."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            alive = [c for c in children if c.process.poll() is None]
            if not alive:
                return
            for c in alive:
                c.stopping = True
                c.process.send_signal(sig)
            deadline = time.monotonic() + GRACE
            while time.monotonic() < deadline and any(c.process.poll() is None for c in alive):
                time.sleep(0.05)

    def crashed(self) -> list[Child]:
        return [c for c in self.children if c.crashed()]

    def cpu_seconds(self) -> dict:
        """CPU time used so far by each live child [s], from /proc."""
        ticks = os.sysconf("SC_CLK_TCK")
        out = {}
        for c in self.children:
            try:
                fields = Path(f"/proc/{c.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            out[c.name] = (int(fields[11]) + int(fields[12])) / ticks
        return out

    def usage(self, since: dict, wall: float) -> dict:
        """Per live child: CPU since the ``since`` snapshot as a share of one core over
        ``wall`` seconds [%], and peak resident memory [MiB]."""
        out = {}
        for name, cpu in self.cpu_seconds().items():
            child = next(c for c in self.children if c.name == name)
            try:
                status = Path(f"/proc/{child.process.pid}/status").read_text()
            except OSError:
                continue
            hwm = next((int(line.split()[1]) for line in status.splitlines()
                        if line.startswith("VmHWM:")), 0)
            out[name] = {"cpu_percent": round(100.0 * (cpu - since.get(name, 0.0))
                                              / max(wall, 1e-9), 2),
                         "peak_rss_mib": round(hwm / 1024.0, 1)}
        return out


class Monitor(TickingNode):
    """Watches ``/vtube/poses`` from the launcher process for the progress line; the latest
    array is cached and evaluated at 10 Hz."""

    def __init__(self, scenario: Scenario):
        super().__init__("vtube_launch_monitor")
        self.scenario = scenario
        self.latest = None
        self.passed_count = 0
        self.min_pair, self.min_boundary = np.inf, np.inf
        self.subscribe(PoseArray, qos.POSES_TOPIC, lambda data: setattr(self, "latest", data),
                       qos.POSE_QOS, raw=True)
        self.every(0.1, self._update)

    def _update(self, now: float) -> None:
        if self.latest is None:
            return
        positions = decode_pose_array(self.latest)[3]
        tube = self.scenario.tube
        passed = tube.locate(positions) > tube.n_quads
        self.passed_count = int(passed.sum())
        inside = positions[~passed]
        if len(inside) >= 2:
            d = np.linalg.norm(inside[:, None] - inside[None], axis=2)
            np.fill_diagonal(d, np.inf)
            self.min_pair = min(self.min_pair, float(d.min()))
        if len(inside):
            self.min_boundary = min(self.min_boundary,
                                    float(tube.boundary_distance(inside).min()))

    @property
    def all_passed(self) -> bool:
        return self.passed_count == self.scenario.n_agents

    def line(self, elapsed: float) -> str:
        pair = "n/a" if not np.isfinite(self.min_pair) else f"{self.min_pair:.3f} m"
        bound = "n/a" if not np.isfinite(self.min_boundary) else f"{self.min_boundary:.3f} m"
        return (f"[{elapsed:6.1f} s] passed {self.passed_count}/{self.scenario.n_agents}  "
                f"min pair {pair}  min boundary {bound}")


def agent_parameters(scenario: Scenario, i: int, control_rate: float) -> dict:
    """The ``vtube-agent`` parameters of agent i of a scenario."""
    params = {"name": scenario.names[i], "safety_radius": scenario.safety_radius,
              "avoidance_radius": scenario.avoidance_radius,
              "max_speed": float(scenario.max_speeds[i]), "control_rate": control_rate}
    params.update({k: (float(v) if not isinstance(v, str) else v)
                   for k, v in scenario.controller.items()})
    return params


def _groups(m: int, size: int) -> list[list[int]]:
    return [list(range(i, min(i + size, m))) for i in range(0, m, size)]


def write_params_file(path: Path, nodes: dict) -> None:
    """A ROS 2 parameters file: ``{node: {ros__parameters: {...}}}``."""
    import yaml

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({name: {"ros__parameters": params}
                                    for name, params in nodes.items()}, sort_keys=False))


def run(scenario_path: Path, out: Path, duration: float | None = None,
        control_rate: float = 50.0, executor: str = "events", progress: bool = True,
        sim_params: dict | None = None, agents_per_process: int = 1) -> tuple[int, dict | None]:
    """Launch, supervise and report one run; returns ``(exit code, summary)``."""
    from vtube_sim.batch import make_policy
    from vtube_sim.report import write_report

    scenario = load_scenario(scenario_path)
    # Validates the parameters and the tube as the batch simulator does, and compiles (or
    # loads) the controller kernel once here, so that the agents find it cached.
    policy, _ = make_policy(scenario, scenario.controller.get("law", "modified"), scenario.dt)
    policy(scenario.positions, np.zeros(scenario.n_agents, bool), None)
    duration = scenario.duration if duration is None else duration
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration: must be finite and > 0, got {duration}")
    if agents_per_process < 1:
        raise ValueError(f"--agents-per-process: must be >= 1, got {agents_per_process}")
    bag = out / "bag"
    if bag.exists():
        raise ValueError(f"{bag}: already exists; choose a new output directory")
    domain = pick_domain_id()
    env = ros_environment(domain)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                                           "RMW_IMPLEMENTATION")})
    sup = Supervisor(env, out / "logs")
    ex = ["--executor", executor]
    interrupted = False
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        nonlocal interrupted
        interrupted = True

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)
    monitor, crashed, usage = None, [], {}
    try:
        recorder = sup.start("recorder", ros_command(
            "vtube_sim.recorder", "vtube_recorder",
            {"out": str(bag), "agents": list(scenario.names)}, ex))
        time.sleep(RECORDER_HEAD_START)
        sup.start("tube_server", ros_command("vtube_tube_server.node", "vtube_tube_server",
                                             {"tube_file": str(scenario_path)}, ex))
        sup.start("sim", ros_command("vtube_sim.sim_node", "vtube_sim",
                                     {"scenario_file": str(scenario_path), **(sim_params or {})},
                                     ex))
        for group in _groups(scenario.n_agents, agents_per_process):
            names = [scenario.names[i] for i in group]
            params_file = out / "params" / f"{names[0]}.yaml"
            write_params_file(params_file, {scenario.names[i]: agent_parameters(
                scenario, i, control_rate) for i in group})
            tail = ["--ros-args", "--params-file", str(params_file)]
            if len(names) == 1:
                cmd = [sys.executable, "-m", "vtube_agent.node", *ex, *tail, "-r",
                       f"__node:={names[0]}"]
            else:
                cmd = [sys.executable, "-m", "vtube_agent.container", "--names", *names, *ex,
                       *tail]
            sup.start("+".join(names) if len(names) < 4 else f"{names[0]}..{names[-1]}", cmd,
                      critical=False)
        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        monitor = Monitor(scenario)
        spinner = make_executor(executor)
        spinner.add_node(monitor)
        start, done_at, last_print = time.monotonic(), None, 0.0
        snapshot, snapshot_at = {}, start
        tty = progress and sys.stderr.isatty()
        print(f"vtube-launch: ROS_DOMAIN_ID={domain}, {scenario.n_agents} agents, logs in "
              f"{out / 'logs'}", file=sys.stderr)
        while not interrupted:
            step_nodes(spinner, [monitor], max_wait=0.05)
            elapsed = time.monotonic() - start
            if not snapshot and elapsed >= STEADY_AFTER:
                snapshot, snapshot_at = sup.cpu_seconds(), time.monotonic()
            if done_at is None and monitor.all_passed:
                done_at = elapsed
            if (done_at is not None and elapsed >= done_at + FINISH_MARGIN) \
                    or elapsed >= duration:
                break
            if any(c.critical for c in sup.crashed()):
                break
            if progress and (elapsed - last_print >= (0.5 if tty else 5.0)):
                last_print = elapsed
                end = "\r" if tty else "\n"
                print(monitor.line(elapsed), end=end, file=sys.stderr, flush=True)
        if progress:
            print(monitor.line(time.monotonic() - start), file=sys.stderr)
        crashed = sup.crashed()
        usage = sup.usage(snapshot, time.monotonic() - snapshot_at)
        sup.stop([c for c in sup.children if c is not recorder])
        sup.stop([recorder])
    finally:
        if monitor is not None:
            monitor.destroy_node()
        rclpy.try_shutdown()
        sup.stop(sup.children)
        signal.signal(signal.SIGINT, previous)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    crashed = crashed + [c for c in sup.crashed() if c not in crashed]
    for c in crashed:
        print(f"vtube-launch: {c.name} crashed with exit code {c.process.returncode}; see "
              f"{out / 'logs' / (c.name + '.log')}", file=sys.stderr)
    summary = None
    if (bag / "metadata.yaml").exists():
        summary = write_report(bag, out, scenario, extra={
            "crashed": [c.name for c in crashed], "ros_domain_id": domain,
            "executor": executor, "control_rate": control_rate,
            "agents_per_process": agents_per_process, "process_usage": usage,
            "agent_diagnostics": agent_diagnostics(bag)})
    else:
        print(f"vtube-launch: the recorder left no complete bag in {bag}", file=sys.stderr)
    code = 130 if interrupted else (1 if crashed or summary is None else 0)
    return code, summary


def agent_diagnostics(bag: Path) -> dict:
    """The last ``/diagnostics`` values each agent reported, from the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    last = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/diagnostics"]
        for conn, _, raw in reader.messages(connections=conns):
            for status in reader.deserialize(raw, conn.msgtype).status:
                if status.name.startswith("vtube_agent: "):
                    last[status.hardware_id] = {kv.key: kv.value for kv in status.values}
    return last


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="vtube-launch",
        description="Run a scenario on real ROS 2: tube server, sim, recorder and one agent "
                    "process per agent; write DIR/bag, DIR/summary.json, figures, DIR/logs.")
    parser.add_argument("scenario", type=Path, help="scenario YAML file")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--duration", type=float, help="longest run [s] (default: scenario)")
    parser.add_argument("--control-rate", type=float, default=50.0,
                        help="agents' control rate [Hz] (default 50)")
    parser.add_argument("--executor", choices=("events", "single"), default="events")
    parser.add_argument("--agents-per-process", type=int, default=1,
                        help="host this many agent nodes per process (default 1: one process "
                             "per agent)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    args = parser.parse_args(argv)
    try:
        code, summary = run(args.scenario, args.out, args.duration, args.control_rate,
                            args.executor, progress=not args.quiet,
                            agents_per_process=args.agents_per_process)
    except (ScenarioError, TubeError, ValueError, RuntimeError) as exc:
        print(f"vtube-launch: error: {exc}", file=sys.stderr)
        return 2
    if summary is not None:
        from vtube_sim.report import summary_line
        print(summary_line(summary, args.out))
    return code


if __name__ == "__main__":
    sys.exit(main())
