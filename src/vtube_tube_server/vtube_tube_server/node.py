"""``vtube-tube-server``: the ground station's latched state: the tube and the swarm command.

Room: node. Loads the tube, validates it and publishes ``/vtube/tube`` (``PolygonStamped``,
transient local), ``/vtube/tube_markers`` (``MarkerArray``, transient local) and the exit
area where arrived agents park, ``/vtube/exit`` (``PolygonStamped``, empty: none) and
``/vtube/exit_slots`` (``PoseArray``, the slots in fill order), all stamped alike; serves
``~/reload`` (``std_srvs/Trigger``): re-reads ``tube_file`` and republishes, or refuses with the
reason and keeps the previous tube. Holds the swarm command: every request on
``/vtube/command_request`` (``go`` | ``hold``, from ``vtube-ctl``) is republished latched on
``/vtube/command``, so that an agent that starts late gets the last one (a command line tool
that exits cannot keep a latched sample). Reports on ``/diagnostics`` at 1 Hz.

With ``map_topic`` set (e.g. ``/map`` from nav2's ``map_server``) it plans the tube instead
of reading a file: on each ``nav_msgs/OccupancyGrid`` it runs ``vtube-plan``'s planner from
``plan_start`` to ``plan_goal`` for ``safety_radius`` and ``avoidance_radius`` and publishes
the result in the map's frame, with an exit area around the goal for ``plan_agents`` agents
(0: none); a map it cannot plan on keeps the previous tube (if any) and is reported
(ERROR) on ``/diagnostics``. ``~/reload`` plans again on the last map.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PolygonStamped, PoseArray
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import String
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from vtube_msgs_py import qos
from vtube_msgs_py.cdr import decode_string, encode_string
from vtube_msgs_py.conversions import (
    diagnostics,
    exit_to_messages,
    occupancy_grid_to_arrays,
    tube_to_markers,
    tube_to_polygon,
)
from vtube_msgs_py.node_support import TickingNode, declare_settings, spin_node
from vtube_msgs_py.scenario import ScenarioError, load_tube_and_exit
from vtube_msgs_py.settings import Settings, setting
from vtube_msgs_py.topics import (
    COMMAND_REQUEST_TOPIC,
    COMMAND_TOPIC,
    DIAGNOSTICS_TOPIC,
    EXIT_SLOTS_TOPIC,
    EXIT_TOPIC,
    GO,
    HOLD,
    MARKERS_TOPIC,
    TUBE_TOPIC,
)
from vtube_msgs_py.tube import Tube, TubeError
from vtube_planning.occupancy import OccupancyMap
from vtube_planning.planner import PlanError, plan_end, plan_tube


@dataclass(frozen=True)
class TubeServerParams(Settings):
    SECTION = "parameter"

    tube_file: str = setting("", "scenario or tube YAML file holding the tube")
    safety_radius: float = setting(0.0, "if > 0, also require Theorem 2 (iii) for this r_s",
                                   "m", 0.0, 100.0)
    avoidance_radius: float = setting(0.0, "r_a for the clearance check with safety_radius",
                                      "m", 0.0, 100.0)
    map_topic: str = setting("", "plan the tube on this nav_msgs/OccupancyGrid topic (e.g. "
                                 "/map) instead of reading tube_file")
    plan_start: tuple = setting((0.0, 0.0), "map planning: [x, y] where the swarm starts, "
                                            "in the map frame [m]")
    plan_goal: tuple = setting((0.0, 0.0), "map planning: [x, y] where the swarm ends up: "
                                           "the tube's end, or its exit area's [m]")
    plan_agents: int = setting(0, "map planning: also plan an exit area around the goal with "
                                  "a parking slot for this many agents (0: none, they fly "
                                  "on; the tube then ends at the goal)",
                               "", 0, 10000)

    def check(self):
        if bool(self.tube_file) == bool(self.map_topic):
            raise ValueError("parameter tube_file: give either tube_file or map_topic, got "
                             f"tube_file {self.tube_file!r} and map_topic {self.map_topic!r}")
        if self.safety_radius > 0 and self.avoidance_radius <= self.safety_radius:
            raise ValueError(f"parameter avoidance_radius: {self.avoidance_radius:g} m must be "
                             f"greater than safety_radius {self.safety_radius:g} m")
        if self.map_topic:
            if not self.safety_radius > 0:
                raise ValueError("parameter safety_radius: map planning needs the agents' "
                                 f"radii, got {self.safety_radius:g}")
            for name in ("plan_start", "plan_goal"):
                value = getattr(self, name)
                if len(value) != 2:
                    raise ValueError(f"parameter {name}: must be [x, y] in metres, got "
                                     f"{list(value)}")
            if tuple(self.plan_start) == tuple(self.plan_goal):
                raise ValueError(f"parameter plan_goal: must differ from plan_start, got "
                                 f"{list(self.plan_goal)}")


class TubeServer(TickingNode):
    """Publishes one validated tube, latched."""

    sim_turn_period = 0.05  # [s, wall] on simulated time: see TickingNode

    def __init__(self, **kwargs):
        super().__init__("vtube_tube_server", **kwargs)
        self.params = declare_settings(self, TubeServerParams)
        self.map = None  # the last OccupancyMap (map planning)
        self.map_frame = ""
        self.last_refusal = ""
        # An invalid tube file at start-up is fatal; a map arrives later, or never.
        self.tube, self.exit_area = (None, None) if self.params.map_topic else self._load()
        self.tube_pub = self.create_publisher(PolygonStamped, TUBE_TOPIC, qos.TUBE_QOS)
        self.exit_pub = self.create_publisher(PolygonStamped, EXIT_TOPIC, qos.TUBE_QOS)
        self.slots_pub = self.create_publisher(PoseArray, EXIT_SLOTS_TOPIC, qos.TUBE_QOS)
        self.marker_pub = self.create_publisher(MarkerArray, MARKERS_TOPIC, qos.MARKERS_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                              qos.DIAGNOSTICS_QOS)
        self.create_service(Trigger, "~/reload", self._on_reload)
        self.command_pub = self.create_publisher(String, COMMAND_TOPIC, qos.LATCHED_QOS)
        self.command = None
        self.subscribe(String, COMMAND_REQUEST_TOPIC, self._on_command_request,
                       qos.COMMAND_REQUEST_QOS, raw=True)
        self.reloads = 0
        if self.tube is not None:
            self._publish()
        else:
            self.create_subscription(OccupancyGrid, self.params.map_topic, self._on_map,
                                     qos.MAP_QOS)
        self.every(1.0, self._publish_diagnostics)

    def _load(self):
        """``(tube, exit area or None)``."""
        if self.params.map_topic:
            return self._plan()
        tube, exit_area = load_tube_and_exit(self.params.tube_file)
        if self.params.safety_radius > 0:
            tube.check_clearance(self.params.safety_radius, self.params.avoidance_radius)
        return tube, exit_area

    def _plan(self):
        if self.map is None:
            raise ValueError(f"no map received on {self.params.map_topic} yet")
        p = self.params
        planned = plan_tube(self.map, p.plan_start, p.plan_goal, p.safety_radius,
                            p.avoidance_radius, where=("plan_start", "plan_goal"))
        tube = Tube(planned.left, planned.right, self.map_frame)
        tube.check_clearance(p.safety_radius, p.avoidance_radius)
        if not p.plan_agents:
            return tube, None
        ending = plan_end(self.map, planned, p.plan_goal, p.plan_agents, p.safety_radius,
                          p.avoidance_radius, frame_id=self.map_frame)
        return ending.tube, ending.exit_area

    def _on_map(self, msg) -> None:
        try:
            blocked, resolution, origin, frame_id = occupancy_grid_to_arrays(msg)
            self.map = OccupancyMap(blocked, resolution, origin, self.params.map_topic)
            self.map_frame = frame_id or "map"
            self.tube, self.exit_area = self._plan()
        except (PlanError, TubeError, ValueError) as exc:
            self.last_refusal = f"cannot plan on the map from {self.params.map_topic}: {exc}"
            self.get_logger().error(self.last_refusal)
            return
        self.last_refusal = ""
        self.get_logger().info(f"planned {self.tube.n_quads} quadrangles on "
                               f"{self.params.map_topic}")
        self._publish()

    def _publish(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self.tube_pub.publish(tube_to_polygon(self.tube, stamp))
        area, slots = exit_to_messages(self.exit_area, self.tube.frame_id, stamp)
        self.exit_pub.publish(area)
        self.slots_pub.publish(slots)
        self.marker_pub.publish(tube_to_markers(self.tube, stamp))

    def _on_reload(self, request, response):
        try:
            self.tube, self.exit_area = self._load()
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
                           f"{self.params.tube_file or self.params.map_topic}"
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
        if self.tube is None and self.last_refusal:
            level, message = 2, self.last_refusal
        elif self.tube is None:
            level, message = 1, f"waiting for a map on {self.params.map_topic}"
        elif self.last_refusal:
            level, message = 1, f"last reload refused: {self.last_refusal}"
        else:
            level, message = 0, "publishing the tube"
        self.diag_pub.publish(diagnostics(
            self.get_clock().now().to_msg(), "vtube_tube_server", "tube", level, message,
            {"quadrangles": self.tube.n_quads if self.tube else 0,
             "exit_slots": len(self.exit_area.slots) if self.exit_area is not None else 0,
             "frame_id": self.tube.frame_id if self.tube else "",
             "reloads": self.reloads, "swarm_command": self.command or "none"}))


def main(args=None) -> int:
    return spin_node(lambda opts: TubeServer(), "vtube-tube-server", args,
                     "Publish a validated virtual tube, latched, with its markers.")


if __name__ == "__main__":
    sys.exit(main())
