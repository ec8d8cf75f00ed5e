"""``vtube-launch SCENARIO --out DIR``: the stand-in for ``ros2 launch``.

Room: orchestration. Validates the scenario (law, tube, agents' settings), picks a free
``ROS_DOMAIN_ID`` (``environment``), plans the processes (recorder, tube server, sim, one
``vtube-agent`` per agent or K per ``vtube-agent-container``, each agent started at a random
time within the scenario's ``start_spread``; agents ``--agent-nice`` steps below the
others), starts and watches them (``supervisor``),
shows a live progress line (``monitor``), names at once, in one line each, agents whose
process exits and those the sim names dead or silent (and the tube server if it dies after
go: the flight goes on), stops once every living agent has passed (``fly_on``) or reports
it is parked in its slot, or has made no progress for ``REST_END`` (plus a margin), or at
``--duration``, shuts every child down (SIGINT, then SIGTERM, then SIGKILL; children
also die with the launcher through ``PR_SET_PDEATHSIG``), and writes the report of the
recorded bag, judged on the simulator's ground truth.
With ``--discovery-server PORT`` it first starts ``vtube-discovery-server`` and has every
process discover through it (``ROS_DISCOVERY_SERVER``), as a lab on Wi-Fi does.

Two clocks (``--clock``): ``sim`` (the default) has the sim own simulated time, every node
run with ``use_sim_time``, and the sim step in lockstep with the agents
(``vtube_sim.lockstep``): the run's duration, progress and bag are simulated time, paced at
``--real-time-factor`` where the machine keeps up (0: as fast as lockstep allows).
``wall`` is the lab's mode: every node on the wall clock, as with real mocap and drones.
Exit code: 0, or 1 if a child crashed, 2 for bad input, 130 after Ctrl-C.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import rclpy
import yaml
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from vtube_agent.agent_core import AgentCore
from vtube_agent.hosting import warm_up
from vtube_agent.laws import law_for
from vtube_analysis.bag import read_agent_diagnostics
from vtube_analysis.metrics import FINISH_MARGIN
from vtube_analysis.report import summary_line, write_report
from vtube_analysis.tube_check import arrival_line
from vtube_bringup.environment import pick_domain_id, ros_environment, udp_port_is_free
from vtube_bringup.monitor import Monitor
from vtube_bringup.supervisor import Child, Supervisor
from vtube_msgs_py.exit_area import resolve_on_arrival
from vtube_msgs_py.node_support import make_executor, step_nodes
from vtube_msgs_py.scenario import Scenario, ScenarioError, load_scenario
from vtube_msgs_py.schedule import draw_schedule
from vtube_msgs_py.settings import AgentSettings, LoopSettings, Settings
from vtube_msgs_py.topics import GO
from vtube_msgs_py.tube import TubeError
from vtube_sim.vehicle import make_vehicle

#: CPU use is reported from this long after the start on (start-up excluded) [s].
STEADY_AFTER = 10.0
#: Time given to the recorder to discover the graph before the others start [s].
RECORDER_HEAD_START = 1.5
#: How long agents may take to come up (tube, pose, compiled kernels) before go [s].
STARTUP_TIMEOUT = 60.0
#: Agents' control rate when neither the scenario nor the command line sets one [Hz].
DEFAULT_CONTROL_RATE = 50.0
#: How far below the sim, the recorder and the tube server the agent processes run by
#: default (nice steps; CFS gives a process at nice 5 about a third of the CPU of one at 0
#: when both want it). A saturated computer then starves its agents, which slow down to
#: match (their guard's horizon grows with the periods they get), not the simulated
#: world, which a real one never is, nor the flight record.
AGENT_NICE = 5
MAX_NICE = 19
#: On the sim clock, simulated time that stands still this long past the lockstep timeout
#: [s, wall] stops the run (the sim declares silent agents dead long before).
STALL_LIMIT = 10.0
#: On the wall clock, the sim's ground truth silent this long is news [s, wall].
SIM_QUIET = 0.5
#: Keys of the sim section that the sim node takes as parameters.
SIM_NODE_KEYS = ("mocap_rate", "latency", "stamp_delay", "noise_std", "dropout",
                 "response_time", "vehicle", "damping", "seed")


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


def write_params_file(path: Path, nodes: dict) -> None:
    """A ROS 2 parameters file: ``{node: {ros__parameters: {...}}}``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({name: {"ros__parameters": params}
                                    for name, params in nodes.items()}, sort_keys=False))


