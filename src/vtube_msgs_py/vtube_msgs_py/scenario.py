"""Scenario files: a tube, the agents and optional controller and sim settings (no ROS).

Room: layer 1, plain data. The loader checks structure, types, the tube's geometry and
Assumption 1, the agents' settings (:class:`~vtube_msgs_py.settings.AgentSettings`) and the
loop (:class:`~vtube_msgs_py.settings.LoopSettings`). It does not know the control laws:
the ``controller`` mapping is checked for its structure here and by the chosen law when it
is built (``vtube_agent.laws.make_law``), which owns its settings.

Schema (every key other than these is an error)::

    tube:
      frame_id: world          # optional
      left:  [[x, y], ...]     # p_fl,0 .. p_fl,N  [m]
      right: [[x, y], ...]     # p_fr,0 .. p_fr,N  [m]
      # or, instead of left/right, the authors' form:
      # sections: [{centre: [x, y], heading: h, half_width: w}, ...]   # [m, rad, m]
    agents:
      safety_radius: 0.5       # r_s [m]
      avoidance_radius: 0.8    # r_a [m], > r_s
      positions: [[x, y], ...] # initial positions [m]; names agent_0 .. agent_{M-1}
      max_speed: 3.0           # [m/s], a number or a list of M numbers
      names: [a, b, ...]       # optional, M distinct ROS names
      latency_bound: 0.0       # optional AgentSettings keys, the same for every agent
    controller: {law: modified, k1, k2, k3, ...}  # optional; keys depend on the law
    sim: {dt: 0.001, duration: 60.0, ...}         # optional LoopSettings keys
    exit:                      # optional: where arrived agents park (vtube_msgs_py.exit_area)
      polygon: [[x, y], ...]   # convex; the finishing line is one of its edges  [m]
      slots: [[x, y], ...]     # optional; default a grid 2 r_a apart, r_a inside  [m]
    faults:                    # optional: vehicles that stop taking commands in flight
      - {agent: agent_3, at: 15.0}              # from 15 s after go, for good (a dead agent)
      - {agent: agent_7, at: 5.0, for: 2.0}     # a link down for 2 s  [s]

``agents.on_arrival`` (``auto``: ``park`` with an exit area, else ``fly_on``) says what
agents do past the finishing line; ``park`` and ``land`` need an exit area.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from vtube_msgs_py.exit_area import (
    ExitArea,
    boundary_segments,
    make_exit_area,
    resolve_on_arrival,
)
from vtube_msgs_py.settings import AgentSettings, LoopSettings
from vtube_msgs_py.tube import Tube, TubeError, segment_distance

#: The control law when a scenario names none.
DEFAULT_LAW = "modified"
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_FAULT_KEYS = {"agent", "at", "for"}
_AGENT_KEYS = {"safety_radius", "avoidance_radius", "positions", "max_speed", "names"}


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the key and its value."""


