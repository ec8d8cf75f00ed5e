"""The nodes through real DDS (in this process, isolated domain): agent failsafes as seen on
its topics, live tube updates and a restarted tube server, neighbour discovery, the tube
server's reload, and the executor's timers and shutdown."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseArray, PoseStamped, Twist, TwistStamped
from rclpy.parameter import Parameter
from std_msgs.msg import String
from std_srvs.srv import Trigger

from vtube_agent import flight_log
from vtube_agent.node import AgentNode
from vtube_bringup.environment import pick_domain_id, ros_environment
from vtube_msgs_py import cdr, qos
from vtube_msgs_py.conversions import polygon_to_tube, tube_to_polygon
from vtube_msgs_py.node_support import make_executor, step_nodes
from vtube_msgs_py.sim_clock import Arrival
from vtube_msgs_py.topics import (
    COMMAND_REQUEST_TOPIC,
    DIAGNOSTICS_TOPIC,
    HEARTBEAT_TOPIC,
    POSES_TOPIC,
    TUBE_TOPIC,
    cmd_topic,
    pose_topic,
)
from vtube_msgs_py.tube import Tube
from vtube_tube_server.node import TubeServer

pytestmark = pytest.mark.live

STRAIGHT = Tube([[0, 2], [10, 2]], [[0, -2], [10, -2]])
TURNED = Tube([[0, 2], [2, 6]], [[0, -2], [6, 4]])


@pytest.fixture(scope="module", autouse=True)
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


class Harness:
    """A test node that plays mocap and the tube server and listens to an agent."""

    def __init__(self, name="agent_0"):
        self.node = rclpy.create_node(f"harness_{name}")
        self.tube_pub = self.node.create_publisher(PolygonStamped, TUBE_TOPIC, qos.TUBE_QOS)
        self.pose_pub = self.node.create_publisher(PoseStamped, pose_topic(name),
                                                   qos.POSE_QOS)
        self.array_pub = self.node.create_publisher(PoseArray, POSES_TOPIC, qos.POSE_QOS)
        self.cmds, self.diags = [], []
        self.node.create_subscription(Twist, cmd_topic(name),
                                      lambda m: self.cmds.append(m), qos.CMD_QOS)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                      lambda m: self.diags.extend(
                                          s for s in m.status if name in s.name), 10)
        self.nodes = [self.node]
        self.executor = make_executor("events")
        self.executor.add_node(self.node)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def remove(self, node):
        self.executor.remove_node(node)
        self.nodes.remove(node)
        node.destroy_node()

    def pose(self, x, y, frame="world", yaw=0.0):
        ns = time.time_ns()
        self.pose_pub.publish(cdr.encode_pose_stamped(ns // 10**9, ns % 10**9, frame, x, y,
                                                      yaw))

    def spin(self, seconds, pose=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if pose is not None:
                self.pose(*pose)
            self.step()

    def wait_for(self, predicate, timeout=5.0, pose=None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if pose is not None:
                self.pose(*pose)
            self.step()
            if predicate():
                return True
        return False

    def step(self):
        """One turn of the nodes' spin loop (callbacks, then due periodic jobs)."""
        step_nodes(self.executor, self.nodes, max_wait=0.005)

    def last_cmd(self):
        return np.array([self.cmds[-1].linear.x, self.cmds[-1].linear.y])

    def close(self):
        for n in list(self.nodes):
            self.executor.remove_node(n)
            n.destroy_node()
        # The executor holds the nodes' entities until it is shut down: without this a
        # destroyed tube server's latched writer goes on serving the next test.
        self.executor.shutdown()


def make_agent(name="agent_0", **params):
    defaults = {"name": name, "safety_radius": 0.3, "avoidance_radius": 0.6, "max_speed": 1.0,
                "pose_timeout": 0.3, "neighbour_timeout": 0.3}
    defaults.update(params)
    return AgentNode(parameter_overrides=[Parameter(k, value=v) for k, v in defaults.items()])


@pytest.fixture
def harness():
    h = Harness()
    yield h
    h.close()


def test_agent_hovers_without_tube_then_flies_then_hovers_on_stale_pose(harness):
    agent = harness.add(make_agent())
    # On a loaded machine the first command may take a while: poll for it, do not sleep.
    assert harness.wait_for(lambda: harness.cmds, pose=(1.0, 0.0)), "it commands from start"
    assert not harness.last_cmd().any(), "no tube yet: zero command"
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    assert harness.wait_for(lambda: harness.last_cmd()[0] > 0.99, pose=(1.0, 0.0))
    np.testing.assert_allclose(harness.last_cmd(), [1.0, 0.0], atol=1e-9)
    # No poses any more: once the last is older than pose_timeout it hovers.
    assert harness.wait_for(lambda: not harness.last_cmd().any())
    assert harness.wait_for(lambda: any("own pose is" in s.message for s in harness.diags))
    assert agent.core.tube == STRAIGHT or np.allclose(agent.core.tube.left, STRAIGHT.left)


