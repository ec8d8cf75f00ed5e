"""vtube-plan: maps the tests draw (rooms and doors, a slalom, a passage too narrow, an
offset and a rotated origin, negate, trinary unknowns), an independent check that no
quadrangle touches a blocked cell, and planned scenarios flown in the batch simulator,
judged from the bag."""

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import yaml
from judge import judge_bag, judge_flight
from PIL import Image

from vtube_msgs_py.scenario import load_scenario
from vtube_planning.occupancy import read_map, write_map
from vtube_planning.planner import PlanError, plan
from vtube_sim import campaign
from vtube_sim.batch import simulate
from vtube_sim.campaign import LOOPS, _told

RES = 0.05
PLAN = [sys.executable, "-m", "vtube_analysis.plan_cli"]
RADII = ["--agents", "6", "--safety-radius", "0.2", "--avoidance-radius", "0.4",
         "--max-speed", "0.5"]


def _room(width=20.0, height=10.0):
    """Rows top first (as in the image), walls around."""
    b = np.zeros((int(round(height / RES)), int(round(width / RES))), bool)
    b[:2], b[-2:], b[:, :2], b[:, -2:] = True, True, True, True
    return b


def _box(b, x0, x1, y0, y1, value=True):
    """Set the cells of world box [x0, x1] x [y0, y1] (origin 0) in a top-first image."""
    h = b.shape[0]
    b[h - int(round(y1 / RES)):h - int(round(y0 / RES)), int(round(x0 / RES)):
      int(round(x1 / RES))] = value


def rooms(door=2.4):
    """Two rooms joined by a door in the wall at x = 10, a block in the first room."""
    b = _room()
    _box(b, 9.8, 10.2, 0, 10)
    _box(b, 9.8, 10.2, 6.0, 6.0 + door, False)
    _box(b, 4, 6, 2, 6)
    return b


def slalom():
    """Blocks from alternate walls: the path weaves."""
    b = _room(24.0, 8.0)
    for k, x in enumerate((5.0, 10.0, 15.0)):
        if k % 2:
            _box(b, x, x + 1.0, 3.2, 8)
        else:
            _box(b, x, x + 1.0, 0, 4.8)
    return b


def corridor():
    """A corridor 40 m long and 12 m wide, closed at its far end (x = 39.8)."""
    b = _room(40.0, 12.4)
    _box(b, 0, 40, 0, 0.2), _box(b, 0, 40, 12.2, 12.4), _box(b, 39.8, 40, 0, 12.4)
    return b


def depot():
    """An open floor 30 m x 15 m: two shelves, and a small object (1 m square) beside
    where the swarm is to end up."""
    b = _room(30.0, 15.0)
    _box(b, 8, 10, 3, 6), _box(b, 14, 16, 9, 12), _box(b, 22.5, 23.5, 6.0, 7.0)
    return b


def alcove():
    """A room with an alcove 1.2 m wide and 5 m deep in its far wall (x 15 to 20)."""
    b = _room(20.0, 10.0)
    _box(b, 15.0, 20.0, 0, 4.4), _box(b, 15.0, 20.0, 5.6, 10)
    return b


#: Eight agents of a lab's size (r_s 0.3 m, r_a 0.6 m, 1 m/s).
BIG = ["--agents", "8", "--safety-radius", "0.3", "--avoidance-radius", "0.6",
       "--max-speed", "1.0"]


def blocked_cells(map_yaml):
    """The map's blocked cells, read here from the files by map_server's rule (not by the
    planner's reader): ``(rows, cols)`` with row 0 at the origin, and the header."""
    meta = yaml.safe_load(map_yaml.read_text())
    pixels = np.asarray(Image.open(map_yaml.parent / meta["image"]), float)
    occ = pixels / 255 if meta["negate"] else (255 - pixels) / 255
    return np.flipud(~(occ < meta["free_thresh"])), meta


