"""End to end: the paper's simulation through the batch simulator, judged from its bag by
metrics recomputed here from the recorded poses; the command-line tools' error paths."""

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml
from judge import judge_bag
from rosbags.highlevel import AnyReader

from vtube_msgs_py.scenario import load_scenario
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST, LOOPS
from vtube_sim.real_loop import RealLoop

PAPER = load_scenario("config/paper_sim.yaml")


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    summary = simulate(PAPER, out, progress=False)
    return out, summary


def test_paper_scenario_passes_safely_judged_from_the_bag(paper_run):
    out, _ = paper_run
    traj, passed, min_pair, min_boundary = judge_bag(out / "bag")
    assert traj.names == list(PAPER.names)
    times = traj.times[traj.names[0]]
    assert all(np.array_equal(traj.times[n], times) for n in traj.names)
    assert np.median(np.diff(times)) == pytest.approx(0.01)  # 100 Hz poses
    np.testing.assert_allclose(np.stack([traj.positions[n][0] for n in traj.names]),
                               PAPER.positions)
    assert passed.all(), "every one of the 20 agents crosses the finishing line"
    assert min_pair > 2 * PAPER.safety_radius
    assert min_boundary > PAPER.safety_radius
    # The 3.0 m/s group starts last and overtakes: some fast agent finishes before a slow one.
    t_n, line = traj.tube.forward_normals[-1], traj.tube.forward_normals[-1] @ traj.tube.left[-1]
    first = np.array([traj.times[n][np.argmax(traj.positions[n] @ t_n >= line)]
                      for n in traj.names])
    fast, slow = PAPER.max_speeds == 3.0, PAPER.max_speeds == 0.9
    assert first[fast].min() < first[slow].max()


def test_summary_and_figures(paper_run):
    out, summary = paper_run
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk == summary
    assert summary["agents"] == 20 and summary["passed"] == 20 and summary["all_passed"]
    assert summary["completion_time"] == pytest.approx(max(summary["pass_times"].values()))
    assert 30.0 < summary["completion_time"] < 50.0
    assert summary["min_pair_distance"] > 1.0 and summary["min_boundary_distance"] > 0.5
    assert summary["pair_violation_samples"] == 0 == summary["boundary_violation_samples"]
    assert summary["safety_radius"] == 0.5
    assert 0 < summary["compute_time_per_step"] < 0.01
    for name in ("snapshots.png", "distances.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_bag_is_mcap_rosbag2_version_9(paper_run):
    out, _ = paper_run
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())
    meta = meta["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap"
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/vtube/tube"]["message_count"] == 1
    assert topics["/vtube/tube"]["topic_metadata"]["type"] == "geometry_msgs/msg/PolygonStamped"
    tube_qos = topics["/vtube/tube"]["topic_metadata"]["offered_qos_profiles"]
    assert "transient_local" in str(tube_qos)
    assert topics["/agent_0/pose"]["topic_metadata"]["type"] == "geometry_msgs/msg/PoseStamped"
    assert topics["/agent_19/cmd_vel"]["topic_metadata"]["type"] == "geometry_msgs/msg/Twist"
    assert topics["/agent_0/pose"]["message_count"] == topics["/agent_0/cmd_vel"]["message_count"]


def _cli(*args):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True,
                          timeout=300)


def test_report_cli_reproduces_the_batch_summary(paper_run, tmp_path):
    out, summary = paper_run
    res = _cli("vtube_analysis.report", str(out / "bag"), "--out", str(tmp_path),
               "--scenario", "config/paper_sim.yaml")
    assert res.returncode == 0, res.stderr
    again = json.loads((tmp_path / "summary.json").read_text())
    for key in ("passed", "completion_time", "pass_times", "min_pair_distance",
                "min_boundary_distance"):
        assert again[key] == summary[key]
    assert again["compute_time_per_step"] is None
    assert "20/20 passed" in res.stdout


