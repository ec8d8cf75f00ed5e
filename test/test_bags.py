"""Flight records that survive a crash: chunks flushed as they are written, a bag truncated
anywhere recovers to what was flushed before, a recorder killed mid-flight leaves a bag
that vtube-report reads, and a full disk stops the recording but keeps what was written."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from judge import judge_bag, recorded_counts
from procs import children
from rosbags.highlevel import AnyReader

from vtube_analysis.bag import (
    BagError,
    BagWriter,
    is_complete,
    qos_metadata,
    read_trajectories,
    recover,
)
from vtube_msgs_py import cdr
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.topics import AGENT_NAMES_TOPIC, GROUND_TRUTH_TOPIC, TUBE_TOPIC

LAB = load_scenario("config/paper_lab.yaml")
LAUNCH = [sys.executable, "-m", "vtube_bringup.launch"]


def _write_flushed_bag(path: Path, messages: int, flush_every: int):
    """A bag of poses, flushed every ``flush_every`` messages; returns the file sizes after
    each flush and the payloads in order."""
    sizes, payloads = [], []
    bag = BagWriter(path)
    bag.open()
    bag.add_topic("/vtube/tube", "geometry_msgs/msg/PolygonStamped", qos_metadata(True))
    bag.write_raw("/vtube/tube", 1, cdr.encode_polygon_stamped(0, 0, "world",
                                                               LAB.tube.outline()))
    bag.add_topic("/agent_0/pose", "geometry_msgs/msg/PoseStamped", qos_metadata(False))
    for k in range(messages):
        data = cdr.encode_pose_stamped(k // 100, (k % 100) * 10_000_000, "world", 0.01 * k - 2,
                                       0.0)
        bag.write_raw("/agent_0/pose", 10 + k, data)
        payloads.append(data)
        if (k + 1) % flush_every == 0:
            bag.flush()
            sizes.append(((k + 1), (path / "bag.mcap").stat().st_size))
    return bag, sizes, payloads


def test_flushed_chunks_survive_and_a_truncated_bag_recovers_a_prefix(tmp_path):
    bag, sizes, payloads = _write_flushed_bag(tmp_path / "bag", 3000, 250)
    # Never closed: no metadata.yaml, no MCAP summary (as after a SIGKILL).
    source = (tmp_path / "bag" / "bag.mcap").read_bytes()
    assert not is_complete(tmp_path / "bag")
    rng = np.random.default_rng(0)
    for cut in [len(source), *rng.integers(200, len(source), 12)]:
        trial = tmp_path / f"cut{cut}"
        trial.mkdir()
        (trial / "bag.mcap").write_bytes(source[:cut])
        note = recover(trial, tmp_path / f"rec{cut}")
        flushed = max([n for n, size in sizes if size <= cut], default=0)
        if not flushed:  # cut inside the first chunk: nothing had reached the disk yet
            assert note.messages == 0 and note.lost_bytes > 0
            continue
        traj = read_trajectories(tmp_path / f"rec{cut}")
        got = len(traj.times["agent_0"])
        assert got >= flushed, (cut, got, flushed)  # everything flushed before the cut
        assert got <= len(payloads)
        x = traj.positions["agent_0"][:, 0]
        np.testing.assert_allclose(x, 0.01 * np.arange(got) - 2)  # a prefix, in order
        assert note.messages == got + 1  # and the tube
        assert is_complete(tmp_path / f"rec{cut}")


def test_report_reads_an_unclosed_bag_and_says_so(tmp_path):
    _write_flushed_bag(tmp_path / "bag", 1000, 100)
    res = subprocess.run([sys.executable, "-m", "vtube_analysis.report", str(tmp_path / "bag"),
                          "--out", str(tmp_path / "r")], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "was not closed by its writer: recovered 1001 messages" in res.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["recovered"].startswith(str(tmp_path / "bag"))
    res = subprocess.run([sys.executable, "-m", "vtube_analysis.bag_tool", "recover",
                          str(tmp_path / "bag")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and (tmp_path / "bag.recovered" / "metadata.yaml").exists()
    res = subprocess.run([sys.executable, "-m", "vtube_analysis.bag_tool", "recover",
                          str(tmp_path / "bag")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "already exists" in res.stderr, "never overwrites"


@pytest.mark.live
def test_a_recorder_killed_mid_flight_leaves_a_bag_that_is_judged(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([*LAUNCH, "config/paper_lab.yaml", "--out", str(out), "--quiet",
                             "--clock", "wall"],  # judged against the wall time of its kill
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = ""
        while ": go" not in line:  # the launcher says go once everyone is ready
            line = proc.stderr.readline()
            assert line, "the launcher ended before go"
        time.sleep(8.0)
        recorder = next(pid for pid, cmd in children(proc.pid)
                        if "vtube_bringup.recorder" in cmd)
        os.kill(recorder, signal.SIGKILL)
        killed_ns = time.time_ns()
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1 and "recorder crashed" in err
    assert (out / "bag" / "bag.mcap").stat().st_size > 0
    traj, passed, min_pair, min_boundary = judge_bag(out / "bag")
    assert traj.recovered is not None and traj.source == "ground truth"
    # What is lost: from the last message on disk (its log time is the recorder's receive
    # time, wall clock) to the kill.
    note = recover(out / "bag", tmp_path / "recovered")
    with AnyReader([tmp_path / "recovered"]) as reader:
        last_ns = reader.end_time
    assert note.messages > 0 and traj.go is not None
    assert (killed_ns - last_ns) * 1e-9 < 1.5, "at most about a second (one flush) is lost"
    assert min_pair > 2 * LAB.safety_radius and min_boundary > LAB.safety_radius


@pytest.mark.live
@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("mount") is None,
                    reason="mounting a small tmpfs needs root")
def test_a_full_disk_stops_the_recording_and_keeps_what_was_written(tmp_path):
    from vtube_bringup.environment import pick_domain_id, ros_environment

    disk = tmp_path / "small"
    disk.mkdir()
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(disk)], check=True)
    env = ros_environment(pick_domain_id())
    procs = []
    try:
        rec = subprocess.Popen([sys.executable, "-m", "vtube_bringup.recorder", "--ros-args",
                                "-p", f"out:={disk / 'bag'}", "-p",
                                "agents:=[agent_0,agent_1,agent_2,agent_3]"], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs = [rec, subprocess.Popen([sys.executable, "-m", "vtube_tube_server.node",
                                        "--ros-args", "-p", "tube_file:=config/paper_lab.yaml"],
                                       env=env)]
        # The poses fill 256 kB in a second or two: let the latched tube reach the bag
        # first (on a loaded machine the tube server may start later than the sim).
        deadline = time.monotonic() + 90
        while not recorded_counts(disk / "bag", tmp_path).get(TUBE_TOPIC):
            assert time.monotonic() < deadline, "the recorder never got the tube"
            time.sleep(0.5)
        procs.append(subprocess.Popen([sys.executable, "-m", "vtube_sim.sim_node",
                                       "--ros-args", "-p",
                                       "scenario_file:=config/paper_lab.yaml"], env=env))
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and shutil.disk_usage(disk).free > 16_384:
            time.sleep(0.5)
        time.sleep(3.0)
        assert rec.poll() is None, "the recorder stays up"
        rec.send_signal(signal.SIGINT)
        log, _ = rec.communicate(timeout=30)
        assert "recording stopped: cannot write" in log and "No space left" in log
        assert "vtube-bag recover" in log
        note = recover(disk / "bag", tmp_path / "recovered")
        assert note.messages > 100
        traj = read_trajectories(tmp_path / "recovered")
        assert traj.names == list(LAB.names)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(timeout=30)
        subprocess.run(["umount", str(disk)], check=False)


@pytest.mark.parametrize("payload, message", [
    (cdr.encode_pose_stamped(1, 0, "map", 0.5, 0.0), "/agent_0/pose: pose frame 'map' is not "
                                                     "the tube frame 'world'"),
    (cdr.encode_pose_stamped(1, 0, "world", 0.5, 0.0)[:40], "/agent_0/pose: PoseStamped: "
                                                            "40 bytes is too short")])
def test_a_bad_pose_in_a_bag_is_named(tmp_path, payload, message):
    """Poses are decoded from their bytes: one in another frame, or cut short, is a
    one-line error that names its topic, not a wrong trajectory."""
    bag = BagWriter(tmp_path / "bag")
    bag.open()
    bag.add_topic(TUBE_TOPIC, "geometry_msgs/msg/PolygonStamped", qos_metadata(True))
    bag.write_raw(TUBE_TOPIC, 1, cdr.encode_polygon_stamped(0, 0, "world", LAB.tube.outline()))
    bag.add_topic("/agent_0/pose", "geometry_msgs/msg/PoseStamped", qos_metadata(False))
    bag.write_raw("/agent_0/pose", 5, cdr.encode_pose_stamped(0, 0, "world", 0.4, 0.0))
    bag.write_raw("/agent_0/pose", 10, payload)
    bag.close()
    with pytest.raises(BagError, match=message):
        read_trajectories(tmp_path / "bag")


def _truth_bag(path: Path, frames) -> None:
    """A bag of two agents' ground truth: the tube, the names, then ``frames`` (payloads)."""
    bag = BagWriter(path)
    bag.open()
    bag.add_topic(TUBE_TOPIC, "geometry_msgs/msg/PolygonStamped", qos_metadata(True))
    bag.write_raw(TUBE_TOPIC, 1, cdr.encode_polygon_stamped(0, 0, "world", LAB.tube.outline()))
    bag.add_topic(AGENT_NAMES_TOPIC, "std_msgs/msg/String", qos_metadata(True))
    bag.write_raw(AGENT_NAMES_TOPIC, 1, cdr.encode_string("agent_0,agent_1"))
    bag.add_topic(GROUND_TRUTH_TOPIC, "geometry_msgs/msg/PoseArray", qos_metadata(False))
    for k, payload in enumerate(frames):
        bag.write_raw(GROUND_TRUTH_TOPIC, 10 + k, payload)
    bag.close()