def touches_blocked(scenario_file, map_yaml) -> list:
    """Quadrangles of the planned tube (1..N) and its exit area (``"exit"``) that overlap
    a blocked cell (or leave the map): separating-axis test of each convex polygon against
    every blocked cell square."""
    blocked, meta = blocked_cells(map_yaml)
    res, (ox, oy, yaw) = meta["resolution"], meta["origin"]
    data = yaml.safe_load(scenario_file.read_text())
    left, right = np.array(data["tube"]["left"]), np.array(data["tube"]["right"])
    c, s = math.cos(yaw), math.sin(yaw)
    to_local = np.array([[c, s], [-s, c]])
    rows, cols = np.nonzero(blocked)
    centres = np.stack([(cols + 0.5) * res, (rows + 0.5) * res], axis=1)
    square = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * res / 2
    shapes = {q + 1: np.array([right[q], right[q + 1], left[q + 1], left[q]])
              for q in range(len(left) - 1)}
    if "exit" in data:
        shapes["exit"] = np.array(data["exit"]["polygon"])
    bad = []
    for q, shape in shapes.items():
        quad = (shape - [ox, oy]) @ to_local.T
        w, h = blocked.shape[1] * res, blocked.shape[0] * res
        if quad.min() < 0 or quad[:, 0].max() > w or quad[:, 1].max() > h:
            bad.append(q)
            continue
        edges = np.roll(quad, -1, axis=0) - quad
        axes = [np.array([1.0, 0.0]), np.array([0.0, 1.0])]
        axes += [np.array([-e[1], e[0]]) / np.linalg.norm(e) for e in edges]
        overlap = np.ones(len(centres), bool)
        for a in axes:
            qp = quad @ a
            cp = centres @ a
            sp = square @ a
            overlap &= (cp + sp.max() > qp.min() + 1e-9) & (cp + sp.min() < qp.max() - 1e-9)
        if overlap.any():
            bad.append(q)
    return bad


def _plan_cli(map_yaml, start, goal, out, *extra):
    return subprocess.run([*PLAN, str(map_yaml), "--start", *map(str, start), "--goal",
                           *map(str, goal), *RADII, "--out", str(out), *extra],
                          capture_output=True, text=True, timeout=300)


def _fly(scenario_file, tmp_path, loop=None):
    scenario = load_scenario(scenario_file)
    if loop:
        scenario = replace(scenario, agent=replace(scenario.agent, **_told(loop)))
    simulate(scenario, tmp_path / "run", dt=0.005, progress=False,
             loop=replace(scenario.sim, dt=0.005, **(loop or {})))
    traj, passed, min_pair, min_boundary = judge_bag(tmp_path / "run" / "bag")
    return scenario, passed, min_pair, min_boundary


#: The campaign's harshest loop: 50 Hz, 30 ms, 0.25 s lag, 5 mm noise, 10 % dropout, 1 s
#: start spread.
HARSHEST = LOOPS[campaign.HARSHEST]


@pytest.mark.parametrize("loop", [None, HARSHEST], ids=["ideal", "harshest"])
@pytest.mark.parametrize("name, image, start, goal, radii", [
    ("rooms", rooms(), (1.5, 5.0), (18.0, 5.0), []),
    ("slalom", slalom(), (1.5, 6.0), (21.0, 3.0), []),
    # The goal 2 m before a wall the path faces, and 1 m beside an object on open floor.
    ("corridor", corridor(), (2.0, 6.2), (37.8, 6.2), BIG),
    ("depot", depot(), (2.0, 7.5), (24.5, 7.0), BIG),
])
@pytest.mark.slow
def test_the_whole_planned_flight_is_safe_and_ends_at_rest(tmp_path, name, image, start,
                                                           goal, radii, loop):
    """From the first pose to rest: no pair inside 2 r_s, nobody within r_s of an occupied
    cell, every agent parked in a slot of its own in the planned exit area and at rest;
    the area holds the goal (on its finishing line where the tube reaches the goal)."""
    map_yaml = write_map(tmp_path / f"{name}.yaml", image, RES)
    out = tmp_path / f"{name}_scenario.yaml"
    res = _plan_cli(map_yaml, start, goal, out, *radii)
    assert res.returncode == 0, res.stderr
    scenario = load_scenario(out)
    assert scenario.on_arrival == "park"
    assert len(scenario.exit_area.slots) >= scenario.n_agents
    assert scenario.exit_area.contains(np.array([goal]), tol=1e-6)[0]
    # The start grid keeps r_a from the start line (the entry's barrier is zero there).
    t0 = scenario.tube.forward_normals[0]
    assert (scenario.positions @ t0 - t0 @ scenario.tube.left[0]).min() >= \
        scenario.avoidance_radius - 1e-6
    _fly(out, tmp_path, loop)
    blocked, meta = blocked_cells(map_yaml)
    rows, cols = np.nonzero(blocked)
    centres = np.stack([(cols + 0.5) * RES, (rows + 0.5) * RES], axis=1)  # origin 0, yaw 0
    r_s = scenario.safety_radius
    j = judge_flight(tmp_path / "run" / "bag", blocked_centres=centres, cell=RES,
                     slots=(scenario.exit_area.polygon, scenario.exit_area.slots, r_s))
    assert j["min_pair"] > 2 * r_s
    assert j["min_cell"] > r_s
    assert j["min_walls"] > r_s
    assert j["parked"] == scenario.n_agents
    assert j["final_speed"] < 0.05