@dataclass
class Options:
    """How to launch a scenario (the command line)."""

    duration: float | None = None
    control_rate: float | None = None
    executor: str = "events"
    agents_per_process: int = 1
    progress: bool = True
    overrides: tuple[str, ...] = ()  # "sim.KEY=VALUE" / "agents.KEY=VALUE"
    autostart: bool = True  # the launcher says go once every agent is ready
    foxglove: int | None = None  # port of a live view (vtube-foxglove), if any
    discovery_server: int | None = None  # UDP port of a discovery server to start and use
    agent_nice: int = AGENT_NICE  # agent processes run this many nice steps below the others
    agent_poses: bool = True  # record every /<name>/pose (the sim's ground truth is recorded)
    flight_log: bool = False  # every agent writes DIR/logs/<name>.flightlog.npz when it stops
    clock: str = "sim"  # sim: the sim owns simulated time, in lockstep | wall: the lab's
    real_time_factor: float = 1.0  # clock sim: simulated s per wall s (0: as fast as it can)
    lockstep_timeout: float = 3.0  # clock sim: a silent agent is dead after this [s, wall]

    @property
    def sim_clock(self) -> bool:
        return self.clock == "sim"


def apply_overrides(scenario: Scenario, overrides) -> Scenario:
    """The scenario with ``sim.KEY=VALUE`` and ``agents.KEY=VALUE`` applied (values in YAML).

    Raises:
        ValueError: a malformed item, an unknown section or key, or a bad value.
    """
    sections: dict[str, Settings] = {"sim": scenario.sim, "agents": scenario.agent}
    changes: dict[str, dict] = {"sim": {}, "agents": {}}
    for item in overrides:
        key, sep, text = item.partition("=")
        section, dot, name = key.partition(".")
        if not sep or not dot or section not in sections:
            raise ValueError(f"--set: expected sim.KEY=VALUE or agents.KEY=VALUE, got {item!r}")
        changes[section][name] = yaml.safe_load(text)
    sim = LoopSettings.from_mapping({**scenario.sim.as_dict(), **changes["sim"]}, "sim")
    agent = AgentSettings.from_mapping({**scenario.agent.as_dict(), **changes["agents"]},
                                       "agents")
    return replace(scenario, sim=sim, agent=agent)


def agent_parameters(scenario: Scenario, i: int, control_rate: float,
                     start_delay: float = 0.0) -> dict:
    """The ``vtube-agent`` parameters of agent i of a scenario. Agents wait for ``go``: the
    launcher (or the operator) says it once every agent is up."""
    params = {"name": scenario.names[i], "safety_radius": scenario.safety_radius,
              "avoidance_radius": scenario.avoidance_radius,
              "max_speed": float(scenario.max_speeds[i]), "control_rate": control_rate,
              "law": scenario.law}
    params.update({k: float(v) for k, v in scenario.controller.items()})
    params.update({k: v for k, v in scenario.agent.changed().items()})
    params.update(autostart=False, start_delay=start_delay)
    return params


@dataclass
class Process:
    """One planned child process."""

    name: str
    cmd: list[str]
    critical: bool
    nice: int = 0
    agents: tuple[str, ...] = ()  # the agents it hosts


