"""Settings declared once: dataclass fields whose metadata (unit, range, choices,
description) generates the scenario keys, the node parameters and the README tables.

Room: layer 1, plain data (no ROS). A settings class is a frozen dataclass whose fields are
made with :func:`setting`; :class:`Settings` checks every field on construction and raises
``ValueError`` naming ``<section>.<field>`` and the value. ``node_support.declare_settings``
turns the same fields into ROS parameters with descriptors; :func:`table` renders them for
the README.

Two schemas that cross package boundaries live here: :class:`AgentSettings` (what one agent
node is told besides its controller law: its loop, timeouts and output) and
:class:`LoopSettings` (the scenario's ``sim`` section: the loop that both simulators
reproduce). Control laws declare their own settings next to their code.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

#: Metadata key of the fields made by :func:`setting`.
_META = "vtube"


def setting(default, description: str, unit: str = "", low: float | None = None,
            high: float | None = None, choices: tuple | None = None,
            low_open: bool = False, optional: bool = False):
    """A settings field.

    Args:
        default: Default value; its type is the field's type (int, float, bool, str).
        description: What it is, for ``--help``, parameter descriptors and the README.
        unit: SI unit, e.g. ``"m"``, ``"s"``, ``"Hz"`` (empty for dimensionless).
        low: Smallest allowed value (inclusive unless ``low_open``).
        high: Largest allowed value (inclusive; ``inf`` allowed).
        choices: Allowed strings.
        low_open: ``low`` itself is not allowed.
        optional: ``None`` is allowed and means "not set" (the default must then be None
            and ``kind`` is taken from ``low``/``high``: a float).
    """
    meta = {"description": description, "unit": unit, "low": low, "high": high,
            "choices": choices, "low_open": low_open, "optional": optional}
    return dataclasses.field(default=default, metadata={_META: meta})


def _meta(f: dataclasses.Field) -> dict:
    return f.metadata.get(_META, {})


def _kind(f: dataclasses.Field) -> type:
    if _meta(f).get("optional"):
        return float
    return type(f.default)


def fields(cls) -> list[dataclasses.Field]:
    """The declared fields of a settings class, in order."""
    return [f for f in dataclasses.fields(cls) if _META in f.metadata]


class Settings:
    """Base of settings dataclasses: validates and normalises every declared field.

    Subclasses are ``@dataclass(frozen=True)`` and set ``SECTION`` (the prefix of error
    messages, e.g. ``"sim"``). Checks that involve several fields go in ``check()``.
    """

    SECTION = "settings"

    def __post_init__(self):
        for f in fields(type(self)):
            object.__setattr__(self, f.name, _checked(self.SECTION, f, getattr(self, f.name)))
        self.check()

    def check(self) -> None:
        """Cross-field checks; raise ``ValueError`` naming the fields and values."""

    @classmethod
    def field_names(cls) -> set[str]:
        """The names of its fields."""
        return {f.name for f in fields(cls)}

    @classmethod
    def from_mapping(cls, data, section: str | None = None):
        """Build from a mapping (a scenario section); unknown keys are errors."""
        section = section or cls.SECTION
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise ValueError(f"{section}: expected a mapping, got {data!r}"[:200])
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"{section}: unknown key {unknown[0]!r} (known: "
                             f"{', '.join(sorted(known))})")
        return cls(**data)

    def as_dict(self) -> dict:
        """``{field: value}`` of the declared fields."""
        return {f.name: getattr(self, f.name) for f in fields(type(self))}

    def changed(self) -> dict:
        """The declared fields whose value differs from the default."""
        return {f.name: getattr(self, f.name) for f in fields(type(self))
                if getattr(self, f.name) != f.default}


def _checked(section: str, f: dataclasses.Field, value):
    meta, kind, where = _meta(f), _kind(f), f"{section}.{f.name}"
    if value is None and meta.get("optional"):
        return None
    if kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where}: must be true or false, got {value!r}")
        return bool(value)
    if kind is tuple and isinstance(f.default, tuple) and f.default and \
            all(isinstance(x, float) for x in f.default):
        if not isinstance(value, (list, tuple)) or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                for x in value):
            raise ValueError(f"{where}: must be a list of numbers, got {value!r}")
        return tuple(float(x) for x in value)
    if kind is tuple:
        if not isinstance(value, (list, tuple)) or not all(isinstance(x, str) for x in value):
            raise ValueError(f"{where}: must be a list of strings, got {value!r}")
        return tuple(value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: must be a string, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ValueError(f"{where}: must be one of {tuple(meta['choices'])}, got {value!r}")
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        raise ValueError(f"{where}: must be a number, got {value!r}")
    raw = value
    if kind is int:
        if float(value) != int(value):
            raise ValueError(f"{where}: must be an integer, got {value!r}")
        value = int(value)
    else:
        value = float(value)
    low, high = meta.get("low"), meta.get("high")
    finite = "" if high == math.inf else "finite and "
    if math.isnan(value) or (math.isinf(value) and not (high == math.inf and value > 0)):
        raise ValueError(f"{where}: must be finite, got {raw!r}")
    if low is not None and (value < low or (meta.get("low_open") and value == low)):
        op = ">" if meta.get("low_open") else ">="
        raise ValueError(f"{where}: must be {finite}{op} {low:g}, got {raw!r}")
    if high is not None and value > high:
        raise ValueError(f"{where}: must be <= {high:g}, got {raw!r}")
    return value


def describe(f: dataclasses.Field) -> str:
    """One-line description with unit and range, for parameter descriptors and --help."""
    meta = _meta(f)
    text = meta["description"]
    if meta["unit"]:
        text += f" [{meta['unit']}]"
    return text


def value_range(f: dataclasses.Field) -> str:
    """The allowed values as text: ``> 0``, ``[0, 1)``, ``a | b``."""
    meta = _meta(f)
    if meta["choices"]:
        return " | ".join(meta["choices"])
    low, high = meta["low"], meta["high"]
    if low is None and high is None:
        return ""
    left = "(" if meta["low_open"] else "["
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None or high == math.inf else f"{high:g}"
    return f"{left}{lo}, {hi}]" if hi != "inf" else f"{left}{lo}, inf)"


def table(cls, prefix: str = "") -> str:
    """A Markdown table of a settings class: name, default, unit, range, description."""
    def cell(text) -> str:
        return str(text).replace("|", "\\|")

    lines = ["| parameter | default | unit | range | what |", "|---|---|---|---|---|"]
    for f in fields(cls):
        meta = _meta(f)
        if f.default is None:
            default = "unset"
        elif isinstance(f.default, bool):
            default = "true" if f.default else "false"
        elif isinstance(f.default, tuple):
            default = "[" + ", ".join(map(str, f.default)) + "]"
        else:
            default = str(f.default) or '""'
        lines.append(f"| `{prefix}{f.name}` | {cell(default)} | {meta['unit']} | "
                     f"{cell(value_range(f))} | {cell(meta['description'])} |")
    return "\n".join(lines)


# --------------------------------------------------------------------------- schemas


@dataclass(frozen=True)
class AgentSettings(Settings):
    """What one agent is told besides its control law (``vtube-agent`` parameters; in a
    scenario file, the optional keys of the ``agents`` section apply to every agent)."""

    SECTION = "agents"

    latency_bound: float = setting(
        0.0, "declared pose latency, capture to arrival; the measured age replaces it where "
        "larger", "s", 0.0, 10.0)
    response_time: float = setting(
        0.0, "time constant of the vehicle's first-order velocity response (0: at once)",
        "s", 0.0, 10.0)
    command_latency: float = setting(
        0.0, "the vehicle acts on a command this long after it is published (its link: "
        "radio, Wi-Fi, a driver's queue); the agent plans for the moment it acts", "s", 0.0,
        10.0)
    pose_timeout: float = setting(0.5, "own pose older than this: hover", "s", 0.0, 60.0,
                                  low_open=True)
    neighbour_timeout: float = setting(0.5, "neighbour tracks older than this are dropped",
                                       "s", 0.0, 60.0, low_open=True)
    neighbour_speed: float | None = setting(
        None, "the fastest a neighbour may fly: a neighbour whose newest pose is older "
        "than latency_bound is uncertain by as far as it could have flown off its line "
        "since, at this speed through response_time (unset: this agent's max_speed)",
        "m/s", 0.0, 100.0, low_open=True, optional=True)
    command_timeout: float = setting(
        0.2, "the vehicle stops when its command is older than this (its failsafe; the sim's "
        "cmd_timeout); the agent's model of itself does the same", "s", 0.0, 60.0,
        low_open=True)
    jump_threshold: float = setting(
        0.3, "a pose farther than this from its prediction is suspect, not a teleport", "m",
        0.0, 100.0, low_open=True)
    jump_confirm: float = setting(
        0.3, "a suspect own pose that stays put this long is accepted", "s", 0.0, 60.0,
        low_open=True)
    recover_distance: float = setting(
        0.5, "outside the tube by at most this: fly back in; farther: hover with an error",
        "m", 0.0, 100.0)
    guard: bool = setting(True, "limit each command's approach to a neighbour or a leg to what "
                          "the gap allows while the vehicle may hold it (the discrete-time "
                          "guard)")
    autostart: bool = setting(True, "fly as soon as there are a tube and a pose; false: hover "
                              "until told go on /vtube/command")
    start_delay: float = setting(0.0, "after go, wait this long before flying (a staggered "
                                 "start)", "s", 0.0, 600.0)
    heartbeat_timeout: float | None = setting(
        None, "hold when the operator's heartbeat (/vtube/heartbeat) has been silent this "
        "long (unset: no heartbeat needed)", "s", 0.0, 60.0, low_open=True, optional=True)
    cmd_mode: str = setting("world", "world: tube-frame m/s | body: rotated by the pose's "
                            "yaw, times body_scale, clipped to [-1, 1] (tello_ros)",
                            choices=("world", "body"))
    body_scale: float = setting(1.0, "body mode: scale", "1/(m/s)", 0.0, 1e6, low_open=True)
    on_arrival: str = setting(
        "auto", "after the finishing line: park (fly to a slot of the exit area and stop) | "
        "land (park, then ask the vehicle to land on /<name>/land) | fly_on (fly on along "
        "t_c,N, or hover exit_distance past the line) | auto: park where there is an exit "
        "area, else fly_on", choices=("auto", "park", "land", "fly_on"))
    exit_distance: float = setting(
        math.inf, "fly_on: after arrival, hover this far past the finishing line (inf: fly "
        "on)", "m", 0.0, math.inf)
    held_up_after: float = setting(
        2.0, "an agent that made less than r_s of progress along the tube in this long, "
        "behind a neighbour slower than r_s in this long, is held up: it says so and goes "
        "round what holds it where there is a lane (vtube_agent.detour; 0: never)", "s",
        0.0, 600.0)


@dataclass(frozen=True)
class LoopSettings(Settings):
    """The scenario's ``sim`` section: the simulated duration and step, and the loop between
    the agents and their vehicles, which ``vtube-batch`` and ``vtube-sim`` both reproduce.
    The defaults are the ideal loop of the paper (every integration step sees exact
    positions and acts at once)."""

    SECTION = "sim"

    dt: float = setting(0.001, "integration step of the batch simulator", "s", 0.0, 10.0,
                        low_open=True)
    duration: float = setting(60.0, "longest simulated or live run", "s", 0.0, 1e6,
                              low_open=True)
    control_rate: float | None = setting(
        None, "each agent computes a command this often and holds it (unset: every "
        "integration step in batch, the agent's own control_rate live)", "Hz", 0.0, 1e4,
        low_open=True, optional=True)
    mocap_rate: float | None = setting(
        None, "pose sampling rate (unset: every integration step in batch, 120 Hz live)",
        "Hz", 0.0, 1e4, low_open=True, optional=True)
    latency: float = setting(0.0, "pose latency, capture to arrival at the agents", "s",
                             0.0, 10.0)
    stamp_delay: float = setting(
        0.0, "how late after capture poses are stamped, so their stamps do not show this "
        "much of the latency (vrpn_mocap stamps on arrival at the ground host)", "s", 0.0,
        10.0)
    command_latency: float = setting(
        0.0, "the vehicles act on a command this long after it is sent (batch: after the "
        "agent's step; vtube-sim: after it arrives)", "s", 0.0, 10.0)
    noise_std: float = setting(0.0, "pose noise, standard deviation per axis", "m", 0.0,
                               10.0)
    dropout: float = setting(0.0, "probability that one pose sample of one body is lost",
                             "", 0.0, 0.99)
    response_time: float = setting(
        0.0, "each vehicle's velocity response: the time constant of a first-order lag, or "
        "1 / natural frequency of a second-order one (0: at once)", "s", 0.0, 10.0)
    vehicle: str = setting("first_order", "the simulated vehicles' model, by its name in "
                           "vtube_sim.vehicle.VEHICLES, which checks it: first_order (a "
                           "lag) or second_order (a damped velocity loop, as a quadrotor's; "
                           "needs response_time > 0)")
    damping: float = setting(0.7, "second_order: damping ratio of the velocity loop (1: "
                             "critical, below: overshoot)", "", 0.0, 10.0, low_open=True)
    start_spread: float = setting(
        0.0, "each agent starts at a random time in [0, start_spread]", "s", 0.0, 600.0)
    agents_per_process: int = setting(
        1, "batch: agents hosted by one process, stepped together at one control phase "
        "(1: each agent its own process and phase; as vtube-launch --agents-per-process)",
        "", 1, 100000)
    common_phase: bool = setting(
        False, "every agent process steps at one control phase, drawn once from the seed "
        "(false: each process its own; true lets a simulated run compute the processes' "
        "steps at once)")
    stall_every: float = setting(
        0.0, "batch: each process stalls on average this often, computing nothing for "
        "stall_length (an overloaded host; 0: never)", "s", 0.0, 1e6)
    stall_length: float = setting(0.3, "batch: how long one stall of a process lasts", "s",
                                  0.0, 60.0)
    link_burst_share: float = setting(
        0.0, "batch: this share of the commands reaches the vehicles late, by a random "
        "delay of up to link_burst, and every command after one too, in order (a starved "
        "world or a radio's burst; the agents are not told)", "", 0.0, 1.0)
    link_burst: float = setting(0.3, "batch: the longest extra delay of a late command "
                                "(uniform from 0)", "s", 0.0, 60.0)
    cmd_timeout: float | None = setting(
        None, "batch: a vehicle whose command is older than this stops (its failsafe, as "
        "vtube-sim's cmd_timeout; unset: it holds its command, and stops at once when a "
        "fault takes its link)", "s", 0.0, 60.0,
        low_open=True, optional=True)
    seed: int = setting(0, "random seed of noise, dropout, start times and control phases",
                        "", 0, 2**31 - 1)

    def check(self) -> None:
        for key in ("stall_every", "link_burst_share"):
            if getattr(self, key) and self.control_rate is None:
                raise ValueError(f"sim.{key}: needs a control_rate (the real loop), got "
                                 f"{getattr(self, key):g} without one")
        if self.stamp_delay > self.latency:
            raise ValueError(f"sim.stamp_delay: {self.stamp_delay:g} s must not exceed the "
                             f"latency {self.latency:g} s")

    @property
    def ideal(self) -> bool:
        """Whether this is the paper's ideal loop (exact poses at every step, no lag)."""
        return (self.control_rate is None and self.mocap_rate is None and self.latency == 0
                and self.noise_std == 0 and self.dropout == 0 and self.response_time == 0
                and self.start_spread == 0 and self.command_latency == 0)
