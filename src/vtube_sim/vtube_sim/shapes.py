"""Generated scenarios: tubes of named shapes with a packed swarm and an exit area, as a
user would write them (pure geometry, no ROS).

Room: scenario generation for benchmarks and tests (``test/bench/bench_liveness.py``,
``test/test_liveness.py``). Each function returns a scenario as a plain dict, the form of a
scenario file (``vtube_msgs_py.scenario.scenario_from_dict`` reads it), with only the keys
a user would write: the tube, the agents' radii, positions and speeds, the exit area and
the duration. The loop is the caller's (``sim`` keys).

Shapes (``SHAPES``): ``u_turn`` (a leg, a half ring of four quadrangles, a leg back: the
finishing line at the start's x), ``s_bend`` (two half rings the other way round each),
``funnel`` (a wide mouth narrowing to a neck), ``zigzag`` (legs turning by +-``angle``),
``single_file`` (a tube too narrow for two abreast) and ``crowd`` (a wide straight tube,
densely packed); and ``crawler`` (one slow agent ahead of faster ones, not in ``SHAPES``).
Swarms start on a grid in the first quadrangle, ``SPACING`` apart.
"""

from __future__ import annotations

import math

import numpy as np

#: Start spacing of the grid, over ``2 r_s``.
SPACING = 1.15


def _grid(m: int, origin_x: float, half_width: float, r_s: float, r_a: float,
          spacing: float) -> list[list[float]]:
    """``m`` positions on a grid from ``origin_x`` along +x, centred on y = 0, rows across
    the tube keeping ``r_a`` clear of the legs at ``+-half_width``."""
    step = spacing * 2.0 * r_s
    across = max(1, int(2.0 * (half_width - r_a) / step + 1e-9) + 1)
    cols = int(math.ceil(m / across))
    out = []
    for c in range(cols):
        row = min(across, m - c * across)
        for k in range(row):
            out.append([origin_x + c * step, (k - (row - 1) / 2.0) * step])
    return out


def _ring(centre, inner: float, width: float, start: float, stop: float,
          n: int, left_inner: bool) -> tuple[list, list]:
    """Sections of a ring from angle ``start`` to ``stop`` [rad] in ``n`` quadrangles (n
    sections after the first): left and right vertices."""
    left: list[list[float]] = []
    right: list[list[float]] = []
    for k in range(1, n + 1):
        a = start + (stop - start) * k / n
        inner_p = [centre[0] + inner * math.cos(a), centre[1] + inner * math.sin(a)]
        outer_p = [centre[0] + (inner + width) * math.cos(a),
                   centre[1] + (inner + width) * math.sin(a)]
        (left if left_inner else right).append(inner_p)
        (right if left_inner else left).append(outer_p)
    return left, right


def _exit_depth(width: float, m: int, r_a: float) -> float:
    """How deep an exit area ``width`` [m] across must be for ``m`` slots ``2 r_a`` apart,
    ``r_a`` inside its edges (``exit_area.grid_slots``), and a metre more [m]."""
    per_row = max(1, int((width - 2.0 * r_a) / (2.0 * r_a) + 1e-9) + 1)
    return 2.0 * r_a * math.ceil(m / per_row) + 1.0


def _swarm(left, right, m, r_s, r_a, max_speed, spread, seed, duration, half) -> dict:
    """:func:`_scenario` with ``m`` agents on a grid from the start across ``+-half`` [m]."""
    return _scenario(left, right, _grid(m, 1.0 + r_a, half, r_s, r_a, SPACING), r_s, r_a,
                     _speeds(m, max_speed, spread, seed), duration)


def _scenario(left, right, positions, r_s, r_a, speeds, duration) -> dict:
    """The scenario of a tube ``left``, ``right`` with an exit area ahead of its finishing
    line, as wide as it and deep enough for every agent (:func:`_exit_depth`)."""
    fl, fr = np.asarray(left[-1], float), np.asarray(right[-1], float)
    across = fr - fl
    width = float(np.hypot(*across))
    t = np.array([-across[1], across[0]]) / width  # forward: a quarter turn left of across
    ahead = _exit_depth(width, len(positions), r_a) * t
    exit_polygon = [p.round(6).tolist() for p in (fl, fr, fr + ahead, fl + ahead)]
    return {"tube": {"frame_id": "world", "left": left, "right": right},
            "agents": {"safety_radius": r_s, "avoidance_radius": r_a,
                       "positions": positions, "max_speed": speeds},
            "exit": {"polygon": exit_polygon}, "sim": {"duration": duration}}


