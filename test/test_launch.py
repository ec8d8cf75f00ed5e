"""End to end through real DDS with the launcher (the lab scenario, 4 agent processes),
judged from the recorded bag; a killed agent; the recorder's bag after SIGTERM; Ctrl-C;
and the colcon build of src/ into a ROS 2 workspace layout."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from judge import judge_bag, judge_flight, recorded_counts
from procs import children

from vtube_agent import flight_log
from vtube_analysis.bag import read_trajectories
from vtube_bringup.environment import pick_domain_id, ros_environment
from vtube_bringup.launch import AGENT_NICE
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.topics import TUBE_TOPIC, pose_topic

pytestmark = pytest.mark.live

LAB = load_scenario("config/paper_lab.yaml")
LAUNCH = [sys.executable, "-m", "vtube_bringup.launch"]


#: The lab flown whole: into its exit area, parked, at rest (the other launched flights
#: below fly paper_lab.yaml, which has none: its agents fly on).
PARK = load_scenario("config/lab_park.yaml")


def _topic_counts(bag: Path) -> dict:
    """Messages per topic of a closed bag, from its metadata.yaml."""
    import yaml
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    return {t["topic_metadata"]["name"]: t["message_count"]
            for t in meta["rosbag2_bagfile_information"]["topics_with_message_count"]}


@pytest.fixture(scope="module")
def lab_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lab") / "run"
    res = subprocess.run([*LAUNCH, str(Path("config/lab_park.yaml")), "--out", str(out),
                          "--quiet", "--real-time-factor", "0"], capture_output=True,
                         text=True, timeout=300)
    return out, res


def test_lab_scenario_through_dds_is_complete_and_safe(lab_run):
    out, res = lab_run
    assert res.returncode == 0, res.stderr
    assert "after the finishing line: park in the exit area, 4 slots for 4 agents" in res.stderr
    assert res.stderr.count("agents ready after") == 1  # said once, however long the echo
    traj, passed, min_pair, min_boundary = judge_bag(out / "bag")
    assert traj.names == list(LAB.names)
    assert passed.all()
    assert min_pair > 2 * LAB.safety_radius
    assert min_boundary > LAB.safety_radius
    # The whole flight, from the first pose to rest, judged here from the bag: every pair,
    # the walls (the entry and the exit area's edges too), everybody parked and at rest.
    area = PARK.exit_area
    j = judge_flight(out / "bag", slots=(area.polygon, area.slots, PARK.safety_radius))
    assert j["min_pair"] > 2 * PARK.safety_radius
    assert j["min_walls"] > PARK.safety_radius
    assert j["parked"] == PARK.n_agents and j["final_speed"] < 0.05
    summary = json.loads((out / "summary.json").read_text())
    assert summary["all_passed"] and summary["crashed"] == []
    assert summary["parked"] == PARK.n_agents and summary["rest_time"] is not None
    # The agents yield the CPU to the world and the record (AGENT_NICE steps below them).
    usage = summary["process_usage"]
    assert {usage[n]["nice"] - usage["sim"]["nice"] for n in PARK.names} == {AGENT_NICE}
    assert usage["recorder"]["nice"] == usage["sim"]["nice"] == usage["tube_server"]["nice"]
    if usage["sim"]["autogroup_nice"] is not None:  # and so do their sessions' groups
        assert {usage[n]["autogroup_nice"] for n in PARK.names} == {AGENT_NICE}
        assert {usage[n]["autogroup_nice"] for n in ("recorder", "sim", "tube_server")} == {0}
    # It stopped once all were parked, long before the scenario's duration after go (the
    # bag also holds the start-up before go, long on a loaded machine).
    assert summary["duration"] - summary["go_time"] < PARK.duration
    assert {v["state"] for v in summary["agent_diagnostics"].values()} == {"parked"}
    for name in ("snapshots.png", "distances.png"):
        assert (out / name).stat().st_size > 10_000
    logs = sorted(p.name for p in (out / "logs").iterdir())
    assert logs == sorted([f"{n}.log" for n in LAB.names]
                          + ["recorder.log", "sim.log", "tube_server.log"])
    # Judged on the simulator's ground truth, which the bag holds.
    assert summary["judged_on"] == "ground truth" and traj.source == "ground truth"
    # Every agent reported on /diagnostics, running its control job (the rate it holds on a
    # loaded machine is a benchmark figure: make bench-graph).
    diags = summary["agent_diagnostics"]
    assert sorted(diags) == sorted(LAB.names)
    for values in diags.values():
        assert np.isfinite(float(values["control_period_median_ms"]))


def test_the_lab_lands_each_drone_once_in_its_slot(tmp_path):
    """on_arrival land, live: each agent parks, asks its vehicle to land exactly once
    (std_msgs/Empty on /<name>/land, recorded), and reports landed."""
    out = tmp_path / "run"
    res = subprocess.run([*LAUNCH, "config/lab_park.yaml", "--out", str(out), "--quiet",
                          "--set", "agents.on_arrival=land", "--flight-log",
                          "--real-time-factor", "0"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    topics = _topic_counts(out / "bag")
    assert {n: topics.get(f"/{n}/land") for n in PARK.names} == {n: 1 for n in PARK.names}
    # --flight-log: each agent wrote what it believed, step by step, when it stopped: gaps
    # to its neighbours, positive here (the pairs stay 1.25 x 2 r_s apart), and commands
    # within its speed.
    for name in PARK.names:
        log = flight_log.load(out / "logs" / f"{name}.flightlog.npz")
        assert log["name"] == name and len(log["t"]) > 200
        seen = np.isfinite(log["gap"])
        assert seen.any() and np.all(log["gap"][seen] > -1e-9)
        assert np.all(np.hypot(log["vx"], log["vy"]) <= PARK.max_speeds[0] + 1e-9)
    summary = json.loads((out / "summary.json").read_text())
    assert {v["state"] for v in summary["agent_diagnostics"].values()} == {"landed"}
    area = PARK.exit_area
    j = judge_flight(out / "bag", slots=(area.polygon, area.slots, PARK.safety_radius))
    assert j["min_pair"] > 2 * PARK.safety_radius and j["parked"] == PARK.n_agents


def test_bag_holds_every_vtube_topic(lab_run):
    out, _ = lab_run
    topics = _topic_counts(out / "bag")
    assert topics["/vtube/tube"] >= 1 and topics["/vtube/tube_markers"] >= 1
    assert topics["/vtube/exit"] >= 1 and topics["/vtube/exit_slots"] >= 1
    assert topics["/vtube/poses"] > 500 and topics["/diagnostics"] > 10
    # On the sim clock the agents' own poses are the sim's one message a frame, and each
    # process sends its commands of an instant in one message: no topic per agent.
    assert topics["/vtube/bodies"] > 500
    assert topics["/vtube/sim_commands"] > 200 * LAB.n_agents
    assert not any(topic.endswith(("/pose", "/cmd_vel")) for topic in topics), topics


def _read_stderr(proc) -> tuple[list, threading.Thread]:
    """The launcher's stderr lines as they come (a thread reads them into the list)."""
    lines = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    return lines, reader


