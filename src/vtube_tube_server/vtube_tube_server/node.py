"""``vtube-tube-server``: the ground station's latched state: the tube and the swarm command.

Room: node. Loads the tube, validates it and publishes ``/vtube/tube`` (``PolygonStamped``,
transient local) and ``/vtube/tube_markers`` (``MarkerArray``, transient local); serves
``~/reload`` (``std_srvs/Trigger``): re-reads ``tube_file`` and republishes, or refuses with the
reason and keeps the previous tube. Holds the swarm command: every request on
``/vtube/command_request`` (``go`` | ``hold``, from ``vtube-ctl``) is republished latched on
``/vtube/command``, so that an agent that starts late gets the last one (a command line tool
that exits cannot keep a latched sample). Reports on ``/diagnostics`` at 1 Hz.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_string, encode_string
from vtube_msgs_py.conversions import diagnostics, tube_to_markers, tube_to_polygon
from vtube_msgs_py.node_support import TickingNode, declare_settings, spin_node
from vtube_msgs_py.scenario import ScenarioError, load_tube
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.topics import (
    COMMAND_REQUEST_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    GO,
    HOLD,
    MARKERS_TOPIC,
    TUBE_TOPIC,
)


@dataclass(frozen=True)
class TubeServerParams(Settings):
    SECTION = "parameter"

    tube_file: str = setting("", "scenario or tube YAML file holding the tube")
    safety_radius: float = setting(0.0, "if > 0, also require Theorem 2 (iii) for this r_s",
                                   "m", 0.0, 100.0)
    avoidance_radius: float = setting(0.0, "r_a for the clearance check with safety_radius",
                                      "m", 0.0, 100.0)

    def check(self):
        if not self.tube_file:
            raise ValueError("parameter tube_file: must name a scenario or tube YAML file")
        if self.safety_radius > 0 and self.avoidance_radius <= self.safety_radius:
            raise ValueError(f"parameter avoidance_radius: {self.avoidance_radius:g} m must be "
                             f"greater than safety_radius {self.safety_radius:g} m")


class TubeServer(TickingNode):
    """Publishes one validated tube, latched."""

    def __init__(self, **kwargs):
        super().__init__("vtube_tube_server", **kwargs)
        self.params = declare_settings(self, TubeServerParams)
        self.tube = self._load()  # an invalid tube at start-up is fatal
        self.tube_pub = self.create_publisher(PolygonStamped, TUBE_TOPIC, qos.TUBE_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, qos.MARKERS_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, "~/reload", self._on_reload)
        self.command_pub = self.create_publisher(String, COMMAND_TOPIC, qos.LATCHED_QOS)
        self.command = None
        self.subscribe(String, COMMAND_REQUEST_TOPIC, self._on_command_request,
                       qos.COMMAND_REQUEST_QOS, raw=True)
        self.last_refusal = ""
        self.reloads = 0
        self._publish()
        self.every(1.0, self._publish_diagnostics)

    def _load(self):
        tube = load_tube(self.params.tube_file)
        if self.params.safety_radius > 0:
            tube.check_clearance(self.params.safety_radius, self.params.avoidance_radius)
        return tube

    def _publish(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self.tube_pub.publish(tube_to_polygon(self.tube, stamp))
        self.marker_pub.publish(tube_to_markers(self.tube, stamp))

    def _on_reload(self, request, response):
        try:
            self.tube = self._load()
        except (ScenarioError, ValueError) as exc:
            self.last_refusal = str(exc)
            response.success, response.message = False, f"refused, previous tube kept: {exc}"
            self.get_logger().error(response.message)
            return response
        self.reloads += 1
        self.last_refusal = ""
        self._publish()
        response.success = True
        response.message = f"published {self.tube.n_quads} quadrangles from " \
                           f"{self.params.tube_file}"
        return response

    def _on_command_request(self, data: bytes) -> None:
        try:
            command = decode_string(data).strip()
        except ValueError:
            return
        if command not in (GO, HOLD):
            self.get_logger().error(f"swarm command request refused: not go or hold: "
                                    f"{command!r}")
            return
        self.command = command
        self.command_pub.publish(encode_string(command))

    def _publish_diagnostics(self, now: float) -> None:
        if self.last_refusal:
            level, message = 1, f"last reload refused: {self.last_refusal}"
        else:
            level, message = 0, "publishing the tube"
        self.diag_pub.publish(diagnostics(
            self.get_clock().now().to_msg(), "vtube_tube_server", "tube", level, message,
            {"quadrangles": self.tube.n_quads, "frame_id": self.tube.frame_id,
             "reloads": self.reloads, "swarm_command": self.command or "none"}))


def main(args=None) -> int:
    return spin_node(lambda opts: TubeServer(), "vtube-tube-server", args,
                     "Publish a validated virtual tube, latched, with its markers.")


if __name__ == "__main__":
    sys.exit(main())