def _speeds(m: int, max_speed: float, spread: float, seed: int) -> list[float] | float:
    if spread <= 0.0:
        return float(max_speed)
    rng = np.random.default_rng(seed)
    return [round(float(v), 3) for v in max_speed * (1.0 - spread * rng.random(m))]


def u_turn(m: int = 12, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
           width: float = 6.0, inner: float = 1.0, leg: float = 12.0, spread: float = 0.0,
           seed: int = 0, duration: float = 150.0) -> dict:
    """A leg ``leg`` [m] long and ``width`` wide along +x, a half ring of four
    quadrangles turning left round ``inner`` [m], and a leg back to the start's x, with an
    exit area beyond it."""
    h = width / 2.0
    cy = h + inner
    left, right = [[0.0, h], [leg, h]], [[0.0, -h], [leg, -h]]
    ring_l, ring_r = _ring((leg, cy), inner, width, -math.pi / 2, math.pi / 2, 4, True)
    left += ring_l
    right += ring_r
    left.append([0.0, cy + inner])
    right.append([0.0, cy + inner + width])
    return _swarm(left, right, m, r_s, r_a, max_speed, spread, seed, duration, h)


def s_bend(m: int = 12, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
           width: float = 6.0, inner: float = 2.0, spread: float = 0.0, seed: int = 0,
           duration: float = 150.0) -> dict:
    """A leg, a quarter ring to the left, a quarter ring to the right, a leg out."""
    h = width / 2.0
    leg = 10.0
    left, right = [[0.0, h], [leg, h]], [[0.0, -h], [leg, -h]]
    c1 = (leg, h + inner)
    ring_l, ring_r = _ring(c1, inner, width, -math.pi / 2, 0.0, 3, True)
    left += ring_l
    right += ring_r
    # Turning right again: centre to the right of the exit of the first ring.
    x1 = c1[0] + inner + h  # the centreline's x at the end of the first ring
    c2 = (x1 + inner + h, c1[1])
    ring_l2, ring_r2 = _ring(c2, inner, width, math.pi, math.pi / 2, 3, False)
    left += ring_l2
    right += ring_r2
    end_y = c2[1] + inner + h
    left.append([c2[0] + leg, end_y + h])
    right.append([c2[0] + leg, end_y - h])
    return _swarm(left, right, m, r_s, r_a, max_speed, spread, seed, duration, h)


def _straight(sections, m, r_s, r_a, max_speed, spread, seed, duration, start_half) -> dict:
    """A tube through ``sections`` ``(x, centre y, half-width)``, the swarm in its first
    quadrangle."""
    left = [[x, y + w] for x, y, w in sections]
    right = [[x, y - w] for x, y, w in sections]
    return _swarm(left, right, m, r_s, r_a, max_speed, spread, seed, duration, start_half)


def funnel(m: int = 16, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
           mouth: float = 8.0, neck: float = 2.4, spread: float = 0.0, seed: int = 0,
           duration: float = 150.0) -> dict:
    """A ``mouth`` [m] wide start narrowing to a ``neck`` wide passage and widening
    again."""
    length = max(10.0, 2.5 * math.ceil(m / 6))
    sections = [(0.0, 0.0, mouth / 2), (length, 0.0, mouth / 2), (length + 6.0, 0.0, neck / 2),
                (length + 10.0, 0.0, neck / 2), (length + 16.0, 0.0, mouth / 2),
                (length + 24.0, 0.0, mouth / 2)]
    return _straight(sections, m, r_s, r_a, max_speed, spread, seed, duration, mouth / 2)