def plan(scenario_path: Path, scenario: Scenario, out: Path,
         opts: Options) -> tuple[Process, list[Process]]:
    """The recorder and the processes that follow it, in start order."""
    ex = ["--executor", opts.executor]
    rate = opts.control_rate or scenario.sim.control_rate or DEFAULT_CONTROL_RATE
    m, size = scenario.n_agents, opts.agents_per_process
    # The batch's draws for this loop: start_spread (each agent flies at a random time
    # after go, as nodes come up unevenly) and each process's control phase (sim clock).
    drawn = draw_schedule(scenario.sim, m, rate, size)
    clock = {"use_sim_time": True} if opts.sim_clock else {}
    recorder = Process("recorder", ros_command(
        "vtube_bringup.recorder", "vtube_recorder",
        {"out": str(out / "bag"), "agents": list(scenario.names),
         "agent_poses": opts.agent_poses, **clock}, ex),
        critical=True)
    sim_params = {"scenario_file": str(scenario_path),
                  **{k: v for k, v in scenario.sim.as_dict().items()
                     if k in SIM_NODE_KEYS and v is not None}}
    if opts.sim_clock:
        sim_params.update(clock="sim", real_time_factor=float(opts.real_time_factor),
                          lockstep_timeout=float(opts.lockstep_timeout),
                          startup_timeout=STARTUP_TIMEOUT, control_rate=float(rate),
                          control_phases=[float(x) for x in drawn.phase],
                          start_delays=[float(x) for x in drawn.start])
    rest = [Process("tube_server", ros_command("vtube_tube_server.node", "vtube_tube_server",
                                               {"tube_file": str(scenario_path), **clock},
                                               ex), True),
            Process("sim", ros_command("vtube_sim.sim_node", "vtube_sim", sim_params, ex), True)]
    if opts.foxglove is not None:
        rest.append(Process("foxglove", ros_command(
            "vtube_bringup.foxglove_bridge", "vtube_foxglove",
            {"port": opts.foxglove, **clock}, ex), critical=False))
    for group in [list(range(i, min(i + size, m))) for i in range(0, m, size)]:
        names = [scenario.names[i] for i in group]
        params_file = out / "params" / f"{names[0]}.yaml"
        params = {scenario.names[i]: agent_parameters(scenario, i, rate, float(drawn.start[i]))
                  for i in group}
        if opts.sim_clock:
            for i in group:
                params[scenario.names[i]].update(use_sim_time=True,
                                                 control_phase=float(drawn.phase[i]))
        if opts.flight_log:
            for name, p in params.items():
                p["flight_log"] = str(out / "logs" / f"{name}.flightlog.npz")
        write_params_file(params_file, params)
        tail = ["--ros-args", "--params-file", str(params_file)]
        if len(names) == 1:
            cmd = [sys.executable, "-m", "vtube_agent.node", *ex, *tail, "-r",
                   f"__node:={names[0]}"]
        else:
            cmd = [sys.executable, "-m", "vtube_agent.container", "--names", *names, *ex, *tail]
        rest.append(Process("+".join(names) if len(names) < 4 else f"{names[0]}..{names[-1]}",
                            cmd, critical=False, nice=opts.agent_nice, agents=tuple(names)))
    return recorder, rest


def validate(scenario: Scenario) -> None:
    """Everything the agents or the sim would refuse, before any process starts; also
    compiles (or loads) the agents' kernels once, so that they find them cached."""
    make_vehicle(scenario.sim)
    law_for(scenario)
    resolve_on_arrival(scenario.agent.on_arrival, scenario.exit_area is not None)
    for i in range(scenario.n_agents):
        AgentCore.of_scenario(scenario, i)
    warm_up(scenario.law, scenario.controller)


