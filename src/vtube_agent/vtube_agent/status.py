"""What one control step decided and why: :class:`Step`, its :class:`Reason` and notes.

Room: layer 1, no ROS. A step carries a reason code and the numbers that go with it (its
``facts``), plus notes of the same kind (a suspect pose, a slowdown, a rejected input);
its text (:attr:`Step.message`) is rendered only where someone reads it: the agent's
diagnostics, ``vtube-ctl``, the launcher's lines. Tests assert reasons and facts; the
templates below are the only place the wording lives.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


class Reason(enum.Enum):
    """Why a step is what it is (its main reason), or a note beside it. The value is the
    text's template, filled from the step's facts."""

    # Hovering or waiting before the law runs, in the order the agent checks.
    NO_TUBE = "hovering: no tube received yet"
    NO_OWN_POSE = "hovering: no own pose received yet"
    LANDED = "landed in its parking slot"
    NO_EXIT_AREA = "waiting: {why}"
    WAITING_FOR_GO = "waiting for go"
    TOLD_TO_HOLD = "holding: told to hold, until go"
    HEARTBEAT_NEVER = ("holding: operator heartbeat never heard (heartbeat_timeout "
                       "{timeout:g} s)")
    HEARTBEAT_SILENT = ("holding: operator heartbeat silent for {silent:.2f} s "
                        "(heartbeat_timeout {timeout:g} s)")
    START_DELAY = "waiting: start_delay, flying in {wait:.2f} s"
    POSE_OLD = "hovering: own pose is {age:.3f} s old (pose_timeout {timeout:g} s)"
    # Past the finishing line where agents fly on.
    PAST_FINISH = "arrived: hovering {past:.2f} m past the finishing line"
    LEAVING = "arrived: leaving the tube along t_c,N"
    # Flying the law.
    FLYING = "flying in quadrangle {quadrangle}"
    BEHIND_START = "behind the start line: flying into the tube"
    OUTSIDE = ("outside the tube at ({x:.3f}, {y:.3f}), {beyond:.3f} m beyond its "
               "boundary: flying back in")
    TOO_FAR_OUTSIDE = ("hovering: outside the tube at ({x:.3f}, {y:.3f}), {beyond:.3f} m "
                       "beyond its boundary (recover_distance {limit:g} m)")
    PARKING = "parking: slot {slot} at ({x:.2f}, {y:.2f}), {off:.2f} m away"
    PARKED = "parked in slot {slot} at ({x:.2f}, {y:.2f})"
    LANDING = "landing in slot {slot} at ({x:.2f}, {y:.2f})"
    NO_FREE_SLOT = "hovering: no free slot in the exit area ({slots} slots, all taken)"
    # Notes.
    SUSPECT_NEWER = ("newer poses are suspect (more than {threshold:g} m from the "
                     "prediction since {since:.2f} s)")
    SUSPECT = ("own pose suspect for {since:.2f} s ({residual:.2f} m from its prediction, "
               "more than {threshold:g} m): flying on the model")
    SLOWED = ("slowed to {limit:.2f} m/s: control period p90 {p90_ms:.0f} ms, nominal "
              "{nominal_ms:.0f} ms (the host falls behind)")
    HELD_UP = ("held up for {held_for:.1f} s behind a stopped neighbour ({blockers} "
               "neighbours near): {way}")
    IGNORED_INPUT = "ignored input: {what}"
    CLOCK_AHEAD = ("pose stamps are {age:.3f} s in the future: clocks not synchronised? "
                   "timing poses by arrival with latency_bound {bound:g} s")
    CLOCK_BEHIND = ("pose stamps are {age:.3f} s old on arrival: clocks not synchronised? "
                    "timing poses by arrival with latency_bound {bound:g} s")
    OWN_JUMP = ("own pose jumped by {residual:.2f} m (more than {threshold:g} m) and "
                "stayed: believed after {confirm:g} s")
    TRACK_JUMP = "{key} jumped by more than {gate:g} m: its track starts over"
    TUBE_REFUSED = "refused a tube too narrow for r_s = {r_s:g} m, r_a = {r_a:g} m: {error}"


#: A held-up agent's way (``vtube_agent.detour``), as the HELD_UP note says it.
WAYS = {"none": "no passage", "planning": "planning its way round", "ahead": "pushing on",
        "back": "backing out", "left": "going round on the left",
        "right": "going round on the right"}

#: A reason or note with its facts.
Note = tuple[Reason, dict]


def render(reason: Reason, facts: dict) -> str:
    """The text of a reason or note."""
    if reason is Reason.HELD_UP:
        facts = {**facts, "way": WAYS[facts["side"]]}
    return reason.value.format(**facts)


@dataclass
class Step:
    """Result of one control step.

    Attributes:
        velocity: Command in the tube frame ``(2,)`` [m/s].
        output: What to publish: ``velocity`` (world) or the body-frame, scaled command.
        level: ``OK``, ``WARN`` or ``ERROR``.
        reason: Why (:class:`Reason`), with ``facts`` the numbers its text needs.
        notes: Further notes ``(Reason, facts)`` in order (each raises the level to WARN).
        state: One word: ``flying``, ``held_up`` (flying, but held up: see
            ``vtube_agent.detour``), ``hovering``, ``arrived`` (flying on), ``parking``,
            ``parked``, ``landed``, ``waiting``, ``holding``, ``error``.
        pose_age: Age of the newest believed own pose [s], None without one.
        neighbours: Neighbours used.
        quadrangle: Quadrangle the agent is in (1..N, N+1 after arrival), 0 if unknown.
        guarded: How much the guard took off the law's command [m/s].
        land: Ask the vehicle to land now (once, when a ``land`` agent has parked).
        slot: The parking slot ``(2,)`` [m] while parking or parked, else None.
        estimate: The agent's own position estimate the law planned with ``(2,)`` [m],
            None when it did not fly the law.
        uncertainty: Of that estimate [m].
        horizon: The guard's horizon for this command [s] (0: not guarded).
        gap: The smallest gap to a neighbour the guard saw, ``|p_i - p_j| - 2 r_s - e_i -
            e_j`` [m] (inf: none; NaN: not asked for, ``AgentCore.reports_gap``).
    """

    velocity: np.ndarray
    output: np.ndarray
    level: int
    reason: Reason
    facts: dict = field(default_factory=dict)
    notes: list[Note] = field(default_factory=list)
    state: str = "hovering"
    pose_age: float | None = None
    neighbours: int = 0
    quadrangle: int = 0
    guarded: float = 0.0
    land: bool = False
    slot: np.ndarray | None = None
    estimate: np.ndarray | None = None
    uncertainty: float = 0.0
    horizon: float = 0.0
    gap: float = math.inf

    @property
    def message(self) -> str:
        """The step's text: its reason, then its notes, joined by ``"; "``."""
        return "; ".join(render(reason, facts)
                         for reason, facts in ((self.reason, self.facts), *self.notes))

    def noted(self, reason: Reason) -> bool:
        """Whether ``reason`` is among its notes."""
        return any(r is reason for r, _ in self.notes)


__all__ = ["ERROR", "OK", "WARN", "WAYS", "Note", "Reason", "Step", "render"]