def test_no_room_around_the_goal_names_the_nearest_goal_with_room(tmp_path):
    """Deep in an alcove one slot wide there is no room for 6; the error names a goal on
    the way that has room, and a plan to it succeeds."""
    map_yaml = write_map(tmp_path / "alcove.yaml", alcove(), RES)
    res = _plan_cli(map_yaml, (1.5, 5.0), (18.5, 5.0), tmp_path / "out.yaml")
    assert res.returncode == 2
    head = ("vtube-plan: error: no room for 6 agents around the goal (18.5, 5) (the tube may "
            "end up to 3 m before it); the nearest goal with room on the way: (")
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(head), res.stderr
    x, y = (float(v) for v in lines[0][len(head):].rstrip(")").split(","))
    assert x < 18.5 - 3.0 + 1e-9 and abs(y - 5.0) < 0.5
    res = _plan_cli(map_yaml, (1.5, 5.0), (x, y), tmp_path / "nearer.yaml")
    assert res.returncode == 0, res.stderr
    # With room to end 6 m before it, the goal itself has room.
    res = _plan_cli(map_yaml, (1.5, 5.0), (18.5, 5.0), tmp_path / "reach.yaml",
                    "--exit-reach", "6")
    assert res.returncode == 0, res.stderr


def test_a_goal_facing_a_close_wall_now_has_room(tmp_path):
    """0.9 m before the end wall the path faces: the tube ends before the goal and its
    exit area holds it; every slot r_a from every blocked cell."""
    map_yaml = write_map(tmp_path / "rooms.yaml", rooms(), RES)
    out = tmp_path / "out.yaml"
    res = _plan_cli(map_yaml, (1.5, 5.0), (19.0, 5.0), out)
    assert res.returncode == 0, res.stderr
    scenario = load_scenario(out)
    area = scenario.exit_area
    assert area.contains(np.array([[19.0, 5.0]]))[0]
    assert scenario.tube.forward_normals[-1] @ (np.array([19.0, 5.0]) - area.finish[0]) > 0.1
    assert touches_blocked(out, map_yaml) == []
    blocked, _ = blocked_cells(map_yaml)
    rows, cols = np.nonzero(blocked)
    centres = np.stack([(cols + 0.5) * RES, (rows + 0.5) * RES], axis=1)
    gap = np.abs(area.slots[:, None, :] - centres[None]) - RES / 2
    assert np.linalg.norm(np.maximum(gap, 0.0), axis=2).min() >= scenario.avoidance_radius


@pytest.mark.parametrize("reach, message", [
    ("-1", "--exit-reach must be >= 0 m, got -1"),
    ("nan", "--exit-reach must be >= 0 m, got nan"),
])
def test_a_bad_exit_reach_is_a_one_line_error(tmp_path, reach, message):
    map_yaml = write_map(tmp_path / "rooms.yaml", rooms(), RES)
    res = _plan_cli(map_yaml, (1.5, 5.0), (18.0, 5.0), tmp_path / "out.yaml", "--exit-reach",
                    reach)
    assert res.returncode == 2 and res.stderr.strip() == f"vtube-plan: error: {message}"