def test_the_ground_truth_is_read_frame_by_frame_in_the_order_of_the_names(tmp_path):
    """Each agent's ground truth, timed by the frames' stamps (a zero stamp by the bag's
    receive time), in the order /vtube/agent_names gives."""
    _truth_bag(tmp_path / "bag", [
        cdr.encode_pose_array(0, 0, "world", [[-2.0, 0.1], [-2.5, -0.2]]),
        cdr.encode_pose_array(0, 50_000_000, "world", [[-1.9, 0.1], [-2.4, -0.3]])])
    traj = read_trajectories(tmp_path / "bag")
    assert traj.source == "ground truth" and traj.names == ["agent_0", "agent_1"]
    assert traj.t0 == 10e-9
    np.testing.assert_array_equal(traj.times["agent_1"], [0.0, 0.05 - 10e-9])
    np.testing.assert_array_equal(traj.positions["agent_0"], [[-2.0, 0.1], [-1.9, 0.1]])
    np.testing.assert_array_equal(traj.positions["agent_1"], [[-2.5, -0.2], [-2.4, -0.3]])


@pytest.mark.parametrize("payload, message", [
    (cdr.encode_pose_array(1, 0, "map", [[0.5, 0.0], [0.0, 0.0]]),
     "/vtube/ground_truth: pose frame 'map' is not the tube frame 'world'"),
    (cdr.encode_pose_array(1, 0, "world", [[0.5, 0.0], [0.0, 0.0]])[:60],
     "/vtube/ground_truth: PoseArray: 2 poses do not fit in 60 bytes"),
    (cdr.encode_pose_array(1, 0, "world", [[0.5, 0.0]]),
     "/vtube/ground_truth: 1 poses for 2 names on /vtube/agent_names")])
def test_a_bad_ground_truth_frame_is_named(tmp_path, payload, message):
    _truth_bag(tmp_path / "bag", [payload])
    with pytest.raises(BagError, match=message):
        read_trajectories(tmp_path / "bag")