def test_a_namespace_alone_names_the_agent_and_its_topics():
    """``-r __ns:=/cf7``: the agent is cf7, on /cf7/pose and /cf7/cmd_vel."""
    h = Harness("cf7")
    try:
        agent = h.add(AgentNode(namespace="/cf7", parameter_overrides=[
            Parameter(k, value=v) for k, v in {"safety_radius": 0.3, "avoidance_radius": 0.6,
                                               "max_speed": 1.0}.items()]))
        assert agent.agent_name == "cf7" and agent.pose_topic == "/cf7/pose"
        assert agent.cmd_pub.topic_name == "/cf7/cmd_vel"
        assert agent.land_pub.topic_name == "/cf7/land"
        h.tube_pub.publish(tube_to_polygon(STRAIGHT))
        assert h.wait_for(lambda: h.cmds and h.last_cmd()[0] > 0.99, pose=(1.0, 0.0))
        assert h.wait_for(lambda: any(s.hardware_id == "cf7" for s in h.diags),
                          pose=(1.0, 0.0))
    finally:
        h.close()


def test_foreign_frame_and_outside_are_reported(harness):
    harness.add(make_agent())
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    assert harness.wait_for(lambda: any("frame 'map'" in s.message for s in harness.diags),
                            timeout=4.0, pose=(1.0, 0.0, "map"))
    assert not harness.last_cmd().any(), "only foreign-frame poses: still no usable pose"
    harness.diags.clear()
    assert harness.wait_for(lambda: any(s.level == b"\x02" and "outside the tube" in s.message
                                        for s in harness.diags), timeout=4.0, pose=(5.0, 2.7))
    assert not harness.last_cmd().any()


def test_live_tube_update_and_tube_server_restart(harness, tmp_path):
    straight_file, turned_file = tmp_path / "a.yaml", tmp_path / "b.yaml"
    straight_file.write_text("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, -2]]\n")
    turned_file.write_text("left: [[0, 2], [2, 6]]\nright: [[0, -2], [6, 4]]\n")
    harness.add(make_agent())
    server = harness.add(TubeServer(parameter_overrides=[
        Parameter("tube_file", value=str(straight_file))]))
    # (2, 1) is inside both tubes: the commands differ only by the tube in use.
    assert harness.wait_for(lambda: harness.cmds and harness.last_cmd()[0] > 0.99,
                            pose=(2.0, 1.0))
    harness.remove(server)  # the server goes away: the agent keeps the last tube
    harness.spin(1.0, pose=(2.0, 1.0))
    np.testing.assert_allclose(harness.last_cmd(), [1.0, 0.0], atol=1e-6)
    harness.add(TubeServer(parameter_overrides=[Parameter("tube_file", value=str(turned_file))]))
    assert harness.wait_for(lambda: harness.last_cmd()[1] > 0.8, pose=(2.0, 1.0))
    np.testing.assert_allclose(harness.last_cmd(), TURNED.forward_normals[1], atol=1e-6)


