"""Connected quadrangle virtual tube: geometry and validation (pure numpy, no ROS).

Room: layer 1, pure maths. Nothing here imports rclpy or message packages.

Conventions (see ``docs/paper-notes.md``):

* A tube is N+1 cross-sections ``[p_fl,q, p_fr,q]``, q = 0..N; section 0 is the start line,
  section N the finishing line; left/right as seen travelling from 0 to N.
* Quadrangle ``Q_q`` (q = 1..N, stored at index q-1) has vertices
  ``p_fl,q-1, p_fr,q-1, p_fr,q, p_fl,q`` (counter-clockwise) and legs
  ``[p_fl,q-1, p_fl,q]`` (left) and ``[p_fr,q-1, p_fr,q]`` (right).
* ``t_c,q = rot90_ccw((p_fr,q - p_fl,q) / |p_fr,q - p_fl,q|)`` points forward.
* Leg normals ``n_l``, ``n_r`` point into the tube.
* ``u = rot90_cw(t_c)`` is the unit lateral vector pointing right.

Positions are arrays of shape ``(M, 2)`` in metres, in the tube's frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit

#: Sections shorter than this are degenerate [m].
MIN_SECTION_WIDTH = 1e-6


class TubeError(ValueError):
    """A tube description that violates the model; the message names the offending item."""


def rot90_ccw(v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``(..., 2)`` by +90 degrees."""
    v = np.asarray(v, dtype=float)
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def rot90_cw(v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``(..., 2)`` by -90 degrees."""
    v = np.asarray(v, dtype=float)
    return np.stack([v[..., 1], -v[..., 0]], axis=-1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _fmt(p) -> str:
    return "(" + ", ".join(f"{float(x):.6g}" for x in np.ravel(p)) + ")"


@dataclass(frozen=True)
class Trapezoid:
    """A single trapezoid virtual tube ``T(p_fr, p_fl, p_sl, p_sr)`` (paper section III).

    Attributes:
        fl: Left finishing vertex ``p_fl`` [m].
        fr: Right finishing vertex ``p_fr`` [m].
        sl: Left start vertex ``p_sl`` [m].
        sr: Right start vertex ``p_sr`` [m].
        t_c: Forward unit normal of the two parallel bases.
    """

    fl: np.ndarray
    fr: np.ndarray
    sl: np.ndarray
    sr: np.ndarray
    t_c: np.ndarray

    def revised_safety_radius(self, safety_radius: float) -> float:
        """``r'_s`` of Proposition 1, eq. (rs'): ``r_s / min(cos theta_l, cos theta_r)`` [m]."""
        cos_l = float(-self.t_c @ _unit(self.sl - self.fl))
        cos_r = float(-self.t_c @ _unit(self.sr - self.fr))
        return safety_radius / min(cos_l, cos_r)

    def half_width_range(self) -> tuple[float, float]:
        """Half-widths ``r_t`` at the start and finishing bases [m]."""
        return (
            0.5 * float(np.linalg.norm(self.sr - self.sl)),
            0.5 * float(np.linalg.norm(self.fr - self.fl)),
        )

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether each point ``(M, 2)`` lies in the closed trapezoid."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        s = pts @ self.t_c
        ok = (s <= self.t_c @ self.fl + tol) & (s >= self.t_c @ self.sl - tol)
        n_l = rot90_cw(_unit(self.fl - self.sl))
        n_r = rot90_ccw(_unit(self.fr - self.sr))
        ok &= (pts - self.fl) @ n_l >= -tol
        ok &= (pts - self.fr) @ n_r >= -tol
        return ok


@dataclass(frozen=True)
class Clearance:
    """One quadrangle against the agents' safety radius (all [m]).

    Attributes:
        quadrangle: q (1..N).
        revised_radius: ``r'_s,q`` (Proposition 1, on ``T_Qq,c``).
        needed: ``max(r'_s,q-1, r'_s,q, r'_s,q+1)``, what Theorem 2 (iii) asks of r_t.
        half_width: ``r_t`` of ``T_Qq,c``, the narrower of its bases.
        bottom_margin: The margin used on ``T_Qq,b`` (None where it is empty).
        bottom_half_width: ``T_Qq,b``'s narrower half-width (None where it is empty).
    """

    quadrangle: int
    revised_radius: float
    needed: float
    half_width: float
    bottom_margin: float | None
    bottom_half_width: float | None

    @property
    def margin(self) -> float:
        """``r_t - needed``: how much room Theorem 2 (iii) has left [m]."""
        return self.half_width - self.needed


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _line_at(point: np.ndarray, direction: np.ndarray, t: np.ndarray, offset: float):
    """Point on the line ``point + lambda * direction`` where ``t . x = offset``."""
    lam = (offset - t @ point) / (t @ direction)
    return point + lam * direction


class Tube:
    """A validated connected quadrangle virtual tube.

    Args:
        left: Left vertices ``p_fl,0 .. p_fl,N``, shape ``(N+1, 2)`` [m].
        right: Right vertices ``p_fr,0 .. p_fr,N``, shape ``(N+1, 2)`` [m].
        frame_id: Frame the vertices are expressed in.

    Raises:
        TubeError: The geometry is not a valid connected quadrangle tube; the message names
            the section or quadrangle and the values.
    """

    def __init__(self, left, right, frame_id: str = "world"):
        left = _as_vertices(left, "left")
        right = _as_vertices(right, "right")
        if left.shape != right.shape:
            raise TubeError(
                f"tube: left has {left.shape[0]} vertices but right has {right.shape[0]}"
            )
        if not isinstance(frame_id, str) or not frame_id:
            raise TubeError(f"tube.frame_id: must be a non-empty string, got {frame_id!r}")
        left.setflags(write=False)
        right.setflags(write=False)
        self.left = left
        self.right = right
        self.frame_id = frame_id
        self._validate()

    @classmethod
    def from_outline(cls, points, frame_id: str = "world") -> Tube:
        """The tube from its closed outline, left vertices 0..N then right N..0 (the
        ``/vtube/tube`` wire order), ``(2N+2, 2)`` [m].

        Raises:
            TubeError: the point count is odd or below four, or the geometry is invalid.
        """
        points = np.asarray(points, dtype=float).reshape(-1, 2)
        n = points.shape[0]
        if n < 4 or n % 2:
            raise TubeError(
                f"tube polygon: needs an even number of points >= 4 (left 0..N, right N..0), "
                f"got {n}")
        half = n // 2
        return cls(points[:half], points[half:][::-1], frame_id or "world")

    @classmethod
    def from_sections(cls, centres, headings, half_widths, frame_id: str = "world") -> Tube:
        """The tube from cross-sections given by centre ``(N+1, 2)`` [m], heading
        ``(N+1,)`` [rad] and half-width ``(N+1,)`` [m], as in the authors' code:
        ``left = c + w (cos(h + pi/2), sin(h + pi/2))``,
        ``right = c + w (cos(h - pi/2), sin(h - pi/2))``."""
        c = np.asarray(centres, dtype=float).reshape(-1, 2)
        h = np.asarray(headings, dtype=float).reshape(-1)
        w = np.asarray(half_widths, dtype=float).reshape(-1)
        lateral = np.column_stack([-np.sin(h), np.cos(h)])  # (cos(h + pi/2), sin(h + pi/2))
        return cls(c + w[:, None] * lateral, c - w[:, None] * lateral, frame_id)

    # ----------------------------------------------------------------------------- basics
    @property
    def n_quads(self) -> int:
        """Number of quadrangles N."""
        return self.left.shape[0] - 1

    def __eq__(self, other) -> bool:
        return (
            isinstance(other, Tube)
            and self.frame_id == other.frame_id
            and np.array_equal(self.left, other.left)
            and np.array_equal(self.right, other.right)
        )

    def __hash__(self) -> int:
        return hash((self.frame_id, self.left.tobytes(), self.right.tobytes()))

    def __repr__(self) -> str:
        return f"Tube(N={self.n_quads}, frame_id={self.frame_id!r})"

    @cached_property
    def forward_normals(self) -> np.ndarray:
        """``t_c,q`` for q = 0..N, shape ``(N+1, 2)``."""
        d = self.right - self.left
        return rot90_ccw(d / np.linalg.norm(d, axis=1, keepdims=True))

    @cached_property
    def section_widths(self) -> np.ndarray:
        """``|p_fr,q - p_fl,q|`` for q = 0..N [m]."""
        return np.linalg.norm(self.right - self.left, axis=1)

    @cached_property
    def left_legs(self) -> np.ndarray:
        """Unit directions of the left legs ``p_fl,q-1 -> p_fl,q``, shape ``(N, 2)``."""
        d = np.diff(self.left, axis=0)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @cached_property
    def right_legs(self) -> np.ndarray:
        """Unit directions of the right legs ``p_fr,q-1 -> p_fr,q``, shape ``(N, 2)``."""
        d = np.diff(self.right, axis=0)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    @cached_property
    def left_normals(self) -> np.ndarray:
        """Inward unit normals ``n_l,q`` of the left legs, shape ``(N, 2)``."""
        return rot90_cw(self.left_legs)

    @cached_property
    def right_normals(self) -> np.ndarray:
        """Inward unit normals ``n_r,q`` of the right legs, shape ``(N, 2)``."""
        return rot90_ccw(self.right_legs)

    @cached_property
    def leg_segments(self) -> np.ndarray:
        """Every leg as ``[start, end]``, left legs 1..N then right legs 1..N,
        shape ``(2N, 2, 2)`` [m]: the tube's boundary (the start and finishing lines are
        open)."""
        a = np.concatenate([self.left[:-1], self.right[:-1]])
        b = np.concatenate([self.left[1:], self.right[1:]])
        return np.stack([a, b], axis=1)

    def in_start_extension(self, points: np.ndarray) -> np.ndarray:
        """Whether each point ``(M, 2)`` is behind the start line but between the legs of
        ``Q_1`` extended backwards: where an agent pushed back at the start still knows
        its way in."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        h = self.halfplane_table[0]
        side = pts @ h[:, :2].T - h[:, 2]
        return (side[:, 0] >= 0) & (side[:, 1] >= 0) & (side[:, 2] < 0)

    def quadrangle(self, q: int) -> np.ndarray:
        """Vertices of ``Q_q`` (q = 1..N), counter-clockwise, shape ``(4, 2)``."""
        self._check_q(q)
        return np.array([self.left[q - 1], self.right[q - 1], self.right[q], self.left[q]])

    def outline(self) -> np.ndarray:
        """Closed outline order: left 0..N, then right N..0, shape ``(2N+2, 2)``."""
        return np.vstack([self.left, self.right[::-1]])

    # ------------------------------------------------------------------- trapezoids (IV.A)
    def _start_offsets(self, q: int) -> tuple[float, float]:
        t = self.forward_normals[q]
        return float(t @ self.left[q - 1]), float(t @ self.right[q - 1])

    def _trapezoid_on_legs(self, q: int, t: np.ndarray, finish: float, start: float):
        """Trapezoid between ``t.x = start`` and ``t.x = finish`` on the legs of ``Q_q``."""
        pl, pr = self.left[q - 1], self.right[q - 1]
        dl, dr = self.left_legs[q - 1], self.right_legs[q - 1]
        return Trapezoid(
            fl=_line_at(pl, dl, t, finish),
            fr=_line_at(pr, dr, t, finish),
            sl=_line_at(pl, dl, t, start),
            sr=_line_at(pr, dr, t, start),
            t_c=t,
        )

    def inscribed_trapezoid(self, q: int) -> Trapezoid:
        """``T_Qq,i = T_Q'q ∩ T_Q''q``: its start base passes the forward-most of
        ``p_fl,q-1``, ``p_fr,q-1`` (so its start vertices are ``p'_sl,q``, ``p'_sr,q``)."""
        self._check_q(q)
        t = self.forward_normals[q]
        return self._trapezoid_on_legs(q, t, float(t @ self.left[q]), max(self._start_offsets(q)))

    def circumscribed_trapezoid(self, q: int) -> Trapezoid:
        """``T_Qq,c = T_Q'q ∪ T_Q''q``: its start base passes the rear-most start vertex."""
        self._check_q(q)
        t = self.forward_normals[q]
        return self._trapezoid_on_legs(q, t, float(t @ self.left[q]), min(self._start_offsets(q)))

    def bottom_trapezoid(self, q: int) -> Trapezoid | None:
        """``T_Qq,b``: bases parallel to section q-1, one through ``p'_sl,q`` and one through
        ``p'_sr,q``, on the legs of ``Q_q``; it moves along ``t_c,q-1``
        (docs/paper-notes.md, item 6).

        Returns ``None`` when it is empty (Proposition 2: a straight joint).
        """
        inscribed = self.inscribed_trapezoid(q)
        t = self.forward_normals[q - 1]
        a, b = float(t @ inscribed.sl), float(t @ inscribed.sr)
        if abs(a - b) <= 1e-12 * max(1.0, abs(a), abs(b)):
            return None
        return self._trapezoid_on_legs(q, t, max(a, b), min(a, b))

    @cached_property
    def bottom_trapezoids_present(self) -> np.ndarray:
        """Whether ``T_Qq,b`` is non-empty, q = 1..N, ``(N,)`` bool."""
        return np.array([self.bottom_trapezoid(q) is not None for q in range(1, self.n_quads + 1)])

    def inscribed_start_offset(self) -> np.ndarray:
        """``t_c,q . p'_s,q``: a point of ``Q_q`` is in ``T_Qq,i`` iff ``t_c,q . p >=`` this."""
        return np.array([max(self._start_offsets(q)) for q in range(1, self.n_quads + 1)])

    def revised_safety_radii(self, safety_radius: float) -> np.ndarray:
        """``r'_s,q`` for q = 1..N (direct switching logic, measured on ``T_Qq,c``) [m]."""
        return np.array([
            self.circumscribed_trapezoid(q).revised_safety_radius(safety_radius)
            for q in range(1, self.n_quads + 1)
        ])

    def switching_margins(self, safety_radius: float) -> tuple[np.ndarray, np.ndarray]:
        """Margins (revised safety radii) used on the trapezoids of eq. (switching).

        ``T_Qq,i`` uses the paper's ``max(r'_s,q, r'_s,q+1)``. ``T_Qq,b`` moves along
        ``t_c,q-1`` on the legs of ``Q_q``; the paper gives it ``max(r'_s,q-1, r'_s,q)``, but
        its legs measured against ``t_c,q-1`` need ``r'_s,b = r_s / min(cos)`` of its own,
        which is larger at sharp turns (docs/paper-notes.md, item 6). The larger of the two
        is used: a smaller margin lets an agent's disc touch the leg (for the paper's tube, by
        4 cm in ``T_Q2,b``). ``r'_s,0 = r'_s,N+1 = 0``.

        Returns:
            ``(inscribed, bottom)``, each ``(N,)`` [m].
        """
        r = np.concatenate([[0.0], self.revised_safety_radii(safety_radius), [0.0]])
        exact = np.array([
            0.0 if (b := self.bottom_trapezoid(q)) is None else b.revised_safety_radius(
                safety_radius)
            for q in range(1, self.n_quads + 1)
        ])
        return np.maximum(r[1:-1], r[2:]), np.maximum(np.maximum(r[:-2], r[1:-1]), exact)

    def clearance(self, safety_radius: float) -> list[Clearance]:
        """Each quadrangle's figures for Theorem 2 (iii) and the switching margins: what
        :meth:`check_clearance` checks and ``vtube-tube`` prints."""
        r = np.concatenate([[0.0], self.revised_safety_radii(safety_radius), [0.0]])
        _, bottom = self.switching_margins(safety_radius)
        rows = []
        for q in range(1, self.n_quads + 1):
            trapezoid = self.bottom_trapezoid(q)
            rows.append(Clearance(
                quadrangle=q, revised_radius=float(r[q]),
                needed=float(max(r[q - 1], r[q], r[q + 1])),
                half_width=float(min(self.circumscribed_trapezoid(q).half_width_range())),
                bottom_margin=None if trapezoid is None else float(bottom[q - 1]),
                bottom_half_width=None if trapezoid is None else float(
                    min(trapezoid.half_width_range()))))
        return rows

    def check_clearance(self, safety_radius: float, avoidance_radius: float) -> None:
        """Theorem 2 (iii), the bottom trapezoids' width, and the knots of ``sigma_t``.

        Raises:
            TubeError: ``r_t(T_Qq,c) <= max(r'_s,q-1, r'_s,q, r'_s,q+1)`` for some q, a
                non-empty ``T_Qq,b`` no wider than its margin, or ``r'_s,q >= r_a``
                (``sigma_t = sigma(x, r'_s, r_a)`` needs ``r'_s < r_a``).
        """
        for c in self.clearance(safety_radius):
            q = c.quadrangle
            if c.revised_radius >= avoidance_radius:
                raise TubeError(
                    f"quadrangle {q}: revised safety radius r'_s = {c.revised_radius:.6g} m is "
                    f"not below the avoidance radius r_a = {avoidance_radius:.6g} m (legs too "
                    f"steep)")
            if c.margin <= 0:
                raise TubeError(
                    f"quadrangle {q}: half-width r_t = {c.half_width:.6g} m is not above the "
                    f"revised safety radius {c.needed:.6g} m (Theorem 2 (iii), r_s = "
                    f"{safety_radius:.6g} m)")
            if c.bottom_half_width is not None and c.bottom_margin is not None and \
                    c.bottom_half_width <= c.bottom_margin:
                raise TubeError(
                    f"quadrangle {q}: bottom trapezoid half-width {c.bottom_half_width:.6g} m "
                    f"is not above its revised safety radius {c.bottom_margin:.6g} m")

    # ------------------------------------------------------------------------ queries
    @cached_property
    def halfplanes(self) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals ``(N, 4, 2)`` and offsets ``(N, 4)``: ``n.x - c >= 0`` inside ``Q_q``."""
        t = self.forward_normals
        normals = np.stack([self.left_normals, self.right_normals, t[:-1], -t[1:]], axis=1)
        points = np.stack([self.left[:-1], self.right[:-1], self.left[:-1], self.left[1:]], axis=1)
        offsets = np.einsum("nkd,nkd->nk", normals, points)
        return normals, offsets

    def locate(self, points: np.ndarray, eps_0: float = 0.0) -> np.ndarray:
        """Which quadrangle each point is in (1..N), or N+1 once it has arrived.

        Arrival is Assumption 2, eq. (arrivialairway): ``-t_c,N . (p - p_f) <= eps_0`` for
        a point whose nearest quadrangle is ``Q_N``. A point outside the tube is assigned
        to the quadrangle it violates least. See :func:`locate_points`, the one
        implementation of this rule (the controller kernel calls it too).

        Args:
            points: ``(M, 2)`` [m].
            eps_0: Arrival tolerance [m].

        Returns:
            ``(M,)`` int array.
        """
        return self.locate_with_violation(points, eps_0)[0]

    def locate_one(self, point, eps_0: float = 0.0) -> tuple[int, float]:
        """:meth:`locate_with_violation` of one point ``(2,)`` [m]: ``(q, violation)``."""
        q, violation = locate_point(float(point[0]), float(point[1]), self.halfplane_table,
                                    self.finish_line, float(eps_0))
        return int(q), float(violation)

    def locate_with_violation(self, points: np.ndarray, eps_0: float = 0.0):
        """``(quadrangle (M,), violation (M,))``: :meth:`locate` and the largest half-plane
        violation of that quadrangle [m] (non-positive iff the point is in the closed
        tube), in one pass."""
        pts = np.ascontiguousarray(np.atleast_2d(np.asarray(points, dtype=float)))
        return locate_points(pts, self.halfplane_table, self.finish_line, float(eps_0))

    @cached_property
    def halfplane_table(self) -> np.ndarray:
        """``(N, 4, 3)``: ``n_x, n_y, c`` with ``n . p - c >= 0`` inside ``Q_q``."""
        normals, offsets = self.halfplanes
        return np.ascontiguousarray(np.concatenate([normals, offsets[..., None]], axis=2))

    @cached_property
    def finish_line(self) -> np.ndarray:
        """``(3,)``: ``t_c,N`` and ``t_c,N . p_fl,N``; a point is past the finishing line
        iff ``t_c,N . p - c >= 0``."""
        t = self.forward_normals[-1]
        return np.array([t[0], t[1], float(t @ self.left[-1])])

    @cached_property
    def section_lines(self) -> np.ndarray:
        """``(N+1, 3)``: ``t_c,q`` and ``t_c,q . p_fl,q`` of each section q = 0..N; a point
        is past section q iff ``t_c,q . p`` exceeds the offset."""
        t = self.forward_normals
        return np.column_stack([t, (t * self.left).sum(1)])

    @cached_property
    def centreline_lengths(self) -> np.ndarray:
        """``(N,)`` distance between the midpoints of the sections of each quadrangle [m]."""
        mid = 0.5 * (self.left + self.right)
        return np.linalg.norm(np.diff(mid, axis=0), axis=1)

    @cached_property
    def centreline_cumulative(self) -> np.ndarray:
        """``(N+1,)`` centreline length from the start section to each section [m]."""
        return np.concatenate([[0.0], np.cumsum(self.centreline_lengths)])

    def progress(self, points) -> np.ndarray:
        """How far along the tube each point ``(M, 2)`` is [m], continuous everywhere in
        the tube: in ``Q_q`` (:meth:`locate`'s quadrangle), the centreline length up to
        section ``q - 1`` plus ``Q_q``'s times ``d_0 / (d_0 + d_1)``, its distances ``d_0``
        past section ``q - 1`` and ``d_1`` before section ``q``; behind the start section,
        the (negative) distance past it; past the finishing line, the whole length plus the
        distance past it. The quadrangle is the one the point is in (outside the tube,
        the one it violates least, the later of two alike), not the first section it is
        behind: where the tube turns back on itself (a U-turn), a point of a later leg is
        behind an earlier section's line too, and would read as a point of that earlier
        quadrangle, its progress falling as it flies on."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        lines = self.section_lines
        past = pts @ lines[:, :2].T - lines[:, 2]  # (M, N+1): d_k = t_k . (p - p_fl,k)
        n = self.n_quads
        q = locate_points(np.ascontiguousarray(pts), self.halfplane_table, self.finish_line,
                          0.0, True)[0]  # 1..N, N+1 past the line; the later of two alike
        cum = self.centreline_cumulative
        rows = np.arange(len(pts))
        qq = np.minimum(q, n)
        d0, d1 = past[rows, qq - 1], -past[rows, qq]
        inside = cum[qq - 1] + self.centreline_lengths[qq - 1] * d0 / np.maximum(
            d0 + d1, 1e-12)
        out = np.where(q > n, cum[-1] + past[:, n], inside)
        return np.where((q == 1) & (past[:, 0] < 0.0), past[:, 0], out)

    def progress_lipschitz(self, margin: float) -> float:
        """A Lipschitz constant of :meth:`progress` [m/m] over the tube widened by
        ``margin`` [m] at every section: in ``Q_q`` its gradient is at most
        ``length_q / (d_0 + d_1)``, and ``d_0 + d_1`` is affine, smallest at a vertex of
        the widened quadrangle; 1 behind the start and past the finish."""
        across = (self.right - self.left) / self.section_widths[:, None]
        left, right = self.left - margin * across, self.right + margin * across
        t = self.forward_normals
        worst = 1.0
        for q in range(1, self.n_quads + 1):
            corners = np.array([left[q - 1], right[q - 1], left[q], right[q]])
            total = (corners @ t[q - 1] - t[q - 1] @ self.left[q - 1]) \
                - (corners @ t[q] - t[q] @ self.left[q])
            if total.min() <= 0.0:
                raise TubeError(f"quadrangle {q}: sections {q - 1} and {q} cross within "
                                f"{margin:g} m of the tube")
            worst = max(worst, self.centreline_lengths[q - 1] / total.min())
        return float(worst)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point ``(M, 2)`` lies in the closed tube."""
        return self.locate_with_violation(points)[1] <= 0.0

    def boundary_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance of each point to the tube's legs, ``(M,)`` [m].

        Positive inside the tube, negative outside. Only the legs count as boundary (the
        start and finishing lines are open), as in the paper's ``dist(p_i, dQ)``.
        """
        pts = np.atleast_2d(np.asarray(points, dtype=float))
        dist = segment_distance(pts, self.leg_segments)
        return np.where(self.contains(pts), dist, -dist)

    # ---------------------------------------------------------------------- validation
    def _check_q(self, q: int) -> None:
        if not 1 <= q <= self.n_quads:
            raise IndexError(f"quadrangle index {q} outside 1..{self.n_quads}")

    def _validate(self) -> None:
        n = self.n_quads
        for q in range(n + 1):
            if self.section_widths[q] < MIN_SECTION_WIDTH:
                raise TubeError(
                    f"section {q}: zero width, left {_fmt(self.left[q])} and right "
                    f"{_fmt(self.right[q])} coincide"
                )
        for q in range(1, n + 1):
            lq0, lq1 = self.left[q - 1], self.left[q]
            if np.linalg.norm(lq1 - lq0) < MIN_SECTION_WIDTH:
                raise TubeError(f"quadrangle {q}: left leg has zero length at {_fmt(lq0)}")
            if np.linalg.norm(self.right[q] - self.right[q - 1]) < MIN_SECTION_WIDTH:
                raise TubeError(
                    f"quadrangle {q}: right leg has zero length at {_fmt(self.right[q - 1])}"
                )
            if _segments_cross(lq0, lq1, self.right[q - 1], self.right[q]):
                raise TubeError(
                    f"quadrangle {q}: left leg {_fmt(lq0)}-{_fmt(lq1)} crosses right leg "
                    f"{_fmt(self.right[q - 1])}-{_fmt(self.right[q])}"
                )
            quad = self.quadrangle(q)
            edges = np.roll(quad, -1, 0) - quad
            turns = _cross(edges, np.roll(edges, -1, 0))
            if np.all(turns < 0):
                raise TubeError(
                    f"quadrangle {q}: left and right are swapped (vertices run clockwise: "
                    f"left {_fmt(lq0)}-{_fmt(lq1)}, right {_fmt(self.right[q - 1])}-"
                    f"{_fmt(self.right[q])})"
                )
            if not np.all(turns > 0):
                raise TubeError(
                    f"quadrangle {q}: not strictly convex (turn cross products "
                    f"{_fmt(turns)} for vertices {_fmt(quad)})"
                )
        # A strictly convex Q_q has its other vertices strictly ahead of section q-1 and
        # behind section q, so neighbours cannot overlap and every leg advances along both
        # t_c,q-1 and t_c,q (the bottom trapezoid's revised radius is then finite).
        quads = [self.quadrangle(q) for q in range(1, n + 1)]
        for a in range(n):
            for b in range(a + 2, n):
                if not _convex_separated(quads[a], quads[b]):
                    raise TubeError(
                        f"quadrangles {a + 1} and {b + 1} overlap or touch; only neighbours "
                        f"may share a section"
                    )


def segment_distance(points, segments) -> np.ndarray:
    """Distance of each point ``(M, 2)`` to its nearest segment ``(K, 2, 2)``, ``(M,)`` [m]."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    a, b = segments[:, 0], segments[:, 1]
    ab = b - a
    ap = pts[:, None, :] - a[None, :, :]
    lam = np.clip(np.einsum("mkd,kd->mk", ap, ab) / np.einsum("kd,kd->k", ab, ab), 0, 1)
    closest = a[None] + lam[..., None] * ab[None]
    return np.linalg.norm(pts[:, None, :] - closest, axis=2).min(axis=1)


@njit(cache=True)
def locate_points(pos, halfplanes, finish, eps_0, later=False):
    """The quadrangle rule, compiled: for each point ``(M, 2)`` the quadrangle (1..N) whose
    half-planes it violates least (of two alike the earlier, or with ``later`` the later),
    N+1 once it has arrived (nearest quadrangle ``Q_N`` and ``t_c,N . p - c >= -eps_0``),
    and that least violation [m].

    Args:
        pos: ``(M, 2)`` [m].
        halfplanes: :attr:`Tube.halfplane_table`, ``(N, 4, 3)``.
        finish: :attr:`Tube.finish_line`, ``(3,)``.
        eps_0: Arrival tolerance [m].
        later: Of two quadrangles violated alike, the later (``Tube.progress``: far past
            a U-turn's finishing line the first leg is as far as the last); the laws take
            the earlier.

    Returns:
        ``(q (M,) int64, violation (M,) float64)``.
    """
    m = pos.shape[0]
    q = np.empty(m, np.int64)
    violation = np.empty(m)
    for a in range(m):
        q[a], violation[a] = locate_point(pos[a, 0], pos[a, 1], halfplanes, finish, eps_0,
                                          later)
    return q, violation


@njit(cache=True)
def locate_point(px, py, halfplanes, finish, eps_0, later=False):
    """:func:`locate_points` for one point ``(px, py)`` [m]: ``(q, violation)`` (what an
    agent asks of its own estimate at every step, without the arrays around it)."""
    n = halfplanes.shape[0]
    best, qi = np.inf, 0
    for k in range(n):
        worst = -np.inf
        for e in range(4):
            v = halfplanes[k, e, 2] - (halfplanes[k, e, 0] * px + halfplanes[k, e, 1] * py)
            worst = max(worst, v)
        if worst < best or (later and worst == best):
            best, qi = worst, k
    ahead = finish[0] * px + finish[1] * py - finish[2]
    return (n + 1 if (qi == n - 1 and ahead >= -eps_0) else qi + 1), best


def _as_vertices(value, name: str) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TubeError(f"tube.{name}: not a list of [x, y] pairs: {value!r}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise TubeError(f"tube.{name}: expected a list of [x, y] pairs, got shape {arr.shape}")
    if arr.shape[0] < 2:
        raise TubeError(
            f"tube.{name}: needs at least two cross-sections (N >= 1), got {arr.shape[0]}"
        )
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0, 0])
        raise TubeError(f"tube.{name}[{i}]: non-finite vertex {arr[i].tolist()}")
    return arr


def _segments_cross(a, b, c, d) -> bool:
    """Whether closed segments ``[a, b]`` and ``[c, d]`` intersect."""
    d1, d2 = _cross(b - a, c - a), _cross(b - a, d - a)
    d3, d4 = _cross(d - c, a - c), _cross(d - c, b - c)
    return bool(d1 * d2 <= 0 and d3 * d4 <= 0 and not (d1 == d2 == 0 and d3 == d4 == 0)) or (
        d1 == d2 == 0 and _collinear_overlap(a, b, c, d)
    )


def _collinear_overlap(a, b, c, d) -> bool:
    e = b - a
    ta, tb = 0.0, float(e @ e)
    tc, td = float(e @ (c - a)), float(e @ (d - a))
    return max(min(tc, td), ta) <= min(max(tc, td), tb)


def _convex_separated(p: np.ndarray, q: np.ndarray) -> bool:
    """Separating axis test for two convex polygons; touching counts as not separated."""
    for poly in (p, q):
        edges = np.roll(poly, -1, 0) - poly
        for axis in rot90_ccw(edges):
            a, b = p @ axis, q @ axis
            if a.max() < b.min() or b.max() < a.min():
                return True
    return False