def test_start_equal_to_goal_is_a_one_line_error(tmp_path):
    map_yaml = write_map(tmp_path / "rooms.yaml", rooms(), RES)
    res = _plan_cli(map_yaml, (3.0, 8.0), (3.0, 8.0), tmp_path / "out.yaml")
    assert res.returncode == 2
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert "--start (3, 8) and --goal (3, 8) are the same place" in res.stderr


@pytest.mark.parametrize("name, image, start, goal", [
    ("rooms", rooms(), (1.5, 5.0), (18.0, 5.0)),
    ("slalom", slalom(), (1.5, 6.0), (21.0, 3.0)),
])
@pytest.mark.slow
def test_a_planned_tube_is_free_and_flown_safely(tmp_path, name, image, start, goal):
    map_yaml = write_map(tmp_path / f"{name}.yaml", image, RES)
    out = tmp_path / f"{name}_scenario.yaml"
    res = _plan_cli(map_yaml, start, goal, out, "--png", str(tmp_path / f"{name}.png"))
    assert res.returncode == 0, res.stderr
    assert (tmp_path / f"{name}.png").stat().st_size > 10_000
    assert touches_blocked(out, map_yaml) == []
    scenario, passed, min_pair, min_boundary = _fly(out, tmp_path)
    tube = scenario.tube
    # The exit area holds the goal; the first quadrangle holds every agent.
    assert scenario.exit_area.contains(np.array([goal]), tol=1e-6)[0]
    assert (tube.locate(scenario.positions) == 1).all()
    assert passed.all()
    assert min_pair > 2 * scenario.safety_radius
    assert min_boundary > scenario.safety_radius
    if name == "slalom":
        assert tube.n_quads >= 4  # it must weave round three blocks


def test_a_passage_too_narrow_is_refused_with_where_and_how_wide(tmp_path):
    map_yaml = write_map(tmp_path / "narrow.yaml", rooms(door=0.6), RES)
    res = _plan_cli(map_yaml, (1.5, 5.0), (18.0, 5.0), tmp_path / "s.yaml")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith("vtube-plan: error: the narrowest")
    where = line.split("at (")[1].split(")")[0]
    x, y = (float(v) for v in where.split(","))
    assert abs(x - 10.0) < 0.5 and 6.0 <= y <= 6.6, "at the door"
    width = float(line.split("is ")[1].split(" m wide")[0])
    assert 0.3 < width < 0.6  # the door's 0.6 m, less the conservative cell margins
    assert "needs 2 r_a = 0.8 m" in line
    assert not (tmp_path / "s.yaml").exists()


def test_the_origin_offsets_and_rotates_the_plan(tmp_path):
    base = read_map(write_map(tmp_path / "a.yaml", rooms(), RES))
    args = (6, 0.2, 0.4, 0.5)
    ref = plan(base, (1.5, 5.0), (18.0, 5.0), *args)
    yaw = 0.5
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    origin = np.array([-12.5, 7.0])
    moved_yaml = write_map(tmp_path / "b.yaml", rooms(), RES, origin=(*origin, yaw))
    moved = plan(read_map(moved_yaml), rot @ [1.5, 5.0] + origin, rot @ [18.0, 5.0] + origin,
                 *args)
    for side in ("left", "right"):
        np.testing.assert_allclose(np.array(moved.scenario["tube"][side]),
                                   np.array(ref.scenario["tube"][side]) @ rot.T + origin,
                                   atol=1e-5)
    out = tmp_path / "moved.yaml"
    out.write_text(yaml.safe_dump(moved.scenario))
    assert touches_blocked(out, moved_yaml) == []


def test_negate_reads_the_inverted_image_the_same(tmp_path):
    plain = read_map(write_map(tmp_path / "a.yaml", rooms(), RES))
    inverted = read_map(write_map(tmp_path / "b.yaml", rooms(), RES, negate=True))
    assert plain.blocked.sum() > 1000
    np.testing.assert_array_equal(plain.blocked, inverted.blocked)
    pixels = np.asarray(Image.open(tmp_path / "b.pgm"))
    assert pixels[0, 0] == 255 and pixels[50, 50] == 1  # really inverted on disk


