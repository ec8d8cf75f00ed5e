"""Control laws behind one small interface, registered by name (pure maths, no ROS).

Room: layer 1. A law turns positions into velocity commands. The batch simulator, the
benchmarks and the agent node all reach a law through :func:`make_law` by its name, so a
new law is one new module: a :class:`Law` subclass with its own ``Settings`` dataclass,
registered here (the paper's laws) or through the ``vtube.laws`` entry point group (the
baselines in ``vtube_baselines``, an optional extra with its own dependencies).

The interface::

    law = make_law("modified", tube, safety_radius, avoidance_radius, {"k2": 1.0})
    out = law.commands(positions, max_speeds, rows=1)   # a node: row 0 is itself
    out.velocity, out.quadrangle, out.arrived           # (rows, 2), (rows,), (rows,)

Positions ``(M, 2)`` [m] in the tube frame; rows ``0..rows-1`` are the agents to command and
every row is a neighbour of the others. No IDs: a row is only a position.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import ClassVar

import numpy as np

from vtube_agent.arrays import per_row
from vtube_msgs_py.settings import Settings
from vtube_msgs_py.tube import Tube

#: The base of every law's settings (``Law.Settings`` is each law's own).
LawSettings = Settings

#: Entry point group through which other packages register laws (name = law name).
ENTRY_POINT_GROUP = "vtube.laws"


@dataclass(frozen=True)
class Commands:
    """What a law returns for the agents it commands.

    Attributes:
        velocity: Commands ``(rows, 2)`` in the tube frame [m/s].
        quadrangle: Quadrangle of each commanded agent (1..N, N+1 once arrived) ``(rows,)``.
        arrived: Whether each commanded agent has arrived ``(rows,)``.
    """

    velocity: np.ndarray
    quadrangle: np.ndarray
    arrived: np.ndarray


class Law:
    """A control law: built once per tube and radii, then called every control period.

    Subclasses set ``name`` and ``Settings`` and implement :meth:`commands`; ``check_tube``
    raises :class:`~vtube_msgs_py.tube.TubeError` when the tube does not suit the radii.
    """

    name: ClassVar[str] = ""
    Settings: ClassVar[type[Settings]] = Settings
    #: The law takes ``candidates`` (each commanded row's own neighbours, see
    #: :meth:`commands`) and keeps no state between calls: a host then commands all its
    #: agents in one call, and agents with the same tube share one instance.
    neighbour_lists: ClassVar[bool] = False
    #: The law takes ``bias`` (see :meth:`commands`) and has ``pair_gain(distance)``, its
    #: avoidance gain [1/s]: a held-up agent detours (``vtube_agent.detour``).
    takes_bias: ClassVar[bool] = False

    def __init__(self, tube: Tube, safety_radius: float, avoidance_radius: float,
                 settings: LawSettings):
        if not (np.isfinite(safety_radius) and safety_radius > 0):
            raise ValueError(f"agents.safety_radius: must be finite and > 0, got "
                             f"{safety_radius!r}")
        if not (np.isfinite(avoidance_radius) and avoidance_radius > safety_radius):
            raise ValueError(f"agents.avoidance_radius: {avoidance_radius!r} m must be greater "
                             f"than safety_radius {safety_radius!r} m")
        self.tube = tube
        self.safety_radius = float(safety_radius)
        self.avoidance_radius = float(avoidance_radius)
        self.settings = settings
        self.check_tube()

    def check_tube(self) -> None:
        """Theorem 2 (iii) and the revised radii (every law flies the same tubes)."""
        self.tube.check_clearance(self.safety_radius, self.avoidance_radius)

    def guard_split(self):
        """How the real loop's guard shares a pair's gap (a ``vtube_agent.guard.Split``), or
        None: in halves, the reciprocal form."""
        return None

    def pair_gain(self, distance: float) -> float:
        """The avoidance gain ``b_ij`` at a pair's ``distance`` [m], in 1/s: laws that
        take ``bias`` (:attr:`takes_bias`) have one."""
        raise NotImplementedError(f"law {self.name}: no pair_gain (it takes no bias)")

    @property
    def arrival_tolerance(self) -> float:
        """How far before the finishing line an agent counts as arrived [m] (Assumption 2's
        ``eps_0``; 0 for laws without one)."""
        return 0.0

    def commands(self, positions, max_speeds, rows: int | None = None, arrived=None,
                 velocities=None, dt: float | None = None, keep_arrived: bool = False,
                 candidates=None, bias=None) -> Commands:
        """Commands of agents ``0..rows-1`` (default: all).

        Args:
            positions: ``(M, 2)`` [m].
            max_speeds: ``(rows,)`` or a scalar [m/s].
            rows: How many leading rows to command.
            arrived: Optional ``(M,)`` bool of agents known to have arrived (kept sticky by
                a simulator, or judged from real positions by an agent); ORed with the
                arrival test on ``positions``.
            velocities: Current velocities ``(M, 2)`` [m/s], for laws that use them.
            dt: Time until the next call [s], for laws that keep state.
            keep_arrived: Arrived agents stay neighbours (they park past the finishing
                line, ``vtube_agent.parking``) instead of leaving the others' avoidance.
                Arrived rows' commands are the fly-on command either way.
            candidates: Only where :attr:`neighbour_lists`: ``(pair_i, pair_j)`` int
                arrays sorted by i then j, the rows each commanded row may count as
                neighbours (it still counts only those in range); default: every row is a
                neighbour of every other.
            bias: Only where :attr:`neighbour_lists`: ``(rows, 2)`` [m/s] added to each
                commanded row's sum before the saturation (a held-up agent's detour,
                ``vtube_agent.detour``); None: the law alone.
        """
        raise NotImplementedError


@functools.cache
def _registry() -> dict:
    """The laws by name: the paper's and vtube's, then the ``vtube.laws`` entry points.
    Built once per process: scanning the installed distributions for entry points takes
    about 20 ms, and every agent of a container, a batch run and a campaign cell asks."""
    from vtube_agent.laws.paper import ModifiedLaw, PanelLaw
    from vtube_agent.laws.vtube import VtubeLaw

    laws: dict[str, object] = {law.name: law for law in (ModifiedLaw, PanelLaw, VtubeLaw)}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        laws.setdefault(ep.name, ep)
    return laws


def available_laws() -> tuple[str, ...]:
    """Names of every registered law."""
    return tuple(_registry())


def law_class(name: str) -> type[Law]:
    """The law registered as ``name``.

    Raises:
        ValueError: no such law, naming the known ones.
    """
    laws = _registry()
    if name not in laws:
        raise ValueError(f"controller.law: must be one of {tuple(laws)}, got {name!r}")
    law = laws[name]
    if not isinstance(law, type):  # an entry point, loaded on first use
        try:
            law = law.load()
        except ImportError as exc:
            raise ValueError(f"controller.law: {name!r} needs a package that is not "
                             f"installed ({exc.name})") from None
    return law


def make_law(name: str, tube: Tube, safety_radius: float, avoidance_radius: float,
             settings: dict | None = None) -> Law:
    """Build the law ``name`` with its settings mapping (a scenario's ``controller``
    section without ``law``).

    Raises:
        ValueError: unknown law, unknown or bad setting (one line naming it).
        vtube_msgs_py.tube.TubeError: the tube does not suit the radii.
    """
    cls = law_class(name)
    return cls(tube, safety_radius, avoidance_radius,
               cls.Settings.from_mapping(settings or {}, "controller"))


def law_for(scenario, name: str | None = None) -> Law:
    """The law a scenario names (or ``name`` instead), built for its tube and radii. The
    scenario's ``controller`` settings belong to its own law: another law gets those of
    them it shares (``modified``, ``panel`` and ``vtube`` share the paper's gains; only
    ``vtube`` has ``k_pass``) where one law's settings extend the other's, else its
    defaults."""
    name = name or scenario.law
    mine, theirs = law_class(name).Settings, law_class(scenario.law).Settings
    shared = {}
    if issubclass(mine, theirs) or issubclass(theirs, mine):
        known = mine.field_names()
        shared = {k: v for k, v in scenario.controller.items() if k in known}
    return make_law(name, scenario.tube, scenario.safety_radius, scenario.avoidance_radius,
                    shared)


def velocity_command(law: Law, position, max_speed: float, neighbour_positions) -> np.ndarray:
    """Distributed form: one agent's command from its own and the others' positions
    ``(K, 2)`` [m] (any order and range; no IDs) [m/s]."""
    if not float(max_speed) > 0:
        raise ValueError(f"max_speed: must be > 0, got {max_speed!r}")
    pos = np.vstack([as_points("position", position),
                     as_points("neighbour_positions", neighbour_positions)])
    return law.commands(pos, [float(max_speed)], rows=1).velocity[0]


def as_points(name: str, value) -> np.ndarray:
    """``(K, 2)`` contiguous float array; ``ValueError`` naming ``name`` if not finite."""
    arr = np.ascontiguousarray(value, dtype=float).reshape(-1, 2)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: non-finite value in {arr.tolist()}")
    return arr


def as_speeds(value, rows: int) -> np.ndarray:
    """``(rows,)`` positive max speeds [m/s] from a scalar or an array."""
    vm = per_row(value, rows)
    if not (vm > 0).all():
        raise ValueError(f"max_speeds: must all be > 0, got {vm.tolist()}")
    return vm