@dataclass(frozen=True)
class Fault:
    """A vehicle that takes no commands from ``at`` [s after go] for ``duration`` [s] (None:
    for good, as when its agent's process dies). Its vehicle then acts as its failsafe
    says (``cmd_timeout``: it stops once its last command is that old)."""

    agent: str
    at: float
    duration: float | None = None

    def down(self, t: float) -> bool:
        """Whether the link is down at ``t`` [s after go]."""
        return self.at <= t and (self.duration is None or t < self.at + self.duration)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario.

    Attributes:
        tube: The tube.
        names: Agent names, ``(M,)``.
        positions: Initial positions ``(M, 2)`` [m].
        max_speeds: ``v_m,i`` ``(M,)`` [m/s].
        safety_radius: ``r_s`` [m].
        avoidance_radius: ``r_a`` [m].
        agent: What every agent is told besides its law (latency bound, response time, ...).
        law: Name of the control law.
        controller: The law's settings from the file (checked by the law).
        sim: The loop both simulators reproduce, and the duration and step.
        exit_area: Where arrived agents park, or None (they fly on).
        faults: Vehicles that stop taking commands in flight.
        source: Where it was loaded from.
    """

    tube: Tube
    names: tuple[str, ...]
    positions: np.ndarray
    max_speeds: np.ndarray
    safety_radius: float
    avoidance_radius: float
    agent: AgentSettings = field(default_factory=AgentSettings)
    law: str = DEFAULT_LAW
    controller: dict = field(default_factory=dict)
    sim: LoopSettings = field(default_factory=LoopSettings)
    exit_area: ExitArea | None = None
    faults: tuple[Fault, ...] = ()
    source: str = "<memory>"

    @property
    def n_agents(self) -> int:
        return len(self.names)

    @property
    def dt(self) -> float:
        """Integration step of the batch simulator [s]."""
        return self.sim.dt

    @property
    def duration(self) -> float:
        """Longest run [s]."""
        return self.sim.duration

    @property
    def on_arrival(self) -> str:
        """What agents do past the finishing line, ``auto`` resolved: ``park``, ``land``
        or ``fly_on``."""
        return resolve_on_arrival(self.agent.on_arrival, self.exit_area is not None)


def _read_yaml(path: Path):
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ScenarioError(f"{path}: not valid YAML{where}") from None


def load_scenario(path) -> Scenario:
    """Load and validate a scenario YAML file.

    Raises:
        ScenarioError: unreadable file, bad YAML, unknown or missing keys, bad values,
            invalid tube, or initial positions that violate Assumption 1.
    """
    path = Path(path)
    return scenario_from_dict(_read_yaml(path), source=str(path))


def load_tube(path) -> Tube:
    """Load a tube from a scenario file or a file holding only the ``tube`` mapping
    (with or without the ``tube:`` key)."""
    path = Path(path)
    data = _read_yaml(path)
    if isinstance(data, dict) and "tube" in data:
        data = data["tube"]
    return _with_source(str(path), tube_from_dict, data)


def load_tube_and_exit(path) -> tuple[Tube, ExitArea | None]:
    """The tube and the exit area (None without one) of a scenario file, or of a file
    holding the ``tube`` mapping and optionally an ``exit`` mapping with explicit slots (a
    tube file knows no radii to lay a grid for)."""
    path = Path(path)
    data = _read_yaml(path)
    if isinstance(data, dict) and "agents" in data:
        scenario = load_scenario(path)
        return scenario.tube, scenario.exit_area
    if isinstance(data, dict) and "tube" in data:
        tube = _with_source(str(path), tube_from_dict, data["tube"])
        if data.get("exit") is None:
            return tube, None
        return tube, _with_source(str(path), exit_from_dict, tube, data["exit"], None, None)
    return _with_source(str(path), tube_from_dict, data), None


def _with_source(source, fn, *args):
    try:
        return fn(*args)
    except (TubeError, ScenarioError) as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    except ValueError as exc:  # settings schemas raise ValueError naming the key
        raise ScenarioError(f"{source}: {exc}") from None


def tube_from_dict(data) -> Tube:
    """Build a tube from ``{frame_id?, left, right}`` or ``{frame_id?, sections}``."""
    if isinstance(data, dict) and "sections" in data:
        _check_keys("tube", data, required={"sections"}, optional={"frame_id"})
        return _tube_from_sections(data["sections"], data.get("frame_id", "world"))
    _check_keys("tube", data, required={"left", "right"}, optional={"frame_id"})
    return Tube(data["left"], data["right"], data.get("frame_id", "world"))


def _tube_from_sections(sections, frame_id) -> Tube:
    if not isinstance(sections, list) or len(sections) < 2:
        raise ScenarioError(f"tube.sections: needs a list of at least two sections, got "
                            f"{sections!r}"[:200])
    centres, headings, widths = [], [], []
    for q, section in enumerate(sections):
        where = f"tube.sections[{q}]"
        _check_keys(where, section, required={"centre", "heading", "half_width"},
                    optional=set())
        centre = _points(f"{where}.centre", [section["centre"]])[0]
        heading = _number(f"{where}.heading", section["heading"])
        width = _positive(f"{where}.half_width", section["half_width"])
        centres.append(centre)
        headings.append(heading)
        widths.append(width)
    return Tube.from_sections(centres, headings, widths, frame_id)


def scenario_from_dict(data, source: str = "<memory>") -> Scenario:
    """Build a scenario from the parsed YAML mapping (see the module docstring)."""
    return _with_source(source, _scenario_from_dict, data, source)


def _scenario_from_dict(data, source: str) -> Scenario:
    _check_keys("scenario", data, required={"tube", "agents"},
                optional={"controller", "sim", "exit", "faults"})
    tube = tube_from_dict(data["tube"])
    agents = data["agents"]
    _check_keys("agents", agents,
                required={"safety_radius", "avoidance_radius", "positions", "max_speed"},
                optional=(_AGENT_KEYS | {f for f in AgentSettings.__dataclass_fields__}))
    r_s = _positive("agents.safety_radius", agents["safety_radius"])
    r_a = _positive("agents.avoidance_radius", agents["avoidance_radius"])
    if r_a <= r_s:
        raise ScenarioError(
            f"agents.avoidance_radius: {r_a:g} m must be greater than safety_radius {r_s:g} m")
    positions = _points("agents.positions", agents["positions"])
    m = positions.shape[0]
    speeds = agents["max_speed"]
    if isinstance(speeds, list):
        if len(speeds) != m:
            raise ScenarioError(
                f"agents.max_speed: {len(speeds)} speeds for {m} agents")
        max_speeds = np.array([_positive(f"agents.max_speed[{i}]", v)
                               for i, v in enumerate(speeds)])
    else:
        max_speeds = np.full(m, _positive("agents.max_speed", speeds))
    names = tuple(agents.get("names", [f"agent_{i}" for i in range(m)]))
    if len(names) != m:
        raise ScenarioError(f"agents.names: {len(names)} names for {m} agents")
    for i, name in enumerate(names):
        if not isinstance(name, str) or not _NAME.match(name):
            raise ScenarioError(f"agents.names[{i}]: not a valid ROS name: {name!r}")
    if len(set(names)) != m:
        raise ScenarioError(f"agents.names: names are not distinct: {list(names)}")
    agent = AgentSettings.from_mapping({k: v for k, v in agents.items()
                                        if k not in _AGENT_KEYS})
    controller = dict(data.get("controller") or {})
    if not isinstance(data.get("controller") or {}, dict):
        raise ScenarioError(f"controller: expected a mapping, got {data['controller']!r}")
    law = controller.pop("law", DEFAULT_LAW)
    if not isinstance(law, str) or not law:
        raise ScenarioError(f"controller.law: must be the name of a control law, got {law!r}")
    for key, value in controller.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ScenarioError(f"controller.{key}: must be a number, got {value!r}")
    sim = LoopSettings.from_mapping(data.get("sim"))
    exit_area = None
    if data.get("exit") is not None:
        exit_area = exit_from_dict(tube, data["exit"], r_s, r_a, m)
    resolve_on_arrival(agent.on_arrival, exit_area is not None)
    check_initial_positions(tube, positions, r_s, names)
    faults = faults_from_list(data.get("faults"), names)
    positions.setflags(write=False)
    max_speeds.setflags(write=False)
    return Scenario(tube=tube, names=names, positions=positions, max_speeds=max_speeds,
                    safety_radius=r_s, avoidance_radius=r_a, agent=agent, law=law,
                    controller=controller, sim=sim, exit_area=exit_area, faults=faults,
                    source=source)


def faults_from_list(data, names) -> tuple[Fault, ...]:
    """The ``faults`` list: each ``{agent, at, for?}`` with an agent of ``names``."""
    if data is None:
        return ()
    if not isinstance(data, list):
        raise ScenarioError(f"faults: expected a list, got {data!r}"[:200])
    out = []
    for k, item in enumerate(data):
        where = f"faults[{k}]"
        _check_keys(where, item, required={"agent", "at"}, optional=_FAULT_KEYS)
        if item["agent"] not in names:
            raise ScenarioError(f"{where}.agent: no agent named {item['agent']!r}")
        at = _number(f"{where}.at", item["at"])
        if at < 0:
            raise ScenarioError(f"{where}.at: must be >= 0, got {item['at']!r}")
        length = None if item.get("for") is None else _positive(f"{where}.for", item["for"])
        out.append(Fault(item["agent"], at, length))
    return tuple(out)


def exit_from_dict(tube: Tube, data, safety_radius: float | None,
                   avoidance_radius: float | None, n_agents: int | None = None) -> ExitArea:
    """The exit area from ``{polygon, slots?}``, validated for the tube, radii and agents
    (without radii the slots must be given)."""
    _check_keys("exit", data, required={"polygon"}, optional={"slots"})
    return make_exit_area(tube, data["polygon"], data.get("slots"),
                          safety_radius=safety_radius, avoidance_radius=avoidance_radius,
                          n_agents=n_agents)


def check_initial_positions(tube: Tube, positions: np.ndarray, safety_radius: float,
                            names) -> None:
    """Assumption 1: every safety disc inside the tube, clear of its legs and of the start
    section (all four sides of ``Q_1``: the entry is a wall), and the discs pairwise
    disjoint.

    Raises:
        ScenarioError: naming the agents and the distances.
    """
    clearance = np.where(tube.contains(positions), 1.0, -1.0) * segment_distance(
        positions, boundary_segments(tube))
    for i in np.flatnonzero(clearance <= safety_radius):
        where = "outside the tube" if clearance[i] < 0 else "too close to the tube boundary"
        raise ScenarioError(
            f"agents.positions[{i}] ({names[i]}) at ({positions[i, 0]:g}, {positions[i, 1]:g}) "
            f"is {where}: distance {clearance[i]:.6g} m, needs > r_s = {safety_radius:g} m "
            f"(Assumption 1)")
    q = tube.locate(positions)
    for i in np.flatnonzero(q > tube.n_quads):
        raise ScenarioError(
            f"agents.positions[{i}] ({names[i]}) at ({positions[i, 0]:g}, {positions[i, 1]:g}) "
            f"is already past the finishing line")
    if len(positions) < 2:
        return
    d = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] <= 2 * safety_radius:
        i, j = min(i, j), max(i, j)
        raise ScenarioError(
            f"agents {names[i]} and {names[j]}: safety discs overlap, distance "
            f"{d[i, j]:.6g} m, needs > 2 r_s = {2 * safety_radius:g} m (Assumption 1)")


def _check_keys(where: str, data, required: set, optional: set) -> None:
    if not isinstance(data, dict):
        raise ScenarioError(f"{where}: expected a mapping, got {type(data).__name__}: "
                            f"{data!r}"[:200])
    unknown = sorted(set(data) - required - optional)
    if unknown:
        raise ScenarioError(f"{where}: unknown key {unknown[0]!r} (known: "
                            f"{', '.join(sorted(required | optional))})")
    missing = sorted(required - set(data))
    if missing:
        raise ScenarioError(f"{where}: missing key {missing[0]!r}")


def _number(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: must be a number, got {value!r}")
    if not np.isfinite(value):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return float(value)


def _positive(where: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: must be a number, got {value!r}")
    if not np.isfinite(value) or value <= 0:
        raise ScenarioError(f"{where}: must be finite and > 0, got {value!r}")
    return float(value)


def _points(where: str, value) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ScenarioError(f"{where}: not a list of [x, y] pairs: {value!r}"[:200]) from None
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] == 0:
        raise ScenarioError(f"{where}: expected a non-empty list of [x, y] pairs, "
                            f"got shape {arr.shape}")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0, 0])
        raise ScenarioError(f"{where}[{i}]: non-finite position {arr[i].tolist()}")
    return arr