def test_unknown_cells_are_never_flown_through(tmp_path):
    """A gap in the wall that is unknown (grey), not free: the tube goes round by the door,
    though the unknown gap is shorter."""
    image = rooms()
    unknown = np.zeros_like(image)
    _box(unknown, 9.8, 10.2, 3.0, 5.5)
    _box(image, 9.8, 10.2, 3.0, 5.5, False)
    map_yaml = write_map(tmp_path / "u.yaml", image, RES, unknown=unknown)
    occ = read_map(map_yaml)
    assert occ.blocked[int(4.0 / RES), int(10.0 / RES)], "grey 205 is unknown: blocked"
    out = tmp_path / "s.yaml"
    res = _plan_cli(map_yaml, (7.0, 1.0), (15.0, 2.5), out)
    assert res.returncode == 0, res.stderr
    assert touches_blocked(out, map_yaml) == []
    waypoints = np.array(yaml.safe_load(out.read_text())["tube"]["left"])
    assert waypoints[:, 1].max() > 6.0, "through the door, above the unknown gap"


@pytest.mark.parametrize("start, goal, message", [
    ((25.0, 5.0), (18.0, 5.0), "--start: (25, 5) is off the map (20 m x 10 m from origin (0, 0))"),
    ((5.0, 4.0), (18.0, 5.0), "--start: (5, 4) is in an obstacle or unknown space"),
    ((1.5, 5.0), (18.0, 9.7), "--goal: (18, 9.7) is 0.18 m from an obstacle; the tube needs "
                              "r_a = 0.4 m on each side"),
])
def test_bad_start_and_goal(tmp_path, start, goal, message):
    # The goal is 0.2 m from the top wall; the planner's clearance is conservative by up to
    # a cell's half-diagonal (0.035 m) and the cell centre's offset, hence 0.18.
    map_yaml = write_map(tmp_path / "m.yaml", rooms(), RES)
    res = _plan_cli(map_yaml, start, goal, tmp_path / "s.yaml")
    assert res.returncode == 2
    assert res.stderr.strip() == f"vtube-plan: error: {message}"


def test_a_closed_wall_means_no_path(tmp_path):
    image = rooms()
    _box(image, 9.8, 10.2, 0, 10)
    map_yaml = write_map(tmp_path / "m.yaml", image, RES)
    with pytest.raises(PlanError, match=r"^no path from the start \(1.5, 5\) to the goal"):
        plan(read_map(map_yaml), (1.5, 5.0), (18.0, 5.0), 6, 0.2, 0.4, 0.5)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.pop("resolution"), "missing key 'resolution'"),
    (lambda d: d.update(negate=2), "negate: must be 0 or 1, got 2"),
    (lambda d: d.update(mode="raw"), "mode: must be one of trinary, scale, got 'raw'"),
    (lambda d: d.update(origin=[0, 0]), "origin: must be [x, y, yaw], got [0, 0]"),
    (lambda d: d.update(image="missing.pgm"), "does not exist"),
    (lambda d: d.update(free_thresh=0.9), "free_thresh (0.9) must be below occupied_thresh"),
    (lambda d: d.update(resolution=-0.05), "resolution: must be a number in (0, 1000]"),
])
def test_a_malformed_map_is_a_one_line_error(tmp_path, edit, message):
    map_yaml = write_map(tmp_path / "m.yaml", rooms(), RES)
    data = yaml.safe_load(map_yaml.read_text())
    edit(data)
    map_yaml.write_text(yaml.safe_dump(data))
    res = _plan_cli(map_yaml, (1.5, 5.0), (18.0, 5.0), tmp_path / "s.yaml")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"vtube-plan: error: {map_yaml}: ")
    assert message in lines[0]


def test_radii_that_do_not_fit_the_law_are_refused(tmp_path):
    occ = read_map(write_map(tmp_path / "m.yaml", rooms(), RES))
    with pytest.raises(PlanError, match=r"^safety radius 0.5 m and avoidance radius 0.4 m: "
                                        r"need 0 < r_s < r_a$"):
        plan(occ, (1.5, 5.0), (18.0, 5.0), 6, 0.5, 0.4, 0.5)