def _wait_for_go(lines: list, timeout: float = 120.0) -> None:
    """Until the launcher has said go (on a loaded machine start-up takes long: poll for
    it, do not sleep a fixed time)."""
    deadline = time.monotonic() + timeout
    while not any("ready after" in line for line in lines) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert any("ready after" in line for line in lines), "".join(lines)


def test_killed_agent_the_others_go_on_and_the_sim_holds_it(tmp_path):
    """On the wall clock, an agent killed in flight: the others fly on and pass, the sim
    holds it still. Its kill waits for the launcher's go (on a loaded machine start-up
    takes long: killed before go, nobody flies)."""
    out = tmp_path / "run"
    proc = subprocess.Popen([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet",
                             "--duration", "30", "--clock", "wall"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    lines, reader = _read_stderr(proc)
    try:
        _wait_for_go(lines)
        victim = next((pid for pid, cmd in children(proc.pid)
                       if "vtube_agent.node" in cmd and "__node:=agent_2" in cmd), None)
        assert victim is not None
        time.sleep(4.0)  # let it fly a while first
        os.kill(victim, signal.SIGKILL)
        killed_at = time.time()
        proc.wait(timeout=120)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(lines)
    assert proc.returncode == 1, err
    assert "agent_2 crashed" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["crashed"] == ["agent_2"]
    assert summary["pass_times"]["agent_2"] is None
    assert all(summary["pass_times"][n] is not None for n in ("agent_0", "agent_1", "agent_3"))
    traj = read_trajectories(out / "bag")
    times = traj.times["agent_2"] + traj.t0
    after = traj.positions["agent_2"][times > killed_at + 0.5]
    before = traj.positions["agent_2"][times < killed_at - 1.0]
    assert len(after) > 100
    assert np.ptp(after, axis=0).max() < 1e-9, "the sim holds a silent agent still"
    assert np.linalg.norm(before[-1] - before[0]) > 0.5, "it had been flying"
    assert children(proc.pid) == []


def test_ctrl_c_stops_everything_and_keeps_a_complete_bag(tmp_path):
    """Ctrl-C in flight: once the launcher has said go (on a loaded machine that may take
    long: poll for it, do not sleep a fixed time), everything stops and the bag holds
    what was received, the latched tube included."""
    out = tmp_path / "run"
    proc = subprocess.Popen([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines, reader = _read_stderr(proc)
    _wait_for_go(lines)
    time.sleep(2.0)  # in flight
    kids = [pid for pid, _ in children(proc.pid)]
    assert len(kids) == 3 + LAB.n_agents
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=120)
    reader.join(timeout=10)
    err = "".join(lines)
    assert proc.returncode == 130, err
    for pid in kids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(
            f"/proc/{pid}/status").read_text().lower()
    traj = read_trajectories(out / "bag")
    assert sorted(traj.names) == sorted(LAB.names)
    assert (out / "summary.json").exists()


def _holds_tube_and_poses(counts: dict) -> bool:
    return counts.get(TUBE_TOPIC, 0) > 0 and all(
        counts.get(pose_topic(n), 0) > 120 for n in LAB.names)


def test_recorder_bag_is_readable_after_sigterm(tmp_path):
    env = ros_environment(pick_domain_id())
    bag = tmp_path / "bag"
    rec = subprocess.Popen([sys.executable, "-m", "vtube_bringup.recorder", "--ros-args", "-p",
                            f"out:={bag}", "-p", "agents:=[agent_0,agent_1,agent_2,agent_3]"],
                           env=env, stderr=subprocess.PIPE, text=True)
    sim = subprocess.Popen([sys.executable, "-m", "vtube_sim.sim_node", "--ros-args", "-p",
                            "scenario_file:=config/paper_lab.yaml"], env=env)
    server = subprocess.Popen([sys.executable, "-m", "vtube_tube_server.node", "--ros-args",
                               "-p", "tube_file:=config/paper_lab.yaml"], env=env)
    try:
        # On a loaded machine the three may take long to start and find each other: poll
        # the bag on disk until it holds the latched tube and a second of every pose.
        deadline = time.monotonic() + 120
        while not _holds_tube_and_poses(counts := recorded_counts(bag, tmp_path)):
            assert time.monotonic() < deadline, counts
            time.sleep(0.5)
        rec.send_signal(signal.SIGTERM)
        _, err = rec.communicate(timeout=30)
        assert rec.returncode == 0, err
    finally:
        for p in (sim, server, rec):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(timeout=30)
    traj = read_trajectories(bag)
    assert traj.names == list(LAB.names)
    assert all(len(traj.times[n]) > 100 for n in traj.names)
    np.testing.assert_allclose(traj.positions["agent_0"][0], LAB.positions[0])


@pytest.mark.slow
def test_colcon_builds_a_ros2_workspace(tmp_path):
    colcon = shutil.which("colcon", path=os.path.dirname(sys.executable))
    assert colcon, "colcon-common-extensions is part of the README's set-up"
    res = subprocess.run([colcon, "--log-base", str(tmp_path / "log"), "build",
                          "--base-paths", "src", "--build-base", str(tmp_path / "build"),
                          "--install-base", str(tmp_path / "install")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    install = tmp_path / "install"
    expected = {
        "vtube_msgs_py": [],
        "vtube_agent": ["vtube-agent", "vtube-agent-container"],
        "vtube_planning": [],
        "vtube_tube_server": ["vtube-tube-server"],
        "vtube_sim": ["vtube-sim", "vtube-batch", "vtube-bench"],
        "vtube_analysis": ["vtube-report", "vtube-plan"],
        "vtube_baselines": [],
        "vtube_bringup": ["vtube-launch", "vtube-record"],
    }
    for package, executables in expected.items():
        prefix = install / package
        assert (prefix / "share/ament_index/resource_index/packages" / package).exists()
        assert (prefix / "share" / package / "package.xml").exists()
        for exe in executables:
            path = prefix / "lib" / package / exe
            assert path.exists() and os.access(path, os.X_OK), path


def test_lab_scenario_in_a_real_loop_through_dds_is_safe(tmp_path):
    """The sim at 30 ms latency, 5 % dropout and a 0.15 s response, agents told: judged on
    the sim's ground truth from the bag. Recorded without the agents' pose topics
    (``--no-agent-poses``): the ground truth and ``/vtube/poses`` still hold the flight."""
    out = tmp_path / "run"
    loop = ["--set", "sim.latency=0.03", "--set", "sim.dropout=0.05",
            "--set", "sim.response_time=0.15", "--set", "agents.latency_bound=0.03",
            "--set", "agents.response_time=0.15"]
    res = subprocess.run([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet",
                          "--no-agent-poses", "--real-time-factor", "0", *loop],
                         capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    counts = _topic_counts(out / "bag")
    assert "/vtube/bodies" not in counts, counts
    assert counts["/vtube/poses"] > 500 and counts["/vtube/ground_truth"] > 500
    assert counts["/vtube/sim_commands"] > 200 * LAB.n_agents
    traj, passed, min_pair, min_boundary = judge_bag(out / "bag")
    assert traj.source == "ground truth"
    assert passed.all()
    assert min_pair > 2 * LAB.safety_radius
    assert min_boundary > LAB.safety_radius
    summary = json.loads((out / "summary.json").read_text())
    assert summary["loop"] == {"duration": 40.0, "latency": 0.03, "dropout": 0.05,
                               "response_time": 0.15}
    assert summary["agents_told"] == {"latency_bound": 0.03, "response_time": 0.15}


@pytest.mark.parametrize("item, message", [
    ("sim.latency=-1", "sim.latency: must be finite and >= 0, got -1"),
    ("sim.warp=2", "sim: unknown key 'warp'"),
    ("latency=0.1", "--set: expected sim.KEY=VALUE or agents.KEY=VALUE, got 'latency=0.1'"),
    ("agents.response_time=fast", "agents.response_time: must be a number, got 'fast'"),
    ("agents.on_arrival=park", "agents.on_arrival: 'park' needs an exit area"),
])
def test_launch_overrides_are_checked(tmp_path, item, message):
    res = subprocess.run([*LAUNCH, "config/paper_lab.yaml", "--out", str(tmp_path / "x"),
                          "--set", item], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr
    assert not (tmp_path / "x").exists()


def _free_udp_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        return s.getsockname()[1]


def test_no_autostart_waits_for_the_operators_go(tmp_path):
    """--no-autostart, through a discovery server (--discovery-server): every process
    discovers through the server the launcher starts, and the vtube-ctl line it prints
    carries the variables the operator needs."""
    out, port = tmp_path / "run", _free_udp_port()
    proc = subprocess.Popen([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet",
                             "--no-autostart", "--discovery-server", str(port),
                             "--real-time-factor", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while "vtube-ctl go" not in line:
            line = proc.stderr.readline()
            assert line, "the launcher ended before printing the vtube-ctl line"
        assert f"ROS_DISCOVERY_SERVER=127.0.0.1:{port}" in line
        env_part = line.split("vtube-ctl")[0].split()
        env = dict(os.environ, **dict(item.split("=", 1) for item in env_part))
        ctl = [sys.executable, "-m", "vtube_bringup.ctl"]
        ready = False
        for _ in range(60):  # every agent waiting for go
            res = subprocess.run([*ctl, "status", "--timeout", "2"], env=env,
                                 capture_output=True, text=True, timeout=60)
            rows = [x for x in res.stdout.splitlines() if x.startswith("agent_")]
            if len(rows) == LAB.n_agents and all("waiting for go" in x for x in rows):
                ready = True
                break
        assert ready, res.stdout
        time.sleep(2.0)  # waiting a while: nobody may move
        res = subprocess.run([*ctl, "go"], env=env, capture_output=True, text=True,
                             timeout=60)
        assert res.returncode == 0, res.stderr
        _, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "serving discovery" in (out / "logs" / "discovery_server.log").read_text()
    traj, passed, min_pair, min_boundary = judge_bag(out / "bag")
    assert traj.go is not None and traj.go > 2.0
    # The go is timed by the recorder's receive clock, which may log it a few ms after the
    # agents acted on it (it drains at 100 Hz): nobody moved until 50 ms before that.
    for n in traj.names:
        before = traj.positions[n][traj.times[n] < traj.go - 0.05]
        assert len(before) > 100 and np.ptp(before, axis=0).max() == 0.0, n
    assert passed.all()
    assert min_pair > 2 * LAB.safety_radius and min_boundary > LAB.safety_radius


def test_a_discovery_server_port_in_use_is_refused(tmp_path):
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("0.0.0.0", 0))
        port = s.getsockname()[1]
        res = subprocess.run([*LAUNCH, "config/paper_lab.yaml", "--out", str(tmp_path / "x"),
                              "--discovery-server", str(port)], capture_output=True,
                             text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip() == f"vtube-launch: error: --discovery-server: port {port} is " \
                                 f"not a free UDP port"


@pytest.mark.parametrize("text, nice", [("/autogroup-730 nice 0\n", 0),
                                        ("/autogroup-12 nice 7\n", 7), ("", None)])
def test_an_autogroup_is_read_and_a_process_in_none_has_none(text, nice):
    """The file is empty for a process in the root group (as the CI runner's processes
    are): that is "no autogroup of its own", not an error."""
    from vtube_bringup.supervisor import parse_autogroup

    assert parse_autogroup(text) == nice


def test_a_lowered_child_is_lowered_in_its_sessions_group_too(tmp_path):
    """Each child has a session of its own; where the kernel shares the CPU between
    sessions' autogroups first, a process's nice acts only within its group, so the group
    is lowered too (agents at nice 5 had the sim's weight, and the sim stood still)."""
    from vtube_bringup.supervisor import Supervisor, autogroup_nice

    sup = Supervisor(dict(os.environ), tmp_path / "logs")
    sleep = [sys.executable, "-c", "import time; time.sleep(30)"]
    try:
        lowered = sup.start("lowered", sleep, nice=7)
        plain = sup.start("plain", sleep)
        usage = sup.usage({}, 1.0)
        if usage["plain"]["autogroup_nice"] is None:
            pytest.skip("this kernel gives a new session no autogroup: its nice is all there is")
        assert usage["lowered"]["nice"] - usage["plain"]["nice"] == 7
        assert usage["lowered"]["autogroup_nice"] == 7
        assert usage["plain"]["autogroup_nice"] == 0
        assert autogroup_nice(lowered.process.pid) == 7 and autogroup_nice(plain.process.pid) == 0
    finally:
        sup.stop(sup.children)
    assert "could not lower" not in (tmp_path / "logs" / "lowered.log").read_text()


@pytest.mark.parametrize("nice", ["-1", "20"])
def test_an_agent_niceness_out_of_range_is_refused(tmp_path, nice):
    res = subprocess.run([*LAUNCH, "config/paper_lab.yaml", "--out", str(tmp_path / "x"),
                          "--agent-nice", nice], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2
    assert res.stderr.strip() == f"vtube-launch: error: --agent-nice: must be 0 to 19, got {nice}"
    assert not (tmp_path / "x").exists()


def test_a_saturated_computer_flies_slower_not_into_contact(tmp_path):
    """On the wall clock, the lab flown whole while four busy processes take the two cores
    from it (all four agents in one process, as one laptop hosts them): whatever the
    periods stretch to,
    judged on ground truth from the bag, no pair comes within 2 r_s and no agent within r_s
    of a wall, and all park."""
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(4)]
    try:
        out = tmp_path / "run"
        res = subprocess.run([*LAUNCH, "config/lab_park.yaml", "--out", str(out), "--quiet",
                              "--agents-per-process", "4", "--clock", "wall"],
                             capture_output=True, text=True, timeout=600)
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert res.returncode == 0, res.stderr
    area = PARK.exit_area
    j = judge_flight(out / "bag", slots=(area.polygon, area.slots, PARK.safety_radius))
    assert j["min_pair"] > 2 * PARK.safety_radius
    assert j["min_walls"] > PARK.safety_radius
    assert j["parked"] == PARK.n_agents