def check_options(opts: Options, scenario: Scenario, out: Path) -> float:
    """The run's options checked against their ranges; returns the run's duration [s].

    Raises:
        ValueError: an option out of range, naming it and its value, or ``out/bag`` exists.
    """
    duration = scenario.duration if opts.duration is None else opts.duration
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration: must be finite and > 0, got {duration}")
    if opts.agents_per_process < 1:
        raise ValueError(f"--agents-per-process: must be >= 1, got {opts.agents_per_process}")
    if not 0 <= opts.agent_nice <= MAX_NICE:
        raise ValueError(f"--agent-nice: must be 0 to {MAX_NICE}, got {opts.agent_nice}")
    if opts.clock not in ("sim", "wall"):
        raise ValueError(f"--clock: must be sim or wall, got {opts.clock!r}")
    if not (np.isfinite(opts.real_time_factor) and 0 <= opts.real_time_factor <= 1000):
        raise ValueError(f"--real-time-factor: must be 0 to 1000, got {opts.real_time_factor}")
    if not (np.isfinite(opts.lockstep_timeout) and opts.lockstep_timeout > 0):
        raise ValueError(f"--lockstep-timeout: must be finite and > 0, got "
                         f"{opts.lockstep_timeout}")
    if (out / "bag").exists():
        raise ValueError(f"{out / 'bag'}: already exists; choose a new output directory")
    return duration