def zigzag(m: int = 9, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
           width: float = 6.0, angle: float = 30.0, spread: float = 0.0, seed: int = 0,
           duration: float = 150.0) -> dict:
    """Legs 10 m long turning by +-``angle`` [deg] in turn, ``width`` wide (each section
    across the bisector of its two legs)."""
    h = width / 2.0
    a = math.radians(angle)
    headings = [0.0, a, -a, a, 0.0]
    points = [np.zeros(2)]
    for hd in headings:
        points.append(points[-1] + 10.0 * np.array([math.cos(hd), math.sin(hd)]))
    left, right = [], []
    for k, p in enumerate(points):
        before = headings[max(k - 1, 0)]
        after = headings[min(k, len(headings) - 1)]
        hd = 0.5 * (before + after)
        w = h / math.cos(0.5 * (after - before))
        n = np.array([-math.sin(hd), math.cos(hd)])
        left.append((p + w * n).round(6).tolist())
        right.append((p - w * n).round(6).tolist())
    return _swarm(left, right, m, r_s, r_a, max_speed, spread, seed, duration, h)


def single_file(m: int = 6, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
                spread: float = 0.0, seed: int = 0, duration: float = 150.0) -> dict:
    """A tube ``3.6 r_s`` wide (no room for two abreast, ``4 r_s``), the swarm in one
    file, and long enough for it."""
    h = 1.8 * r_s
    length = 2.0 * SPACING * 2.0 * r_s * m + 20.0
    sections = [(0.0, 0.0, h), (length, 0.0, h)]
    return _straight(sections, m, r_s, r_a, max_speed, spread, seed, duration, r_a)


def crowd(m: int = 40, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
          width: float = 8.0, spread: float = 0.0, seed: int = 0,
          duration: float = 150.0) -> dict:
    """A straight tube ``width`` wide, the swarm packed in rows across it."""
    per_row = max(1, int((width - 2.0 * r_a) // (SPACING * 2.0 * r_s)) + 1)
    length = 2.0 * SPACING * 2.0 * r_s * math.ceil(m / per_row) + 25.0
    sections = [(0.0, 0.0, width / 2), (length / 2, 0.0, width / 2 + 0.5),
                (length, 0.0, width / 2)]
    return _straight(sections, m, r_s, r_a, max_speed, spread, seed, duration, width / 2)


def crawler(m: int = 12, r_s: float = 0.35, r_a: float = 0.6, max_speed: float = 1.2,
            crawl: float = 0.2, width: float = 7.0, across: int = 3,
            duration: float = 200.0) -> dict:
    """A straight tube ``width`` [m] wide and 30 m long: ``agent_0`` crawls at ``crawl``
    [m/s] on the centre line, ahead of the other ``m - 1`` at ``max_speed`` in rows of
    ``across`` centred on it (one file right behind it: the paper's law holds that file
    in an exact equilibrium behind it)."""
    h = width / 2.0
    sections = [(0.0, 0.0, h), (30.0, 0.0, h)]
    step = SPACING * 2.0 * r_s
    front = 1.0 + r_a + step * math.ceil((m - 1) / across)
    data = _straight(sections, m - 1, r_s, r_a, max_speed, 0.0, 0, duration, h)
    data["agents"]["positions"] = [[front, 0.0]] + [
        [front - (k // across + 1) * step, (k % across - (across - 1) / 2.0) * step]
        for k in range(m - 1)]
    data["agents"]["max_speed"] = [crawl] + [max_speed] * (m - 1)
    return data


SHAPES = {"u_turn": u_turn, "s_bend": s_bend, "funnel": funnel, "zigzag": zigzag,
          "single_file": single_file, "crowd": crowd}
#: The swarm sizes the liveness benchmark flies each shape at (4 to 60 agents).
SIZES = {"u_turn": (4, 12), "s_bend": (6, 12), "funnel": (8, 16), "zigzag": (4, 9),
         "single_file": (4, 8), "crowd": (24, 60)}

__all__ = ["SHAPES", "SIZES", "crawler", "crowd", "funnel", "s_bend", "single_file", "u_turn",
           "zigzag"]
