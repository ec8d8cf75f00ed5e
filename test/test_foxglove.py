"""The Foxglove live view through a real WebSocket client (subprotocol foxglove.sdk.v1):
its channels, the tube as CDR and as lines, the agents' discs coloured by state, their
statuses, and the latched tube sent again to a client that connects later."""

import asyncio
import json
import struct
import threading
import time

import pytest
import rclpy
import websockets
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PolygonStamped, PoseStamped
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from vtube_bringup.foxglove_bridge import FoxgloveBridge
from vtube_msgs_py import cdr, qos
from vtube_msgs_py.conversions import polygon_to_tube, tube_to_polygon
from vtube_msgs_py.node_support import make_executor, step_nodes
from vtube_msgs_py.tube import Tube

TUBE = Tube([[0, 2], [10, 2], [16, 5]], [[0, -2], [10, -2], [17, 1]])


class Client:
    """A Foxglove WebSocket client in its own thread: subscribes to every channel it is
    offered and keeps what it receives."""

    def __init__(self, port: int):
        self.port = port
        self.subprotocol = None
        self.channels = {}  # topic: advertised channel
        self.messages = {}  # topic: [payload bytes]
        self.stop = False
        self.thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self.thread.start()

    async def _run(self):
        async with websockets.connect(f"ws://127.0.0.1:{self.port}",
                                      subprotocols=["foxglove.sdk.v1"]) as ws:
            self.subprotocol = ws.subprotocol
            by_sub = {}
            while not self.stop:
                try:
                    frame = await asyncio.wait_for(ws.recv(), 0.2)
                except TimeoutError:
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg["op"] == "advertise":
                        subs = []
                        for ch in msg["channels"]:
                            self.channels[ch["topic"]] = ch
                            sub_id = len(by_sub)
                            by_sub[sub_id] = ch["topic"]
                            subs.append({"id": sub_id, "channelId": ch["id"]})
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif frame[0] == 1:  # messageData: u32 subscription, u64 time, payload
                    (sub_id,) = struct.unpack_from("<I", frame, 1)
                    self.messages.setdefault(by_sub[sub_id], []).append(frame[13:])

    def close(self):
        self.stop = True
        self.thread.join(timeout=5)


def _status(name, state, pose_topic, radius):
    values = {"state": state, "pose_topic": pose_topic, "safety_radius": str(radius)}
    return DiagnosticArray(status=[DiagnosticStatus(
        name=f"vtube_agent: {name}", hardware_id=name, level=b"\x00", message=f"{state} here",
        values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])])