def run(scenario_path: Path, out: Path, opts: Options | None = None) -> tuple[int, dict | None]:
    """Launch, supervise and report one run; returns ``(exit code, summary)``. In phases:
    check, start, wait for go, fly, stop, report (:class:`Launch`)."""
    opts = opts or Options()
    scenario = apply_overrides(load_scenario(scenario_path), opts.overrides)
    validate(scenario)
    duration = check_options(opts, scenario, out)
    domain = pick_domain_id()
    env = ros_environment(domain)
    if opts.discovery_server is not None:
        port = opts.discovery_server
        if not (0 < port < 65536 and udp_port_is_free(port)):
            raise ValueError(f"--discovery-server: port {port} is not a free UDP port")
        # Every child and this process's monitor discover through it, unicast only.
        env["ROS_DISCOVERY_SERVER"] = os.environ["ROS_DISCOVERY_SERVER"] = f"127.0.0.1:{port}"
    if opts.overrides:
        scenario_path = out / "scenario.yaml"  # the children read the overridden scenario
        _write_scenario(Path(scenario.source), scenario, scenario_path)
    launch = Launch(scenario, opts, out, domain, env)
    previous = {s: signal.signal(s, lambda *_: launch.interrupted.append(True))
                for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        launch.start(*plan(scenario_path, scenario, out, opts))
        if launch.wait_for_go():
            launch.fly(duration)
        launch.stop()
    finally:
        launch.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return launch.report()


class Launch:
    """One run's processes and what the launcher knows of them, in phases: :meth:`start`,
    :meth:`wait_for_go`, :meth:`fly`, :meth:`stop` (and :meth:`close`, always), then
    :meth:`report`. The run's own clock is the monitor's (simulated time on the sim
    clock); the start-up timeout, the watchdog and the CPU figures are on the wall."""

    def __init__(self, scenario: Scenario, opts: Options, out: Path, domain: int,
                 env: dict):
        self.scenario, self.opts, self.out, self.domain, self.env = \
            scenario, opts, out, domain, env
        self.sup = Supervisor(env, out / "logs")
        self.interrupted: list[bool] = []
        self.monitor: Monitor | None = None
        self.recorder: Child | None = None
        self.hosts: dict = {}  # agent process: its agents
        self.dead: dict[str, str] = {}  # agent: what the launcher knows of its death
        self.exited: set[str] = set()  # the processes whose end it told
        self.quiet: list[float] = []  # wall: since when the sim's poses stopped, if they have
        self.crashed: list = []
        self.usage: dict = {}
        self.factor: float | None = None
        self.go_at: float | None = None  # the run's time of go
        self.go_wall = 0.0
        self.snapshot: dict = {}
        self.snapshot_at = 0.0

    @property
    def live(self) -> Monitor:
        """The run's monitor, once :meth:`start` has made it."""
        if self.monitor is None:
            raise RuntimeError("vtube-launch: the run's monitor is not started")
        return self.monitor

    # ------------------------------------------------------------------ phases
    def start(self, recorder: Process, rest: list[Process]) -> None:
        """The discovery server (if asked for), the recorder, the monitor, then the rest."""
        opts, sup = self.opts, self.sup
        self.hosts = {p.name: p.agents for p in rest if p.agents}
        if opts.discovery_server is not None:
            sup.start("discovery_server", [sys.executable, "-m", "vtube_bringup.discovery",
                                           "--address", "127.0.0.1",
                                           "--port", str(opts.discovery_server)])
        self.recorder = sup.start(recorder.name, recorder.cmd)
        time.sleep(RECORDER_HEAD_START)
        rclpy.init(args=[], domain_id=self.domain,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.monitor = Monitor(self.scenario, parameter_overrides=[
            Parameter("use_sim_time", value=opts.sim_clock)])
        self.spinner = make_executor(opts.executor)
        self.spinner.add_node(self.monitor)
        for p in rest:
            sup.start(p.name, p.cmd, p.critical, p.nice)
        self.started = self.snapshot_at = time.monotonic()
        n = self.scenario.n_agents
        print(f"vtube-launch: {arrival_line(self.scenario)}", file=sys.stderr)
        print(f"vtube-launch: ROS_DOMAIN_ID={self.domain}, {n} agents, {opts.clock} clock, "
              f"logs in {self.out / 'logs'}", file=sys.stderr)
        if not opts.autostart:
            via = f" ROS_DISCOVERY_SERVER={self.env['ROS_DISCOVERY_SERVER']}" \
                if "ROS_DISCOVERY_SERVER" in self.env else ""
            print(f"vtube-launch: agents wait for go; to start them type:\n"
                  f"  ROS_DOMAIN_ID={self.domain} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"
                  f"{via} vtube-ctl go", file=sys.stderr, flush=True)

    def wait_for_go(self) -> bool:
        """Until go: with ``autostart``, say go once every agent is ready; whether go came
        (not: interrupted, agents not ready within ``STARTUP_TIMEOUT``, a crash)."""
        monitor, opts = self.live, self.opts
        asked = False  # said go, waiting for the tube server's latched echo
        while not self.interrupted:
            step_nodes(self.spinner, [monitor], max_wait=0.05)
            now, wall = monitor.now(), time.monotonic()
            if opts.autostart and monitor.ready() and monitor.command != GO:
                monitor.request(GO)
                if not asked:
                    print(f"vtube-launch: all {self.scenario.n_agents} agents ready after "
                          f"{wall - self.started:.1f} s: go", file=sys.stderr)
                asked = True
            if monitor.command == GO:
                self.go_at, self.go_wall = now, wall
                return True
            if wall - self.started > STARTUP_TIMEOUT and opts.autostart:
                late = sorted(n for n in self.scenario.names
                              if monitor.states.get(n) != "waiting")
                print(f"vtube-launch: agents not ready after {STARTUP_TIMEOUT:g} s: {late}",
                      file=sys.stderr)
                return False
            self._news(None)
            if self._crashed():
                return False
        return False

    def fly(self, duration: float) -> None:
        """From go until every living agent is done plus ``FINISH_MARGIN``, ``duration``
        [s] after go, simulated time standing still, a crash or an interrupt; the progress
        line on the way."""
        monitor, opts = self.live, self.opts
        if self.go_at is None:
            raise RuntimeError("vtube-launch: fly before go")
        go_at: float = self.go_at
        tty = opts.progress and sys.stderr.isatty()
        done_at: float | None = None
        last_print = 0.0
        still = (monitor.now(), time.monotonic())  # when the run's time last moved
        while not self.interrupted:
            step_nodes(self.spinner, [monitor], max_wait=0.05)
            now, wall = monitor.now(), time.monotonic()
            if now != still[0]:
                still = (now, wall)
            if opts.sim_clock and wall - still[1] > STALL_LIMIT + opts.lockstep_timeout:
                print(f"vtube-launch: simulated time stood still at {now:.3f} s for "
                      f"{wall - still[1]:.1f} s: stopping", file=sys.stderr)
                break
            if monitor.go_time is not None:
                # On the sim clock go takes effect a little after it was said: from then.
                go_at = self.go_at = monitor.go_time
            elapsed = now - go_at
            self._news(elapsed)
            if not self.snapshot and wall - self.go_wall >= STEADY_AFTER:
                self.snapshot, self.snapshot_at = self.sup.cpu_seconds(), time.monotonic()
            if done_at is None and monitor.all_done(self.dead, go_at):
                done_at = elapsed
            if (done_at is not None and elapsed >= done_at + FINISH_MARGIN) or \
                    elapsed >= duration or self._crashed():
                break
            if opts.progress and elapsed - last_print >= (0.5 if tty else 5.0):
                last_print = elapsed
                print(monitor.line(elapsed, _factor(elapsed, wall - self.go_wall), self.dead),
                      end="\r" if tty else "\n", file=sys.stderr, flush=True)

    def stop(self) -> None:
        """The last progress line and the run's figures, then every child stopped, the
        recorder last."""
        end_wall = time.monotonic()
        flown = 0.0
        if self.go_at is not None:
            flown = self.live.now() - self.go_at
            self.factor = _factor(flown, end_wall - self.go_wall)
        if self.opts.progress:
            print(self.live.line(flown, self.factor, self.dead), file=sys.stderr)
        self.crashed = self.sup.crashed()
        self.usage = self.sup.usage(self.snapshot, time.monotonic() - self.snapshot_at)
        self.sup.stop([c for c in self.sup.children if c is not self.recorder])
        self.sup.stop([c for c in (self.recorder,) if c is not None])

    def close(self) -> None:
        """Whatever happened: the monitor and ROS shut down, every child stopped."""
        if self.monitor is not None:
            self.monitor.destroy_node()
        rclpy.try_shutdown()
        self.sup.stop(self.sup.children)

    def report(self) -> tuple[int, dict | None]:
        """The crashes named, the report of the recorded bag; ``(exit code, summary)``."""
        out, scenario, opts = self.out, self.scenario, self.opts
        crashed = self.crashed + [c for c in self.sup.crashed() if c not in self.crashed]
        for c in crashed:
            print(f"vtube-launch: {c.name} crashed with exit code {c.process.returncode}; "
                  f"see {out / 'logs' / (c.name + '.log')}", file=sys.stderr)
        bag = out / "bag"
        summary = None
        if (bag / "metadata.yaml").exists():
            summary = write_report(bag, out, scenario, extra={
                "crashed": [c.name for c in crashed], "ros_domain_id": self.domain,
                "executor": opts.executor,
                "control_rate": opts.control_rate or scenario.sim.control_rate
                or DEFAULT_CONTROL_RATE, "agents_per_process": opts.agents_per_process,
                "loop": scenario.sim.changed(), "agents_told": scenario.agent.changed(),
                "process_usage": self.usage, "agent_diagnostics": read_agent_diagnostics(bag),
                "clock": opts.clock, "real_time_factor": self.factor}, dead=self.dead)
        else:
            print(f"vtube-launch: the recorder left no complete bag in {bag}", file=sys.stderr)
        code = 130 if self.interrupted else (1 if crashed or summary is None else 0)
        return code, summary

    # ------------------------------------------------------------------ helpers
    def _crashed(self) -> bool:
        """Whether a critical child crashed. After go the tube server is no longer needed
        (the agents and the recorder have the latched tube, exit area and command): its
        death is news, not the end."""
        return any(c.critical and not (c.name == "tube_server" and self.go_at is not None)
                   for c in self.sup.crashed())

    def _news(self, elapsed: float | None) -> None:
        """What happened since the last look, named at once (:func:`_news`; on the wall
        clock also :func:`_sim_news`); ``elapsed`` since go [s], None before."""
        _news(self.sup, self.hosts, self.live, self.dead, self.exited, elapsed)
        if not self.opts.sim_clock:
            _sim_news(self.live, self.quiet, elapsed)


def _news(sup: Supervisor, hosts: dict, monitor: Monitor, dead: dict, exited: set,
          elapsed: float | None) -> None:
    """Name at once, in one line each, the agents lost since the last look: a process of
    agents that exited, agents the sim names dead or silent; those heard again; and a
    node of the graph's that exited. Adds to (and takes from) ``dead``; ``exited`` holds
    the processes already told of."""
    at = "before go" if elapsed is None else f"at t = {elapsed:.3f} s"
    for child in sup.children:
        names = hosts.get(child.name, ())
        code = child.process.poll()
        if code is None or child.stopping or child.name in exited:
            continue
        exited.add(child.name)
        what = f"its process {child.name} exited with code {code} {at}"
        if not names:  # a node of the graph's (the tube server after go)
            print(f"vtube-launch: {child.name} exited with code {code} {at}; the flight goes "
                  f"on", file=sys.stderr, flush=True)
            continue
        dead.update(dict.fromkeys(names, what))
        monitor.forget(names)
        print(f"vtube-launch: dead: {', '.join(names)}: {what}; its vehicles stop on their "
              f"failsafe; the flight goes on", file=sys.stderr, flush=True)
    for name in [n for n, what in dead.items() if "its process" in what and n in monitor.heard
                 and n not in monitor.sim_lost]:
        # An agent of a dead process that reports again (restarted by hand): back.
        del dead[name]
        print(f"vtube-launch: {name} is back {at}", file=sys.stderr, flush=True)
    # The sim's news, one line per reason (a host that stalls loses all its agents at once).
    lost: dict[str, list[str]] = {}
    for name, what in monitor.sim_lost.items():
        if name not in dead:
            dead[name] = f"{what} {at}"
            lost.setdefault(what, []).append(name)
    for what, names in lost.items():
        print(f"vtube-launch: dead: {', '.join(names)}: {what} {at}; the flight goes on",
              file=sys.stderr, flush=True)
    for name in [n for n, what in dead.items() if what.startswith("the sim hears")]:
        if name not in monitor.sim_lost:
            del dead[name]
            print(f"vtube-launch: {name} commands again {at}", file=sys.stderr, flush=True)


def _sim_news(monitor: Monitor, quiet_since: list, elapsed: float | None) -> None:
    """On the wall clock: name at once the sim's ground truth stopping for
    ``SIM_QUIET`` (a stalled sim or motion capture: the agents hover on stale poses), and
    its return. ``quiet_since`` holds when it stopped [s, wall], or nothing."""
    if monitor.truth_at is None or elapsed is None:
        return
    gap = time.monotonic() - monitor.truth_at
    if gap > SIM_QUIET and not quiet_since:
        quiet_since.append(monitor.truth_at)
        print(f"vtube-launch: the sim's poses stopped {gap:.1f} s ago at t = {elapsed:.3f} s;"
              f" the agents hover on stale poses", file=sys.stderr, flush=True)
    elif gap <= SIM_QUIET and quiet_since:
        print(f"vtube-launch: the sim's poses are back after "
              f"{monitor.truth_at - quiet_since.pop():.1f} s", file=sys.stderr, flush=True)


def _factor(simulated: float, wall: float) -> float | None:
    """The achieved real-time factor: simulated time over the wall time it took."""
    return simulated / wall if wall > 0 else None


def _write_scenario(source: Path, scenario: Scenario, path: Path) -> None:
    """The source scenario file with its sim and agents sections as overridden."""
    data = yaml.safe_load(source.read_text())
    data["sim"] = {k: v for k, v in scenario.sim.as_dict().items() if v is not None}
    data["agents"] = {**data["agents"], **scenario.agent.changed()}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="vtube-launch",
        description="Run a scenario on real ROS 2: tube server, sim, recorder and one agent "
                    "process per agent; write DIR/bag, DIR/summary.json, figures, DIR/logs.")
    parser.add_argument("scenario", type=Path, help="scenario YAML file")
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--duration", type=float, help="longest run [s] (default: scenario)")
    parser.add_argument("--control-rate", type=float,
                        help="agents' control rate [Hz] (default: the scenario's sim "
                             f"control_rate, else {DEFAULT_CONTROL_RATE:g})")
    parser.add_argument("--executor", choices=("events", "single"), default="events")
    parser.add_argument("--agents-per-process", type=int, default=1,
                        help="host this many agent nodes per process (default 1: one process "
                             "per agent)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                        help="override a key of the scenario's sim or agents section, e.g. "
                             "--set sim.latency=0.03 --set agents.latency_bound=0.03")
    parser.add_argument("--no-autostart", action="store_true",
                        help="agents wait for go: print the vtube-ctl line to type instead of "
                             "saying go when every agent is ready")
    parser.add_argument("--foxglove", type=int, metavar="PORT",
                        help="also serve a live view in Foxglove on ws://127.0.0.1:PORT")
    parser.add_argument("--discovery-server", type=int, metavar="PORT",
                        help="start a Fast DDS discovery server on this UDP port and have "
                             "every process discover through it (no multicast)")
    parser.add_argument("--agent-nice", type=int, default=AGENT_NICE, metavar="N",
                        help="run the agent processes N nice steps below the sim, recorder "
                             f"and tube server (default {AGENT_NICE}: a saturated computer "
                             "slows its agents, not the world or the record; 0: all equal)")
    parser.add_argument("--no-agent-poses", action="store_true",
                        help="leave each agent's /<name>/pose (on the sim clock "
                             "/vtube/bodies) out of the bag (the sim's ground truth and "
                             "/vtube/poses hold the flight)")
    parser.add_argument("--flight-log", action="store_true",
                        help="every agent writes what it believed at each step (own "
                             "estimate, guard horizon, smallest gap, command) to "
                             "DIR/logs/<name>.flightlog.npz when it stops")
    parser.add_argument("--clock", choices=("sim", "wall"), default="sim",
                        help="sim (default): the sim owns simulated time and steps in lockstep "
                             "with the agents, so load changes how long a run takes, not what "
                             "it does; wall: every node on the wall clock, as in a lab")
    parser.add_argument("--real-time-factor", type=float, default=1.0, metavar="R",
                        help="sim clock: simulated seconds per wall second where the machine "
                             "keeps up (default 1; 0: as fast as lockstep allows)")
    parser.add_argument("--lockstep-timeout", type=float, default=3.0, metavar="S",
                        help="sim clock: an agent silent this long [s, wall] is declared dead "
                             "and the run goes on (default 3)")
    parser.add_argument("--quiet", action="store_true", help="no progress line")
    args = parser.parse_args(argv)
    # This process joins the run's domain for its monitor: localhost discovery only.
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        code, summary = run(args.scenario, args.out, Options(
            duration=args.duration, control_rate=args.control_rate, executor=args.executor,
            agents_per_process=args.agents_per_process, progress=not args.quiet,
            overrides=tuple(args.set), autostart=not args.no_autostart,
            foxglove=args.foxglove, discovery_server=args.discovery_server,
            agent_nice=args.agent_nice, agent_poses=not args.no_agent_poses,
            flight_log=args.flight_log, clock=args.clock,
            real_time_factor=args.real_time_factor, lockstep_timeout=args.lockstep_timeout))
    except (ScenarioError, TubeError, ValueError, RuntimeError) as exc:
        print(f"vtube-launch: error: {exc}", file=sys.stderr)
        return 2
    if summary is not None:
        print(summary_line(summary, args.out))
    return code


if __name__ == "__main__":
    sys.exit(main())
