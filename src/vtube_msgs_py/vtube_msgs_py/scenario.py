"""Scenario files: a tube, the agents and optional controller and sim settings (no ROS).

Room: layer 1, plain data. The loader checks structure, types, the tube's geometry and
Assumption 1; it does not know the controller, so the ``controller`` mapping is only
checked for known keys and numbers here (the controller checks the ranges).

Schema (every key other than these is an error)::

    tube:
      frame_id: world          # optional
      left:  [[x, y], ...]     # p_fl,0 .. p_fl,N  [m]
      right: [[x, y], ...]     # p_fr,0 .. p_fr,N  [m]
    agents:
      safety_radius: 0.5       # r_s [m]
      avoidance_radius: 0.8    # r_a [m], > r_s
      positions: [[x, y], ...] # initial positions [m]; names agent_0 .. agent_{M-1}
      max_speed: 3.0           # [m/s], a number or a list of M numbers
      names: [a, b, ...]       # optional, M distinct ROS names
    controller: {k1, k2, k3, eps_m, eps_s, eps_t, eps_0, law, panel_extension}  # optional
    sim: {dt: 0.001, duration: 60.0}                                            # optional
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from vtube_msgs_py.tube import Tube, TubeError

CONTROLLER_KEYS = {"k1": float, "k2": float, "k3": float, "eps_m": float, "eps_s": float,
                   "eps_t": float, "eps_0": float, "law": str, "panel_extension": float}
SIM_DEFAULTS = {"dt": 0.001, "duration": 60.0}
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the key and its value."""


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
        controller: Controller settings from the file (may be empty).
        dt: Simulation step [s].
        duration: Simulated duration [s].
        source: Where it was loaded from.
    """

    tube: Tube
    names: tuple[str, ...]
    positions: np.ndarray
    max_speeds: np.ndarray
    safety_radius: float
    avoidance_radius: float
    controller: dict = field(default_factory=dict)
    dt: float = SIM_DEFAULTS["dt"]
    duration: float = SIM_DEFAULTS["duration"]
    source: str = "<memory>"

    @property
    def n_agents(self) -> int:
        return len(self.names)


def load_scenario(path) -> Scenario:
    """Load and validate a scenario YAML file.

    Raises:
        ScenarioError: unreadable file, bad YAML, unknown or missing keys, bad values,
            invalid tube, or initial positions that violate Assumption 1.
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark else ""
        raise ScenarioError(f"{path}: not valid YAML{where}") from None
    return scenario_from_dict(data, source=str(path))


def load_tube(path) -> Tube:
    """Load a tube from a scenario file or a file holding only the ``tube`` mapping
    (with or without the ``tube:`` key)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror}") from None
    except yaml.YAMLError:
        raise ScenarioError(f"{path}: not valid YAML") from None
    if isinstance(data, dict) and "tube" in data:
        data = data["tube"]
    return _with_source(str(path), tube_from_dict, data)


def _with_source(source, fn, *args):
    try:
        return fn(*args)
    except TubeError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def tube_from_dict(data) -> Tube:
    """Build a tube from ``{frame_id?, left, right}``."""
    _check_keys("tube", data, required={"left", "right"}, optional={"frame_id"})
    return Tube(data["left"], data["right"], data.get("frame_id", "world"))


def scenario_from_dict(data, source: str = "<memory>") -> Scenario:
    """Build a scenario from the parsed YAML mapping (see the module docstring)."""
    return _with_source(source, _scenario_from_dict, data, source)


def _scenario_from_dict(data, source: str) -> Scenario:
    _check_keys("scenario", data, required={"tube", "agents"}, optional={"controller", "sim"})
    tube = tube_from_dict(data["tube"])
    agents = data["agents"]
    _check_keys("agents", agents,
                required={"safety_radius", "avoidance_radius", "positions", "max_speed"},
                optional={"names"})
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
    controller = data.get("controller") or {}
    _check_keys("controller", controller, required=set(), optional=set(CONTROLLER_KEYS))
    for key, value in controller.items():
        kind = CONTROLLER_KEYS[key]
        if kind is float and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ScenarioError(f"controller.{key}: must be a number, got {value!r}")
        if kind is str and not isinstance(value, str):
            raise ScenarioError(f"controller.{key}: must be a string, got {value!r}")
    sim = dict(SIM_DEFAULTS)
    sim_in = data.get("sim") or {}
    _check_keys("sim", sim_in, required=set(), optional=set(SIM_DEFAULTS))
    for key, value in sim_in.items():
        sim[key] = _positive(f"sim.{key}", value)
    check_initial_positions(tube, positions, r_s, names)
    positions.setflags(write=False)
    max_speeds.setflags(write=False)
    return Scenario(tube=tube, names=names, positions=positions, max_speeds=max_speeds,
                    safety_radius=r_s, avoidance_radius=r_a, controller=dict(controller),
                    dt=sim["dt"], duration=sim["duration"], source=source)


def check_initial_positions(tube: Tube, positions: np.ndarray, safety_radius: float,
                            names) -> None:
    """Assumption 1: every safety disc inside the tube and the discs pairwise disjoint.

    Raises:
        ScenarioError: naming the agents and the distances.
    """
    clearance = tube.boundary_distance(positions)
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