def test_neighbours_from_the_pose_array_push_the_agent_away(harness):
    harness.add(make_agent())
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    ns = time.time_ns()
    array = cdr.encode_pose_array(ns // 10**9, ns % 10**9, "world", [[5.0, 0.0], [5.0, 0.5]])
    for _ in range(300):
        harness.pose(5.0, 0.0)
        harness.array_pub.publish(array)
        harness.step()
        if harness.cmds and harness.last_cmd()[1] < -0.1:
            break
    assert harness.last_cmd()[1] < -0.1, "the neighbour at +0.5 m in y pushes it to -y"


def test_neighbours_found_by_topic_discovery(harness):
    harness.add(make_agent(neighbours="topics", neighbour_pattern="/*/pose",
                           discovery_period=0.1))
    other = harness.node.create_publisher(PoseStamped, "/other/pose", qos.POSE_QOS)
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    found = False
    for _ in range(400):
        ns = time.time_ns()
        harness.pose(5.0, 0.0)
        other.publish(cdr.encode_pose_stamped(ns // 10**9, ns % 10**9, "world", 5.0, 0.5))
        harness.step()
        if harness.cmds and harness.last_cmd()[1] < -0.1:
            found = True
            break
    assert found


def test_body_mode_command(harness):
    harness.add(make_agent(cmd_mode="body", body_scale=0.5))
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    assert harness.wait_for(lambda: harness.cmds and abs(harness.last_cmd()[1] + 0.5) < 1e-6,
                            pose=(1.0, 0.0, "world", np.pi / 2))
    assert abs(harness.last_cmd()[0]) < 1e-6


@pytest.mark.parametrize("mode, frame, expected", [("world", "world", (1.0, 0.0)),
                                                   ("body", "base_link", (0.0, -1.0))])
def test_stamped_commands_in_the_tube_or_the_body_frame(harness, mode, frame, expected):
    stamped = []
    harness.node.create_subscription(TwistStamped, cmd_topic("agent_s"), stamped.append,
                                     qos.CMD_QOS)
    pose = harness.node.create_publisher(PoseStamped, pose_topic("agent_s"), qos.POSE_QOS)
    harness.add(make_agent("agent_s", cmd_stamped=True, cmd_mode=mode))
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))

    def flying():
        ns = time.time_ns()
        pose.publish(cdr.encode_pose_stamped(ns // 10**9, ns % 10**9, "world", 1.0, 0.0,
                                             np.pi / 2))
        return stamped and abs(stamped[-1].twist.linear.x - expected[0]) < 1e-6 and \
            abs(stamped[-1].twist.linear.y - expected[1]) < 1e-6
    assert harness.wait_for(flying)
    last = stamped[-1]
    assert last.header.frame_id == frame
    # Stamped with its step's instant: the wall clock here, within a second of now.
    assert abs(last.header.stamp.sec + last.header.stamp.nanosec * 1e-9 - time.time()) < 1.0


def test_tube_server_reload_refuses_a_bad_file_and_keeps_the_tube(harness, tmp_path):
    tube_file = tmp_path / "t.yaml"
    tube_file.write_text("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, -2]]\n")
    harness.add(TubeServer(parameter_overrides=[Parameter("tube_file", value=str(tube_file))]))
    client = harness.node.create_client(Trigger, "/vtube_tube_server/reload")
    assert client.wait_for_service(timeout_sec=5.0)
    tube_file.write_text("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, 2]]\n")
    future = client.call_async(Trigger.Request())
    assert harness.wait_for(future.done)
    assert not future.result().success
    assert "section 1: zero width" in future.result().message
    got = []
    late = harness.node.create_subscription(PolygonStamped, TUBE_TOPIC,
                                            lambda m: got.append(m), qos.TUBE_QOS)
    assert harness.wait_for(lambda: got)
    assert polygon_to_tube(got[-1]) == STRAIGHT, "a late joiner still gets the previous tube"
    tube_file.write_text("left: [[0, 2], [2, 6]]\nright: [[0, -2], [6, 4]]\n")
    future = client.call_async(Trigger.Request())
    assert harness.wait_for(future.done) and future.result().success
    assert harness.wait_for(lambda: polygon_to_tube(got[-1]) == TURNED)
    harness.node.destroy_subscription(late)


@pytest.mark.parametrize("content, message", [
    (None, "cannot read"),
    ("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, 2]]\n", "section 1: zero width"),
    ("left: [[0, 2]]\nright: [[0, -2]]\n", "needs at least two cross-sections"),
])
def test_tube_server_rejects_bad_files_at_start(tmp_path, content, message):
    path = tmp_path / "t.yaml"
    if content is not None:
        path.write_text(content)
    res = subprocess.run([sys.executable, "-m", "vtube_tube_server.node", "--ros-args", "-p",
                          f"tube_file:={path}"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and "Traceback" not in res.stderr


def test_agent_rejects_bad_parameters_at_start():
    res = subprocess.run([sys.executable, "-m", "vtube_agent.node", "--ros-args", "-p",
                          "safety_radius:=0.9", "-p", "avoidance_radius:=0.5"],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "must be greater than safety_radius" in res.stderr
    res = subprocess.run([sys.executable, "-m", "vtube_agent.node", "--ros-args", "-p",
                          "cmd_mode:=ned"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "cmd_mode: must be one of" in res.stderr
    res = subprocess.run([sys.executable, "-m", "vtube_agent.node", "--ros-args", "-p",
                          "control_rate:=-5.0"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "control_rate" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("executor", ["events", "single"])
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_node_timers_run_and_signals_stop_it_cleanly(tmp_path, executor, sig):
    """The agent node's 50 Hz job runs under our spin loop (never faster than its rate; the
    rate a loaded machine holds is a benchmark figure: make bench-graph), and SIGINT or
    SIGTERM ends the process with exit code 0."""
    harness = Harness("agent_9")
    proc = subprocess.Popen([sys.executable, "-m", "vtube_agent.node", "--executor", executor,
                             "--ros-args", "-p", "name:=agent_9"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert harness.wait_for(lambda: len(harness.cmds) >= 5, timeout=30.0)
        first, start = len(harness.cmds), time.monotonic()
        harness.spin(1.0)
        rate = (len(harness.cmds) - first) / (time.monotonic() - start)
        # It keeps running, never above its 50 Hz: how close to 50 Hz a loaded machine
        # holds it is make bench-graph's figure, not this test's.
        assert len(harness.cmds) > first and rate < 60.0
        proc.send_signal(sig)
        begin = time.monotonic()
        out, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        assert time.monotonic() - begin < 5.0
        assert "Traceback" not in err and "Exception" not in err
    finally:
        if proc.poll() is None:
            proc.kill()
        harness.close()


def _both_fly(harness, pose8, other) -> None:
    """The harness's agent (at x = 1) and the other (at x = 5, its poses on ``pose8``)
    fly at their own max speeds, 0.5 and 1.5 m/s."""
    def flying():
        ns = time.time_ns()
        pose8.publish(cdr.encode_pose_stamped(ns // 10**9, ns % 10**9, "world", 5.0, 0.0))
        return (harness.cmds and other and harness.last_cmd()[0] > 0.49
                and other[-1].linear.x > 1.49)
    assert harness.wait_for(flying, timeout=30.0, pose=(1.0, 0.0))
    assert harness.last_cmd()[0] == pytest.approx(0.5)


def test_a_container_of_namespaced_agents_keyed_by_full_name(tmp_path):
    params = tmp_path / "swarm.yaml"
    params.write_text("/cf7/agent:\n  ros__parameters: {max_speed: 0.5}\n"
                      "/cf8/agent:\n  ros__parameters: {max_speed: 1.5}\n")
    harness = Harness("cf7")
    other = []
    harness.node.create_subscription(Twist, "/cf8/cmd_vel", other.append, qos.CMD_QOS)
    pose8 = harness.node.create_publisher(PoseStamped, "/cf8/pose", qos.POSE_QOS)
    proc = subprocess.Popen([sys.executable, "-m", "vtube_agent.container", "--names",
                             "/cf7/agent", "/cf8/agent", "--ros-args", "--params-file",
                             str(params)], stderr=subprocess.PIPE, text=True)
    try:
        harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
        _both_fly(harness, pose8, other)
        assert harness.wait_for(lambda: any(s.hardware_id == "cf7" for s in harness.diags),
                                pose=(1.0, 0.0))
    finally:
        if proc.poll() is None:
            proc.kill()
        harness.close()


def test_container_hosts_agents_with_their_own_parameters(tmp_path):
    params = tmp_path / "p.yaml"
    log = tmp_path / "logs" / "agent_7.flightlog.npz"
    params.write_text("agent_7:\n  ros__parameters: {name: agent_7, max_speed: 0.5, "
                      f"flight_log: '{log}'}}\n"
                      "agent_8:\n  ros__parameters: {name: agent_8, max_speed: 1.5}\n")
    harness = Harness("agent_7")
    other = []
    harness.node.create_subscription(Twist, cmd_topic("agent_8"), other.append, qos.CMD_QOS)
    pose8 = harness.node.create_publisher(PoseStamped, pose_topic("agent_8"), qos.POSE_QOS)
    proc = subprocess.Popen([sys.executable, "-m", "vtube_agent.container", "--names",
                             "agent_7", "agent_8", "--ros-args", "--params-file", str(params)],
                            stderr=subprocess.PIPE, text=True)
    try:
        harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
        _both_fly(harness, pose8, other)
        assert other[-1].linear.x == pytest.approx(1.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=10)
        assert proc.returncode == 0, err
        # agent_7 asked for a flight log: written when it stopped, step by step what it
        # believed (its own estimate, at its pose x = 1) and what it commanded; agent_8
        # asked for none.
        flight = flight_log.load(log)
        # Every step it published is in it (the harness got some of them).
        assert flight["name"] == "agent_7" and len(flight["t"]) >= max(len(harness.cmds), 2)
        assert np.all(np.diff(flight["t"]) > 0)
        flying = flight["vx"] > 0.49
        assert flying.any() and np.all(flight["vx"] <= 0.5 + 1e-9)
        np.testing.assert_allclose(flight["x"][flying], 1.0, atol=0.1)
        assert np.all(flight["quadrangle"][flying] == 1)
        assert sorted(p.name for p in log.parent.iterdir()) == [log.name]
    finally:
        if proc.poll() is None:
            proc.kill()
        harness.close()


def test_a_tube_too_narrow_for_the_agent_is_refused_through_dds(harness):
    harness.add(make_agent())
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    assert harness.wait_for(lambda: harness.cmds and harness.last_cmd()[0] > 0.99,
                            pose=(1.0, 0.0))
    narrow = Tube([[0, 0.25], [10, 0.25]], [[0, -0.25], [10, -0.25]])  # half-width < r_s
    harness.tube_pub.publish(tube_to_polygon(narrow))
    assert harness.wait_for(lambda: any("refused a tube too narrow" in s.message
                                        for s in harness.diags), timeout=5.0, pose=(1.0, 1.0))
    # Still flying in the last good tube: at (1, 1) the narrow one would be outside.
    assert harness.wait_for(lambda: harness.last_cmd()[0] > 0.9, pose=(1.0, 1.0))


def test_a_jumping_own_pose_is_suspect_through_dds(harness):
    harness.add(make_agent(jump_confirm=10.0, pose_timeout=3.0))
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))
    assert harness.wait_for(lambda: harness.cmds and harness.last_cmd()[0] > 0.99,
                            pose=(1.0, 0.0))
    # A 2 m jump, outside the tube: believed, the agent would hover with an error.
    assert harness.wait_for(lambda: any("suspect" in s.message for s in harness.diags),
                            timeout=5.0, pose=(1.0, 2.5))
    assert harness.last_cmd()[0] > 0.9, "it flies on its model, not on the jumped pose"
    assert not any(s.level == b"\x02" for s in harness.diags)


def _one_agent_scenario(tmp_path):
    """A straight 4 m wide tube and one agent at (1, 0), for the sim node's tests."""
    scenario = tmp_path / "one.yaml"
    scenario.write_text("tube: {left: [[0, 2], [10, 2]], right: [[0, -2], [10, -2]]}\n"
                        "agents: {safety_radius: 0.3, avoidance_radius: 0.6, "
                        "positions: [[1, 0]], max_speed: 1.0}\n")
    return scenario


def test_the_sim_holds_an_agent_whose_commands_stop(harness, tmp_path):
    """cmd_timeout: a vehicle whose last command is older than this stops (zero velocity).
    Its diagnostics say how late the commands reached it (publish to arrival)."""
    from vtube_sim.sim_node import SimNode

    scenario = _one_agent_scenario(tmp_path)
    poses, delays = [], []
    harness.node.create_subscription(PoseStamped, pose_topic("agent_0"), poses.append,
                                     qos.POSE_QOS)

    def on_diagnostics(msg):  # the sim's reports of seconds in which commands came
        for status in msg.status:
            values = {v.key: v.value for v in status.values}
            if status.name == "vtube_sim" and "command_delay_max_ms" in values:
                delays.append(values)

    harness.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, 10)
    cmd = harness.node.create_publisher(Twist, cmd_topic("agent_0"), qos.CMD_QOS)
    harness.add(SimNode(parameter_overrides=[
        Parameter("scenario_file", value=str(scenario)), Parameter("cmd_timeout", value=0.3)]))

    def x():
        return poses[-1].pose.position.x if poses else None

    assert harness.wait_for(lambda: poses, timeout=10.0)
    start, sent = time.monotonic(), 0
    while time.monotonic() - start < 1.0:
        cmd.publish(cdr.encode_twist(1.0, 0.0))
        sent += 1
        harness.step()
    moving = x()
    assert moving > 1.5, "it followed the commands"
    stop = time.monotonic()
    assert harness.wait_for(lambda: time.monotonic() - stop > 1.0 and x() is not None,
                            timeout=5.0)
    held = x()
    harness.spin(0.5)
    assert x() == held, "no fresh command: it holds still"
    # It stopped within cmd_timeout (0.3 s at 1 m/s) of the last command, plus delivery.
    assert held - moving < 0.3 + 0.2
    # The second in which the commands came reports their delay: a publish before arrival
    # (one clock, one host), its 99th percentile at most its largest.
    assert harness.wait_for(lambda: delays, timeout=5.0)
    p99, worst = float(delays[0]["command_delay_p99_ms"]), float(delays[0]["command_delay_max_ms"])
    assert 0.0 <= p99 <= worst < 1e3


def test_the_sim_acts_on_a_command_after_its_command_latency(harness, tmp_path):
    """command_latency (the loop's): the vehicle acts on a command that long after it
    arrives, so no pose captured within 0.2 s of the first command's publication has
    moved, and a later one has."""
    from vtube_sim.sim_node import SimNode

    scenario = _one_agent_scenario(tmp_path)
    poses = []
    harness.node.create_subscription(PoseStamped, pose_topic("agent_0"), poses.append,
                                     qos.POSE_QOS)
    cmd = harness.node.create_publisher(Twist, cmd_topic("agent_0"), qos.CMD_QOS)
    harness.add(SimNode(parameter_overrides=[
        Parameter("scenario_file", value=str(scenario)),
        Parameter("command_latency", value=0.2)]))
    assert harness.wait_for(lambda: poses, timeout=10.0)
    first = time.time()
    start = time.monotonic()
    while time.monotonic() - start < 1.0:
        cmd.publish(cdr.encode_twist(1.0, 0.0))
        harness.step()
    assert harness.wait_for(lambda: poses[-1].pose.position.x > 1.2, timeout=5.0)
    stamped = [(p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec, p.pose.position.x)
               for p in poses]
    early = [x for t, x in stamped if first <= t < first + 0.2 - 1e-3]
    assert early and all(x == 1.0 for x in early), "it acted before its command latency"


def test_a_stalled_sim_still_follows_every_command_in_its_turn(harness, tmp_path):
    """The sim's loop held up (a saturated computer) while an agent sends 1 m/s, then,
    0.2 s later, stop: once the loop runs again the vehicle has flown the 0.2 s at 1 m/s,
    each command acting from when it arrived. Keeping only the newest command, the vehicle
    flew the old one (at rest) until the stop arrived, and never moved: in a saturated
    100-agent flight it was 11 cm from what the agent's own model predicted."""
    from vtube_sim.sim_node import SimNode

    scenario = _one_agent_scenario(tmp_path)
    sim = SimNode(parameter_overrides=[Parameter("scenario_file", value=str(scenario))])
    sim_executor = make_executor("events")
    sim_executor.add_node(sim)
    cmd = harness.node.create_publisher(Twist, cmd_topic("agent_0"), qos.CMD_QOS)
    try:
        def turn():
            harness.step()
            step_nodes(sim_executor, [sim], max_wait=0.005)

        deadline = time.monotonic() + 10.0
        while cmd.get_subscription_count() < 1 and time.monotonic() < deadline:
            turn()
        assert cmd.get_subscription_count() >= 1, "the sim never subscribed"
        turn()
        start = float(sim.state.position[0, 0])
        # From here the sim's loop does not run; the middleware still receives.
        cmd.publish(cdr.encode_twist(1.0, 0.0))
        time.sleep(0.2)
        cmd.publish(cdr.encode_twist(0.0, 0.0))
        time.sleep(0.2)
        turn()
        assert float(sim.state.position[0, 0]) - start == pytest.approx(0.2, abs=0.03)
    finally:
        sim_executor.remove_node(sim)
        sim.destroy_node()
        sim_executor.shutdown()


def test_a_command_stamped_after_now_acts_now(harness, tmp_path):
    """A wall clock stepped forward between the middleware's receipt stamp and the sim's
    clock must not date a command in the future and hold the vehicle back."""
    from vtube_sim.sim_node import SimNode

    scenario = _one_agent_scenario(tmp_path)
    sim = harness.add(SimNode(parameter_overrides=[
        Parameter("scenario_file", value=str(scenario))]))
    ahead = time.time() + 100.0  # the receipt, by a clock 100 s ahead
    sim._on_cmd(0, cdr.encode_twist(1.0, 0.0), Arrival(received=ahead, sent=ahead))
    start = sim.last_physics
    sim.advance(start + 0.1)
    assert not sim.pending, "a command dated after now waits for nothing"
    np.testing.assert_allclose(sim.state.position[0], [1.1, 0.0], atol=0.01)


def _tube_server(harness, tmp_path):
    path = tmp_path / "t.yaml"
    path.write_text("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, -2]]\n")
    return harness.add(TubeServer(parameter_overrides=[Parameter("tube_file", value=str(path))]))


def _request(harness, command):
    pub = harness.node.create_publisher(String, COMMAND_REQUEST_TOPIC, qos.COMMAND_REQUEST_QOS)
    pub.publish(cdr.encode_string(command))


def test_agents_wait_for_go_then_hold_then_go_again(harness, tmp_path):
    _tube_server(harness, tmp_path)
    harness.add(make_agent(autostart=False, pose_timeout=2.0))
    assert harness.wait_for(lambda: any("waiting for go" in s.message for s in harness.diags),
                            timeout=10.0, pose=(1.0, 0.0))
    assert harness.cmds and not harness.last_cmd().any(), "waiting: zero command"
    assert all(s.level == b"\x00" for s in harness.diags if "waiting for go" in s.message), \
        [s.message for s in harness.diags]
    _request(harness, "go")
    assert harness.wait_for(lambda: harness.last_cmd()[0] > 0.99, timeout=5.0, pose=(1.0, 0.0))
    _request(harness, "hold")
    assert harness.wait_for(lambda: not harness.last_cmd().any(), timeout=5.0,
                            pose=(1.0, 0.0))
    assert harness.wait_for(lambda: any("told to hold" in s.message for s in harness.diags),
                            timeout=5.0, pose=(1.0, 0.0))
    _request(harness, "go")
    assert harness.wait_for(lambda: harness.last_cmd()[0] > 0.99, timeout=5.0, pose=(1.0, 0.0))


def test_a_late_agent_gets_the_latched_go(harness, tmp_path):
    server = _tube_server(harness, tmp_path)
    _request(harness, "go")
    assert harness.wait_for(lambda: server.command == "go", timeout=5.0)
    harness.add(make_agent(autostart=False))  # joins after the go was said
    assert harness.wait_for(lambda: harness.cmds and harness.last_cmd()[0] > 0.99,
                            timeout=10.0, pose=(1.0, 0.0))


def test_a_silent_heartbeat_holds_the_agent(harness, tmp_path):
    _tube_server(harness, tmp_path)
    harness.add(make_agent(heartbeat_timeout=0.3))
    beat = harness.node.create_publisher(String, HEARTBEAT_TOPIC, qos.HEARTBEAT_QOS)

    def beating():
        beat.publish(cdr.encode_string("alive"))
        return harness.cmds and harness.last_cmd()[0] > 0.99
    assert harness.wait_for(beating, timeout=10.0, pose=(1.0, 0.0))
    # The operator goes quiet: within heartbeat_timeout the agent holds.
    assert harness.wait_for(lambda: not harness.last_cmd().any(), timeout=3.0,
                            pose=(1.0, 0.0))
    assert harness.wait_for(lambda: any("heartbeat silent" in s.message and s.level == b"\x01"
                                        for s in harness.diags), timeout=3.0, pose=(1.0, 0.0))
    assert harness.wait_for(beating, timeout=5.0, pose=(1.0, 0.0)), "back with the heartbeat"


def test_vtube_ctl_go_status_and_errors(tmp_path):
    """vtube-ctl through DDS: go confirmed by the tube server, status lists the agent."""
    env = ros_environment(pick_domain_id())
    tube = tmp_path / "t.yaml"
    tube.write_text("left: [[0, 2], [10, 2]]\nright: [[0, -2], [10, -2]]\n")
    ctl = [sys.executable, "-m", "vtube_bringup.ctl"]
    res = subprocess.run([*ctl, "go", "--timeout", "2"], env=env, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 1 and "no vtube-tube-server holds the swarm command" in res.stderr
    server = subprocess.Popen([sys.executable, "-m", "vtube_tube_server.node", "--ros-args",
                               "-p", f"tube_file:={tube}"], env=env)
    agent = subprocess.Popen([sys.executable, "-m", "vtube_agent.node", "--ros-args", "-p",
                              "name:=agent_5", "-p", "autostart:=false"], env=env)
    try:
        res = subprocess.run([*ctl, "go", "--timeout", "20"], env=env, capture_output=True,
                             text=True, timeout=60)
        assert res.returncode == 0, res.stderr
        assert "go: confirmed on /vtube/command" in res.stdout
        line = ""
        for _ in range(10):
            res = subprocess.run([*ctl, "status", "--timeout", "2.5"], env=env,
                                 capture_output=True, text=True, timeout=60)
            # Polls: discovery of the agent's diagnostics and of the server's latched
            # command by this new process can take a few seconds on a loaded machine, and
            # the agent's status says "no tube received yet" until the latched tube came.
            line = next((x for x in res.stdout.splitlines() if x.startswith("agent_5")), "")
            if res.returncode == 0 and "swarm command: go" in res.stdout and \
                    "no own pose" in line:
                break
        assert "swarm command: go" in res.stdout, res.stdout + res.stderr
        assert "no own pose" in line, res.stdout  # nobody plays mocap: it hovers, says why
    finally:
        for p in (agent, server):
            p.send_signal(signal.SIGINT)
            p.wait(timeout=30)


@pytest.mark.parametrize("offset, words", [(3.0, "in the future"), (-2.0, "old on arrival")])
def test_an_agent_with_a_clock_offset_says_so_and_flies_on(harness, offset, words):
    """Stamps set on another host with its clock 3 s ahead (or 2 s behind): the agent times
    poses by their arrival with latency_bound, keeps flying, and reports the offset."""
    harness.add(make_agent(latency_bound=0.02, pose_timeout=0.5))
    harness.tube_pub.publish(tube_to_polygon(STRAIGHT))

    def skewed_pose():
        ns = time.time_ns() + int(offset * 1e9)
        harness.pose_pub.publish(cdr.encode_pose_stamped(ns // 10**9, ns % 10**9, "world",
                                                         1.0, 0.0))
        return harness.cmds and harness.last_cmd()[0] > 0.99
    assert harness.wait_for(skewed_pose, timeout=10.0), "not misjudged as stale"
    assert harness.wait_for(lambda: skewed_pose() and any(
        words in s.message and "clocks not synchronised" in s.message
        and s.level == b"\x01" for s in harness.diags), timeout=5.0)


def _grid(blocked_rows_origin_first, resolution=0.1, origin=(0.0, 0.0), frame="map"):
    from nav_msgs.msg import OccupancyGrid

    msg = OccupancyGrid()
    msg.header.frame_id = frame
    msg.info.resolution = resolution
    msg.info.height, msg.info.width = blocked_rows_origin_first.shape
    msg.info.origin.position.x, msg.info.origin.position.y = origin
    msg.info.origin.orientation.w = 1.0
    msg.data = np.where(blocked_rows_origin_first, 100, 0).astype(np.int8).ravel().tolist()
    return msg


def _walled(width=120, height=60, door=None):
    """A 12 m x 6 m room at 0.1 m with walls; with ``door`` (its width in cells), a wall
    across x = 6 m with a door at y 2..2 + door."""
    b = np.zeros((height, width), bool)
    b[:2], b[-2:], b[:, :2], b[:, -2:] = True, True, True, True
    if door is not None:
        b[:, 59:61] = True
        b[20:20 + door, 59:61] = False
    return b


def test_the_tube_server_plans_on_a_map_topic(harness):
    from vtube_msgs_py.qos import MAP_QOS

    map_pub = harness.node.create_publisher(type(_grid(_walled())), "/map", MAP_QOS)
    blocked = _walled(door=30)
    map_pub.publish(_grid(blocked))
    harness.add(TubeServer(parameter_overrides=[
        Parameter("map_topic", value="/map"), Parameter("plan_start", value=[1.5, 4.5]),
        Parameter("plan_goal", value=[10.5, 1.5]), Parameter("safety_radius", value=0.2),
        Parameter("avoidance_radius", value=0.4)]))
    got = []
    harness.node.create_subscription(PolygonStamped, TUBE_TOPIC, lambda m: got.append(m),
                                     qos.TUBE_QOS)
    assert harness.wait_for(lambda: got, timeout=30.0)
    tube = polygon_to_tube(got[-1])
    assert tube.frame_id == "map" and tube.n_quads >= 2
    t_n = tube.forward_normals[-1]
    assert abs(t_n @ (np.array([10.5, 1.5]) - tube.left[-1])) < 1e-6
    # Every point of every quadrangle (sampled every 2.5 cm) is on a free cell.
    for q in range(1, tube.n_quads + 1):
        quad = tube.quadrangle(q)
        lo, hi = quad.min(axis=0), quad.max(axis=0)
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0], 0.025), np.arange(lo[1], hi[1], 0.025))
        pts = np.stack([xs.ravel(), ys.ravel()], axis=1)
        edges = np.roll(quad, -1, axis=0) - quad  # inside: left of every edge (CCW)
        rel = pts[:, None, :] - quad[None]
        cross = edges[None, :, 0] * rel[..., 1] - edges[None, :, 1] * rel[..., 0]
        pts = pts[(cross >= 0).all(axis=1) | (cross <= 0).all(axis=1)]
        assert len(pts) > 100
        assert not blocked[(pts[:, 1] / 0.1).astype(int), (pts[:, 0] / 0.1).astype(int)].any()
    # A map with the door too narrow: no tube, and the reason on /diagnostics.
    harness.diags.clear()
    errors = []
    harness.node.create_subscription(
        DiagnosticArray, DIAGNOSTICS_TOPIC, lambda m: errors.extend(
            s.message for s in m.status if s.name.startswith("vtube_tube_server")), 10)
    map_pub.publish(_grid(_walled(door=6)))
    assert harness.wait_for(lambda: any("narrowest passage" in e for e in errors), timeout=10)
    assert polygon_to_tube(got[-1]) == tube, "the previous tube is kept"


def test_the_tube_server_plans_an_exit_area_around_the_goal(harness):
    """With ``plan_agents`` the tube may end before the goal; the exit area it publishes
    holds the goal and a slot for every agent, in the planned tube's frame."""
    from vtube_msgs_py.conversions import messages_to_exit
    from vtube_msgs_py.qos import MAP_QOS
    from vtube_msgs_py.topics import EXIT_SLOTS_TOPIC, EXIT_TOPIC

    map_pub = harness.node.create_publisher(type(_grid(_walled())), "/map", MAP_QOS)
    map_pub.publish(_grid(_walled(door=30)))
    harness.add(TubeServer(parameter_overrides=[
        Parameter("map_topic", value="/map"), Parameter("plan_start", value=[1.5, 4.5]),
        Parameter("plan_goal", value=[10.5, 1.5]), Parameter("plan_agents", value=6),
        Parameter("safety_radius", value=0.2), Parameter("avoidance_radius", value=0.4)]))
    got = {}
    for topic, kind in ((TUBE_TOPIC, PolygonStamped), (EXIT_TOPIC, PolygonStamped),
                        (EXIT_SLOTS_TOPIC, PoseArray)):
        harness.node.create_subscription(kind, topic, lambda m, t=topic: got.__setitem__(t, m),
                                         qos.TUBE_QOS)
    assert harness.wait_for(lambda: len(got) == 3, timeout=30.0)
    tube = polygon_to_tube(got[TUBE_TOPIC])
    area = messages_to_exit(tube, got[EXIT_TOPIC], got[EXIT_SLOTS_TOPIC], 0.2, 0.4)
    assert got[EXIT_TOPIC].header.frame_id == "map"
    assert len(area.slots) >= 6
    assert area.contains(np.array([[10.5, 1.5]]), tol=1e-5)[0]


@pytest.mark.parametrize("params, message", [
    ([], "parameter tube_file: give either tube_file or map_topic"),
    (["map_topic:=/map"], "parameter safety_radius: map planning needs the agents' radii"),
    (["map_topic:=/map", "safety_radius:=0.2", "avoidance_radius:=0.4",
      "plan_start:=[1.0, 2.0]", "plan_goal:=[1.0, 2.0]"],
     "parameter plan_goal: must differ from plan_start, got [1.0, 2.0]"),
    (["map_topic:=/map", "safety_radius:=0.2", "avoidance_radius:=0.4",
      "plan_start:=[1.0, 2.0, 3.0]"], "parameter plan_start: must be [x, y] in metres"),
])
def test_the_tube_server_wants_a_file_or_a_map_with_radii(params, message):
    args = [x for p in params for x in ("-p", p)]
    res = subprocess.run([sys.executable, "-m", "vtube_tube_server.node", "--ros-args", *args],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


def test_an_integer_is_taken_for_a_float_parameter():
    """ROS users type -p max_speed:=1: an integer where a float is declared is that float."""
    node = AgentNode(parameter_overrides=[Parameter("max_speed", value=1),
                                          Parameter("control_rate", value=20),
                                          Parameter("latency_bound", value=0)])
    try:
        assert node.get_parameter("max_speed").value == 1.0
        assert node.get_parameter("max_speed").type_ == Parameter.Type.DOUBLE
        assert node.core.max_speed == 1.0 and node.core.control_period == 0.05
        assert node.core.settings.latency_bound == 0.0
    finally:
        node.destroy_node()


@pytest.mark.parametrize("module, param, message", [
    ("vtube_agent.node", "max_speed:=1000", "max_speed"),
    ("vtube_agent.node", "pose_topic:=bad topic", "parameter pose_topic: not a valid topic "
     "name (topic name must not contain characters other than alphanumerics, '_', '~', "
     "'{', or '}'), got 'bad topic'"),
    ("vtube_agent.node", "cmd_topic:=/a//b", "parameter cmd_topic: not a valid topic name"),
    ("vtube_agent.node", "tube_topic:=9tube", "parameter tube_topic: not a valid topic name"),
    ("vtube_agent.node", "land_topic:=x y", "parameter land_topic: not a valid topic name"),
    ("vtube_agent.node", "poses_topic:=/p oses", "parameter poses_topic: not a valid topic"),
    ("vtube_tube_server.node", "map_topic:=/m ap", "parameter map_topic: not a valid topic"),
])
def test_a_bad_number_or_topic_name_is_one_line_and_exit_2(module, param, message):
    res = subprocess.run([sys.executable, "-m", module, "--ros-args", "-p", param],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], res.stderr
