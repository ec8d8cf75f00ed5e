"""Topic names of vtube's ROS interface, in one place (no ROS imports, so the bag tools can
use them on a machine without ROS).

Room: ROS interface constants. QoS profiles are in :mod:`vtube_msgs_py.qos`.
"""

#: The tube, ``geometry_msgs/PolygonStamped``, latched.
TUBE_TOPIC = "/vtube/tube"
#: The exit area past the finishing line, ``geometry_msgs/PolygonStamped``, latched; an
#: empty polygon: there is none (agents fly on).
EXIT_TOPIC = "/vtube/exit"
#: Its parking slots in fill order, ``geometry_msgs/PoseArray``, latched, stamped as the
#: exit area it belongs to.
EXIT_SLOTS_TOPIC = "/vtube/exit_slots"
#: The tube for RViz and Foxglove, ``visualization_msgs/MarkerArray``, latched.
MARKERS_TOPIC = "/vtube/tube_markers"
#: Every agent's pose as the agents see them, ``geometry_msgs/PoseArray`` (no IDs).
POSES_TOPIC = "/vtube/poses"
#: On simulated time, every body of one motion capture frame, ``geometry_msgs/PoseArray``,
#: in the order of :data:`AGENT_NAMES_TOPIC`, NaN where the frame does not see the body: the
#: agents' own poses, one message a frame (as a mocap system's frame carries every rigid
#: body), where the lab has a ``/<name>/pose`` topic per body.
BODIES_TOPIC = "/vtube/bodies"
#: On simulated time, one agent process's commands of one control instant,
#: ``trajectory_msgs/MultiDOFJointTrajectory``: stamped with the instant, the agents named
#: in ``joint_names``, one point whose ``velocities`` are their commands (the tube's frame):
#: one message a process and instant, where the lab has a ``/<name>/cmd_vel`` per vehicle.
SIM_COMMANDS_TOPIC = "/vtube/sim_commands"
#: The simulator's true positions, ``geometry_msgs/PoseArray``, every agent, in the order
#: of :data:`AGENT_NAMES_TOPIC` (what a run is judged on).
GROUND_TRUTH_TOPIC = "/vtube/ground_truth"
#: ``std_msgs/String``, latched: the agent names of :data:`GROUND_TRUTH_TOPIC`,
#: comma-separated, in its order.
AGENT_NAMES_TOPIC = "/vtube/agent_names"
#: The swarm command, ``std_msgs/String`` (``go`` | ``hold``), latched by the tube server
#: so that an agent that joins late gets it.
COMMAND_TOPIC = "/vtube/command"
#: Requests to change the swarm command (``vtube-ctl``), ``std_msgs/String``; the tube
#: server republishes each one on :data:`COMMAND_TOPIC`.
COMMAND_REQUEST_TOPIC = "/vtube/command_request"
#: The operator's heartbeat, ``std_msgs/String`` (any text).
HEARTBEAT_TOPIC = "/vtube/heartbeat"
#: The swarm commands.
GO, HOLD = "go", "hold"
#: ``diagnostic_msgs/DiagnosticArray``.
DIAGNOSTICS_TOPIC = "/diagnostics"
#: Simulated time, ``rosgraph_msgs/Clock``: the sim publishes it, nodes run with
#: ``use_sim_time`` (the ROS convention).
CLOCK_TOPIC = "/clock"
#: The sim's instants for the agents, ``std_msgs/UInt64MultiArray``: ``[t, go, n_0, n_1,
#: ...]``, after what each instant brought: its time [ns], when go takes effect [ns] (0:
#: not yet), and how many messages the sim has published so far on each topic of
#: :data:`SIM_TOPICS_TOPIC`, so that an agent hands out exactly what came before each
#: instant, whatever order the middleware delivers different topics in.
SIM_INSTANT_TOPIC = "/vtube/sim_instant"
#: The topics counted on :data:`SIM_INSTANT_TOPIC`, ``std_msgs/String``, comma-separated,
#: latched.
SIM_TOPICS_TOPIC = "/vtube/sim_topics"
#: When go takes effect on simulated time, ``rosgraph_msgs/Clock``, latched: the sim
#: announces it before its clock gets there, so that every agent starts at that instant.
GO_TIME_TOPIC = "/vtube/go_time"


def pose_topic(name: str) -> str:
    """``/<name>/pose``."""
    return f"/{name}/pose"


def cmd_topic(name: str) -> str:
    """``/<name>/cmd_vel``."""
    return f"/{name}/cmd_vel"


def land_topic(name: str) -> str:
    """``/<name>/land`` (``std_msgs/Empty``: tello_ros and crazyswarm2 drivers take one)."""
    return f"/{name}/land"
