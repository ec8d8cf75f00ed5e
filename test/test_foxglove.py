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