@pytest.mark.parametrize("args, message", [
    (("vtube_sim.batch", "missing.yaml", "--out", "{tmp}/x"), "missing.yaml: cannot read"),
    (("vtube_sim.batch", "config/paper_lab.yaml", "--out", "{tmp}/x", "--dt", "-1"),
     "--dt: must be finite and > 0, got -1"),
    (("vtube_analysis.report", "{tmp}", "--out", "{tmp}/r"), "not a readable rosbag2"),
    (("vtube_analysis.report", "{tmp}/nothing", "--out", "{tmp}/r"), "no such bag"),
    (("vtube_sim.batch", "config/paper_lab.yaml", "--out", "{tmp}/x", "--controller", "ufo"),
     "controller.law: must be one of"),
])
def test_cli_errors_are_one_line(tmp_path, args, message):
    res = _cli(*(a.format(tmp=tmp_path) for a in args))
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr


def test_batch_never_overwrites_a_bag(tmp_path):
    (tmp_path / "bag").mkdir()
    res = _cli("vtube_sim.batch", "config/paper_lab.yaml", "--out", str(tmp_path), "--quiet")
    assert res.returncode == 2 and "already exists" in res.stderr
    assert list((tmp_path / "bag").iterdir()) == []


def test_lab_scenario_with_both_laws(tmp_path):
    lab = load_scenario("config/paper_lab.yaml")
    for law in ("modified", "panel"):
        s = simulate(lab, tmp_path / law, law=law, progress=False)
        assert s["all_passed"] and s["controller"] == law
        assert s["min_pair_distance"] > 2 * lab.safety_radius
        assert s["min_boundary_distance"] > lab.safety_radius


NO_ROS = """
import sys
BLOCKED = ("rclpy", "rosidl", "rmw", "rcl_interfaces", "builtin_interfaces", "std_msgs",
           "geometry_msgs", "diagnostic_msgs", "visualization_msgs", "std_srvs")
class NoRos:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0].startswith(BLOCKED):
            raise ImportError(f"no ROS here: {name}")
sys.meta_path.insert(0, NoRos())
try:
    import rclpy  # noqa
except ImportError:
    pass
else:
    raise SystemExit("rclpy imported")
from vtube_analysis.report import main
sys.exit(main(sys.argv[1:]))
"""


