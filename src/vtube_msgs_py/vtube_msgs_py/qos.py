"""Named QoS profiles of vtube's ROS interface (one place for all nodes; topic names are in
:mod:`vtube_msgs_py.topics`).

Room: ROS interface constants. Importing this module touches no global rclpy state.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: The tube, latched: a late joiner (an agent restarted mid-run, the recorder) still gets the
#: last tube; reliable so it is never lost; depth 1 since only the newest tube matters.
TUBE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Tube markers: latched like the tube, so RViz or Foxglove opened later still draws it.
MARKERS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Poses, as motion capture drivers publish them (vrpn_mocap, motion_capture_tracking): best
#: effort, since a late pose is worthless and a newer one follows; keep the last 5. A best
#: effort subscriber also matches reliable publishers.
POSE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Poses on simulated time, published by the sim and taken by the agents: reliable, keeping
#: the last 100. Every frame counts there (the batch simulator's agents get each one, and
#: an agent waits for every frame an instant counts): a sample dropped on the way (a full
#: shared-memory port of a starved process) is sent again. A process the sim does not wait
#: for may be a few turns behind while it runs ahead.
SIM_POSE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: An agent's own pose, subscribed: as :data:`POSE_QOS`, keeping only the newest. The agent
#: takes its messages once per control period (``TickingNode``); its own model needs one
#: pose per period, and at 120 Hz mocap and 50 Hz control the 1.4 older ones cost a host of
#: 25 agents 2100 takes a second for little.
OWN_POSE_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: Velocity commands: reliable so a command is not silently lost on a lossy link; depth 1
#: because only the newest command may be acted on.
CMD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Velocity commands as the sim's stand-in vehicles take them: best effort (it matches
#: :data:`CMD_QOS`'s reliable publishers), keeping every command that arrives while the
#: sim's loop is held up (up to 2 s at 50 Hz).
#:
#: * Every command kept: the sim applies each from when it arrived, in its turn, as a
#:   vehicle would have followed it. Keeping only the newest, a stalled loop saw only the
#:   last of them, and its vehicle flew the old command until that one's arrival (a
#:   saturated 100-agent flight: 11 cm from what the agent's own model had, whose
#:   uncertainty was a few millimetres).
#: * Best effort: a reliable reader delivers in order, so a sample lost on the way holds
#:   back every later one until the writer's heartbeat has it repaired (Fast DDS: up to
#:   3 s). At go of a saturated 100-agent flight the sim flew vehicles of one container
#:   0.4 to 1 s after their agents' first commands, which the recorder had on time. A
#:   vehicle misses a lost command instead, and flies the previous one one period longer.
SIM_CMD_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: One process's commands of one instant on simulated time (``SIM_COMMANDS_TOPIC``), both
#: ends: the sim waits for each, so every one must arrive (reliable); a process sends an
#: instant's again when the sim repeats it.
SIM_COMMANDS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=100,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: /diagnostics, the ROS default (reliable, keep last 10), as diagnostic_aggregator expects.
DIAGNOSTICS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)

#: Latched state (the agent names of the ground truth, the swarm command): reliable, kept
#: for late joiners, and only the newest value matters.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Requests to change the swarm command: reliable, so a ``go`` or ``hold`` is never lost,
#: and kept until the tube server has it.
COMMAND_REQUEST_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: The operator's heartbeat: best effort and depth 1, only its freshness matters (a best
#: effort subscriber also matches a reliable publisher).
HEARTBEAT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT,
    durability=DurabilityPolicy.VOLATILE,
)

#: An occupancy grid to plan on: latched, as nav2's map_server publishes ``/map``
#: (reliable, transient local, depth 1), so a late planner still gets it.
MAP_QOS = LATCHED_QOS

#: ``/clock`` of a simulated run: reliable, keep the last 1000. The sim publishes a time at
#: every instant of its world; a node attributes each message it takes to the first clock
#: message that followed it (``sim_clock.SimClock``), so it must not lose one between
#: two of its turns.
CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