@pytest.mark.live
def test_live_view_through_a_websocket_client():
    rclpy.init()
    node = rclpy.create_node("fox_harness")
    tube_pub = node.create_publisher(PolygonStamped, "/vtube/tube", qos.TUBE_QOS)
    diag_pub = node.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS_QOS)
    pose_pub = node.create_publisher(PoseStamped, "/cf1/pose", qos.POSE_QOS)
    bridge = FoxgloveBridge(parameter_overrides=[Parameter("port", value=0)])
    executor = make_executor("events")
    executor.add_node(node)
    executor.add_node(bridge)
    first = second = None
    try:
        tube_pub.publish(tube_to_polygon(TUBE))
        first = Client(bridge.port)

        def spin_until(predicate, timeout=15.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                diag_pub.publish(_status("cf1", "flying", "/cf1/pose", 0.25))
                pose_pub.publish(cdr.encode_pose_stamped(0, 0, "world", 3.5, -0.5))
                step_nodes(executor, [node, bridge], max_wait=0.02)
                if predicate():
                    return True
            return False

        assert spin_until(lambda: {"/vtube/tube", "/vtube/scene/agents", "/vtube/agents"}
                          <= set(first.messages))
        assert first.subprotocol == "foxglove.sdk.v1"
        ch = first.channels
        assert ch["/vtube/tube"]["encoding"] == "cdr"
        assert ch["/vtube/tube"]["schemaName"] == "geometry_msgs/msg/PolygonStamped"
        assert ch["/vtube/scene/tube"]["schemaName"] == "foxglove.SceneUpdate"
        assert ch["/vtube/scene/agents"]["schemaName"] == "foxglove.SceneUpdate"
        # The tube's CDR is the tube.
        got = polygon_to_tube(deserialize_message(first.messages["/vtube/tube"][-1],
                                                  PolygonStamped))
        assert got.frame_id == "world" and abs(got.left - TUBE.left).max() < 1e-5
        # Lines of the tube: the scene holds its frame and vertices (protobuf doubles).
        scene = first.messages["/vtube/scene/tube"][-1]
        assert b"world" in scene and struct.pack("<d", 16.0) in scene
        # The agent: a disc of diameter 2 r_s at its pose, coloured green (flying).
        agents = first.messages["/vtube/scene/agents"][-1]
        assert b"cf1 (flying)" in agents
        assert struct.pack("<d", 3.5) in agents and struct.pack("<d", 0.5) in agents
        assert struct.pack("<d", 0.7) in agents  # green of "flying"
        status = json.loads(first.messages["/vtube/agents"][-1])
        assert status["name"] == "cf1" and status["state"] == "flying"
        assert status["level"] == "OK" and status["message"] == "flying here"
        # A client that connects later still gets the latched tube.
        second = Client(bridge.port)
        assert spin_until(lambda: "/vtube/tube" in second.messages
                          and "/vtube/scene/tube" in second.messages)
    finally:
        for c in (first, second):
            if c is not None:
                c.close()
        executor.remove_node(bridge)
        bridge.destroy_node()
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown()


def _fields(data: bytes) -> dict:
    """A protobuf message's fields, ``{number: [value]}`` (varints as ints, 64-bit fields
    as doubles, length-delimited as bytes), read from the wire format."""
    out: dict = {}
    i = 0
    while i < len(data):
        key, i = _varint(data, i)
        number, kind = key >> 3, key & 7
        if kind == 0:
            value, i = _varint(data, i)
        elif kind == 1:
            (value,) = struct.unpack_from("<d", data, i)
            i += 8
        elif kind == 2:
            size, i = _varint(data, i)
            value, i = data[i:i + size], i + size
        elif kind == 5:
            (value,) = struct.unpack_from("<f", data, i)
            i += 4
        else:
            raise ValueError(f"protobuf wire type {kind}")
        out.setdefault(number, []).append(value)
    return out


def _varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = data[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def scene_positions(payload: bytes) -> dict:
    """``{entity id: (x, y)}`` of a ``foxglove.SceneUpdate`` (entities: field 2; an
    entity's id: 3, its cylinders: 10; a cylinder's pose: 1; a pose's position: 1; x, y:
    1, 2, absent when 0)."""
    out = {}
    for entity in _fields(payload).get(2, []):
        e = _fields(entity)
        position = _fields(_fields(_fields(e[10][0])[1][0])[1][0])
        out[e[3][0].decode()] = (position.get(1, [0.0])[0], position.get(2, [0.0])[0])
    return out


def test_scene_positions_reads_what_the_bridge_writes():
    from vtube_bringup.foxglove_bridge import agents_scene

    scene = agents_scene({"a": ((1.5, -2.25), 0.2, "flying"), "b": ((0.0, 3.0), 0.2, "")},
                         "world", 123)
    assert scene_positions(scene.encode()) == {"a": (1.5, -2.25), "b": (0.0, 3.0)}


def _free_tcp_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.live
@pytest.mark.slow
@pytest.mark.parametrize("clock", ["sim", "wall"])
def test_every_agent_moves_in_the_live_view_of_a_launched_flight(tmp_path, clock):
    """vtube-launch --foxglove on each clock, watched by a WebSocket client: every agent of
    the scenario is in the agents' scene and moves (on the sim clock the agents' own poses
    are the sim's /vtube/bodies frames, not topics of their own)."""
    import subprocess
    import sys

    from vtube_msgs_py.scenario import load_scenario

    names = load_scenario("config/paper_lab.yaml").names
    port = _free_tcp_port()
    proc = subprocess.Popen([sys.executable, "-m", "vtube_bringup.launch",
                             "config/paper_lab.yaml", "--out", str(tmp_path / "run"),
                             "--quiet", "--clock", clock, "--duration", "20",
                             "--foxglove", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        deadline = time.monotonic() + 120.0
        seen: dict = {}
        while time.monotonic() < deadline and proc.poll() is None:
            if client is None:
                try:
                    import socket
                    socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                    client = Client(port)
                except OSError:
                    time.sleep(0.5)
                    continue
            for payload in list(client.messages.get("/vtube/scene/agents", [])):
                for name, xy in scene_positions(payload).items():
                    seen.setdefault(name, set()).add(xy)
            if all(len(seen.get(n, ())) >= 2 for n in names):
                break
            time.sleep(0.5)
        assert client is not None and client.subprotocol == "foxglove.sdk.v1"
        assert {n: len(seen.get(n, ())) >= 2 for n in names} == {n: True for n in names}, \
            f"positions seen per agent: { {n: len(v) for n, v in seen.items()} }"
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