def test_report_runs_where_ros_cannot_be_imported(paper_run, tmp_path):
    out, summary = paper_run
    res = subprocess.run([sys.executable, "-c", NO_ROS, str(out / "bag"), "--out",
                          str(tmp_path), "--scenario", "config/paper_sim.yaml"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    again = json.loads((tmp_path / "summary.json").read_text())
    assert again["min_pair_distance"] == summary["min_pair_distance"]
    assert again["completion_time"] == summary["completion_time"]


def _recorded(bag):
    """Every message of a bag but the latched ones, as (topic, time from the first, bytes
    after the header stamp): two runs' bags differ only in their wall-clock epoch."""
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if not c.topic.startswith("/vtube/")]
        msgs = [(c.topic, t, raw) for c, t, raw in reader.messages(connections=conns)]
    t0 = msgs[0][1]
    # A PoseStamped's stamp is bytes 4..12: leave it out (the time from the first is kept).
    return [(topic, t - t0, bytes(raw[12:]) if topic.endswith("/pose") else bytes(raw))
            for topic, t, raw in msgs]


@pytest.mark.parametrize("name, hosting, duration", [("lab_park", 1, None),
                                                     ("slow_crowd", 3, 6.0)])
@pytest.mark.slow
def test_a_batched_real_loop_is_the_loop_stepped_as_it_comes(tmp_path, name, hosting,
                                                             duration, monkeypatch):
    """The real loop computes every step between two deliveries in one call and plays the
    world back: the bag is the one of stepping each agent as it comes, to the bit (the
    harshest campaign loop: noise, dropout, latency, lag, a start spread)."""
    scenario = load_scenario(f"config/{name}.yaml")
    loop = replace(scenario.sim, **LOOPS[HARSHEST], agents_per_process=hosting)
    runs = []
    for b in (True, False):
        monkeypatch.setattr(RealLoop, "batched", b)
        runs.append(simulate(scenario, tmp_path / str(b), duration, loop=loop,
                             progress=False))
    assert runs[0]["steps"] == runs[1]["steps"] > 100 * scenario.n_agents
    batched, alone = (_recorded(tmp_path / str(b) / "bag") for b in (True, False))
    assert len(batched) > 1000 and batched == alone
    if duration is None:
        assert runs[0]["parked"] == scenario.n_agents


def _still_samples(bag, until: float) -> int:
    """Ground-truth samples, from 0.5 s after go to ``until`` [s], at which a vehicle has not
    moved since the sample before, summed over the vehicles."""
    from vtube_analysis.bag import read_trajectories

    traj = read_trajectories(bag)
    t = traj.times[traj.names[0]]
    p = np.stack([traj.positions[n] for n in traj.names], axis=1)
    still = np.abs(np.diff(p, axis=0)).max(axis=2) == 0.0
    window = (t[1:] > (traj.go or 0.0) + 0.5) & (t[1:] < until)
    return int(still[window].sum())


@pytest.mark.slow
def test_a_stalled_process_slows_its_agents_and_the_failsafe_stops_its_vehicles(tmp_path):
    """An overloaded host, on purpose: each of two processes that compute the agents stalls
    for 0.6 s, on average every 2 s. The vehicles hold each command until their failsafe
    (``cmd_timeout``) stops them, the agents slow down, and the whole flight stays outside
    ``2 r_s`` and ``r_s`` of the walls, judged on ground truth from the bag. Without the
    failsafe no vehicle stands still while its process stalls."""
    scenario = load_scenario("config/lab_park.yaml")
    base = {**LOOPS["50 Hz"], "agents_per_process": 2}
    plain = simulate(scenario, tmp_path / "plain", loop=replace(scenario.sim, **base),
                     progress=False)
    stalled = {**base, "stall_every": 2.0, "stall_length": 0.6}
    runs = {name: simulate(scenario, tmp_path / name, loop=replace(
        scenario.sim, **stalled, **extra), progress=False)
        for name, extra in (("failsafe", {"cmd_timeout": 0.2}), ("held", {}))}
    s = runs["failsafe"]
    assert s["flight_pair_violation_samples"] == 0
    assert s["flight_boundary_violation_samples"] == 0
    assert s["parked"] == scenario.n_agents
    assert s["completion_time"] > plain["completion_time"] + 1.0
    # Until the first agents arrive (4 s before the last), every vehicle flies: a still
    # one is one whose failsafe holds it (0.4 s of each 0.6 s stall, 100 records a second).
    until = plain["completion_time"] - 4.0
    assert _still_samples(tmp_path / "failsafe" / "bag", until) > 40
    assert _still_samples(tmp_path / "held" / "bag", until) == 0
    assert _still_samples(tmp_path / "plain" / "bag", until) == 0


@pytest.mark.parametrize("key", ["stall_every", "link_burst_share"])
def test_stalls_and_link_bursts_need_the_real_loop(key):
    from vtube_msgs_py.settings import LoopSettings

    with pytest.raises(ValueError, match=f"sim.{key}: needs a control_rate .*got 0.5 without"):
        LoopSettings(**{key: 0.5})
    LoopSettings(control_rate=50.0, **{key: 0.5})


def test_a_link_burst_of_no_length_changes_nothing_and_a_long_one_delays_the_vehicles(
        tmp_path):
    """Every command sent through the late link (``link_burst_share`` 1) but none late
    (``link_burst`` 0): the same run, to the bit. Up to 0.3 s late: the vehicles act on
    the first commands later than they were sent."""
    scenario = load_scenario("config/lab_park.yaml")
    base = {**LOOPS["50 Hz"], "agents_per_process": 2}
    worlds = {"plain": {}, "none late": {"link_burst_share": 1.0, "link_burst": 0.0},
              "late": {"link_burst_share": 1.0, "link_burst": 0.3}}
    for name, extra in worlds.items():
        simulate(scenario, tmp_path / name, 3.0, loop=replace(scenario.sim, **base, **extra),
                 progress=False)
    plain, none_late, late = (_recorded(tmp_path / name / "bag") for name in worlds)
    assert len(plain) > 1000 and none_late == plain

    def first_moving(records):  # a Twist's CDR after its 4-byte header: all zeros at rest
        return min(t for topic, t, raw in records
                   if topic.endswith("/cmd_vel") and any(raw[4:]))
    assert first_moving(late) > first_moving(plain)
