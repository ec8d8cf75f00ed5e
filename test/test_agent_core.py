"""The agent's failsafes, estimates and output, without ROS."""

import math

import numpy as np
import pytest

from vtube_agent import flight_log
from vtube_agent.agent_core import REJECT_MEMORY, AgentCore
from vtube_agent.flight_log import FlightLog
from vtube_agent.guard import Guard
from vtube_agent.hosting import AgentGroup
from vtube_agent.laws import make_law, velocity_command
from vtube_agent.loop_timing import PERIOD_WINDOW
from vtube_agent.own_model import OwnModel
from vtube_agent.status import ERROR, OK, WARN, Reason
from vtube_agent.tracker import NeighbourTracker
from vtube_msgs_py.scenario import load_scenario
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.tube import Tube

TUBE = Tube([[0, 2], [10, 2]], [[0, -2], [10, -2]])
LAW = make_law("modified", TUBE, 0.3, 0.6)


_HOSTS: dict = {}


def host(c: AgentCore) -> AgentGroup:
    """The host of one agent, as ``vtube-agent`` runs it (one per core, kept)."""
    if id(c) not in _HOSTS:
        _HOSTS[id(c)] = (c, AgentGroup([c]))
    return _HOSTS[id(c)][1]


def step(c: AgentCore, now: float):
    """One step of a lone agent at ``now`` [s]."""
    return host(c).step(now)[0]


def core(max_speed=1.0, **told):
    c = AgentCore("agent_0", max_speed, 0.3, 0.6, AgentSettings(**told))
    c.set_tube(TUBE)
    return c


def test_hovers_until_it_has_a_tube_and_a_pose():
    c = AgentCore("agent_0", 1.0, 0.3, 0.6)
    s = step(c, 0.0)
    assert s.level == WARN and s.reason is Reason.NO_TUBE and not s.velocity.any()
    c.set_tube(TUBE)
    s = step(c, 0.0)
    assert s.level == WARN and s.reason is Reason.NO_OWN_POSE and not s.velocity.any()
    c.on_own_pose([1.0, 0.0], 0.0, "world", age=0.02, received=1.0)
    s = step(c, 1.1)
    assert s.level == OK and s.pose_age == pytest.approx(0.12) and s.state == "flying"
    np.testing.assert_allclose(s.velocity, [1.0, 0.0], atol=1e-12)


def test_stale_own_pose_means_hover():
    c = core(pose_timeout=0.5)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=10.0)
    assert step(c, 10.4).velocity.any()
    s = step(c, 10.6)
    assert not s.velocity.any() and s.level == WARN and s.reason is Reason.POSE_OLD
    assert s.facts["age"] == pytest.approx(0.6) and s.facts["timeout"] == 0.5
    assert s.message == "hovering: own pose is 0.600 s old (pose_timeout 0.5 s)"


def test_stale_neighbours_are_dropped_and_self_is_excluded():
    c = core(neighbour_timeout=0.5, guard=False)  # the law's own command: test_guard.py
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=0.0)
    # The array holds the agent itself (within r_s of its own pose) and one neighbour.
    host(c).on_pose_frame([[5.01, 0.0], [5.0 + 0.7, 0.1]], "world", 0.0, received=0.0)
    host(c).on_neighbour_pose("/other/pose", [4.4, 0.0], "world", 0.0, received=0.3)
    # Every entry is tracked, the agent's own too; its own is never its neighbour.
    np.testing.assert_allclose(host(c).tracker(c).estimates(0.4).position,
                               [[5.01, 0.0], [5.7, 0.1], [4.4, 0.0]])
    s = step(c, 0.4)
    expected = velocity_command(LAW, [5.0, 0.0], 1.0, [[5.7, 0.1], [4.4, 0.0]])
    np.testing.assert_array_equal(s.velocity, expected)
    assert s.neighbours == 2
    for t, left in ((0.6, [[4.4, 0.0]]), (0.9, np.zeros((0, 2)))):
        c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=t)
        s = step(c, t)
        assert s.neighbours == len(left)
        np.testing.assert_array_equal(s.velocity, velocity_command(LAW, [5.0, 0.0], 1.0,
                                                                   left))


def test_the_step_guards_the_laws_command_for_the_vehicles_hold():
    """The command is the law's on the lead points, guarded for the longer of the control
    period and command_timeout (how long the vehicle may hold it)."""
    c = core(command_timeout=0.2)
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=0.0)
    host(c).on_pose_frame([[5.0, 0.0], [5.95, 0.0]], "world", 0.0, received=0.0)
    c.reports_gap = True
    s = step(c, 0.0)
    law = velocity_command(LAW, [5.0, 0.0], 1.0, [[5.95, 0.0]])
    guarded = Guard(TUBE.leg_segments, 0.3).apply(law[None], [[5.0, 0.0], [5.95, 0.0]],
                                                   horizon=0.2)[0]
    np.testing.assert_allclose(s.velocity, guarded)
    # Beyond r_a + r_s the law flies on at 1 m/s; the gap is 0.95 - 0.6 = 0.35 m: at most
    # half of it in the 0.2 s hold.
    assert law[0] == pytest.approx(1.0)
    assert s.velocity[0] == pytest.approx(0.35 / (2 * 0.2))
    assert s.guarded == pytest.approx(np.hypot(*(law - guarded)))
    # What the agent believed, for its flight log: its estimate, the horizon and the gap.
    np.testing.assert_allclose(s.estimate, [5.0, 0.0])
    assert s.uncertainty == 0.0 and s.horizon == pytest.approx(0.2)
    assert s.gap == pytest.approx(0.35)


def test_the_smallest_gap_is_to_the_nearest_neighbour_less_both_uncertainties():
    c = core(command_timeout=0.2, guard=False)
    c.reports_gap = True
    # Own poses scattered about 5.0: an uncertainty; two neighbours, the nearer 0.9 m away.
    for k, x in enumerate((4.99, 5.01, 4.99, 5.01)):
        c.on_own_pose([x, 0.0], 0.0, "world", 0.0, received=0.001 * k)
    host(c).on_pose_frame([[5.0, 0.0], [5.9, 0.0], [5.0, 1.2]], "world", 0.0, received=0.003)
    s = step(c, 0.003)
    assert s.uncertainty > 0.0 and s.horizon == 0.0  # not guarded: no horizon
    assert s.neighbours == 2
    d = np.hypot(5.9 - s.estimate[0], s.estimate[1])
    assert s.gap == pytest.approx(d - 0.6 - s.uncertainty, abs=1e-9)
    alone = core()
    alone.reports_gap = True
    alone.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=0.0)
    host(alone).on_pose_frame([[5.0, 0.0]], "world", 0.0, received=0.0)
    assert step(alone, 0.0).gap == math.inf
    alone.reports_gap = False  # not asked for: not computed
    assert math.isnan(step(alone, 0.02).gap)


def test_frames_before_the_own_pose_never_make_it_its_own_neighbour():
    """Live, /vtube/poses can arrive before the agent's first own pose. Its own entry is
    tracked like any other, and at each step the track nearest its own position within
    r_s is itself: a track of itself would repel it from its own position."""
    c = core(guard=False)
    host(c).on_pose_frame([[5.0, 0.0], [5.7, 0.0]], "world", 0.0, received=0.0)
    assert len(host(c).tracker(c)) == 2
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=0.01)
    host(c).on_pose_frame([[5.0, 0.0], [5.7, 0.0]], "world", 0.0, received=0.01)
    s = step(c, 0.01)
    assert s.neighbours == 1
    np.testing.assert_array_equal(s.velocity, velocity_command(LAW, [5.0, 0.0], 1.0,
                                                               [[5.7, 0.0]]))


def test_non_finite_and_foreign_frame_poses_are_ignored_and_reported():
    c = core()
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
    c.on_own_pose([np.nan, 0.0], 0.0, "world", 0.0, received=0.1)
    c.on_own_pose([3.0, 0.0], 0.0, "map", 0.0, received=0.2)
    host(c).on_neighbour_pose("/x/pose", [np.inf, 0.0], "world", 0.0, received=0.2)
    assert c.rejected == 3
    np.testing.assert_allclose(c.own.estimate(0.2).position, [1.0, 0.0])
    s = step(c, 0.3)
    assert s.level == WARN and s.velocity.any()
    assert s.noted(Reason.IGNORED_INPUT) and "non-finite" in s.notes[-1][1]["what"]
    host(c).on_pose_frame([[2.0, 0.0], [np.nan, 1.0]], "world", 0.0, received=0.3)
    assert len(host(c).tracker(c)) == 1 and c.rejected == 4
    # The warning fades REJECT_MEMORY after the last rejected input (the agent hovers once
    # its pose is stale, so a pose where it stopped is believed).
    step(c, 0.6)
    c.on_own_pose([1.2, 0.0], 0.0, "world", 0.0, received=0.2 + REJECT_MEMORY)
    assert step(c, 0.2 + REJECT_MEMORY).level == WARN
    assert step(c, 0.4 + REJECT_MEMORY).level == OK


def test_far_outside_the_tube_hovers_with_an_error():
    c = core()
    c.on_own_pose([5.0, 2.7], 0.0, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert s.level == ERROR and not s.velocity.any() and s.reason is Reason.TOO_FAR_OUTSIDE
    assert s.facts["beyond"] == pytest.approx(0.7) and s.state == "error"
    assert "0.700 m beyond its boundary (recover_distance" in s.message


def test_just_outside_the_tube_flies_back_in():
    c = core()
    c.on_own_pose([5.0, 2.2], 0.0, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert s.level == WARN and s.reason is Reason.OUTSIDE
    assert s.velocity[1] < -0.5, "the keeping term points back inside"


def test_pushed_behind_the_start_line_is_not_a_trap():
    """The stall found under load: in the lab scenario agent_2 starts at (-2.3, 0.3), was
    pushed by agent_0 (not started yet) to (-2.532, 0.3), just behind the start line at
    x = -2.5, and hovered there for good. Behind the start line between the legs of Q_1 it
    must fly in."""
    lab = load_scenario("config/paper_lab.yaml")
    c = AgentCore("agent_2", 0.4, lab.safety_radius, lab.avoidance_radius)
    c.set_tube(lab.tube)
    c.on_own_pose([-2.532, 0.3], 0.0, "world", 0.0, received=0.0)
    host(c).on_pose_frame([[-2.532, 0.3], *lab.positions[[0, 1, 3]]], "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert s.level == OK and s.reason is Reason.BEHIND_START
    assert s.velocity[0] > 0.1, "it flies forward, into the tube"


def test_a_tube_too_narrow_for_the_agent_is_refused_and_the_last_kept():
    c = core()
    narrow = Tube([[0, 0.25], [10, 0.25]], [[0, -0.25], [10, -0.25]])  # half-width < r_s
    assert c.set_tube(narrow) is False
    assert c.tube == TUBE
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert s.level == WARN and s.reason is Reason.FLYING and s.noted(Reason.TUBE_REFUSED)
    assert "refused a tube too narrow for r_s = 0.3 m" in s.message
    assert "Theorem 2 (iii)" in s.message or "revised safety radius" in s.message


def test_a_single_jump_of_the_own_pose_is_ignored():
    c = core()
    for k in range(10):
        c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.01 * k)
    c.on_own_pose([3.0, 0.0], 0.0, "world", 0.0, received=0.1)  # a 2 m jump
    s = step(c, 0.1)
    assert s.noted(Reason.SUSPECT) and s.level == WARN
    np.testing.assert_allclose(c.own.estimate(0.1).position, [1.0, 0.0])
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.11)
    assert not step(c, 0.11).noted(Reason.SUSPECT)


def test_a_jump_that_stays_is_believed_after_jump_confirm():
    c = core(jump_confirm=0.2)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
    for k in range(1, 30):  # bodies swapped: the pose now reads 1.5 m away, and stays
        c.on_own_pose([1.0, 1.5], 0.0, "world", 0.0, received=0.01 * k)
        if k * 0.01 < 0.2:
            np.testing.assert_allclose(c.own.estimate(0.01 * k).position, [1.0, 0.0])
    np.testing.assert_allclose(c.own.estimate(0.3).position, [1.0, 1.5])
    assert step(c, 0.3).noted(Reason.OWN_JUMP) and c.own.jumps == 1


def test_stamps_from_the_future_are_reported_and_timed_by_arrival():
    c = core(latency_bound=0.02)
    c.on_own_pose([1.0, 0.0], 0.0, "world", age=-3.0, received=5.0)  # clock 3 s ahead
    assert c.own.last_capture == pytest.approx(4.98)
    s = step(c, 5.0)
    assert s.velocity.any(), "not stale: timed by arrival"
    assert s.noted(Reason.CLOCK_AHEAD) and s.notes[-1][1]["age"] == pytest.approx(3.0)
    assert "3.000 s in the future" in s.message and "clocks not synchronised" in s.message


def test_the_own_model_knows_the_lag_and_leads_by_its_velocity():
    c = core(response_time=0.25, pose_timeout=2.0)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
    for k in range(50):
        step(c, 0.02 * k)
    est = c.own.estimate(1.0)
    # Commanded 1 m/s along x from t = 0 through a 0.25 s lag: v = 1 - exp(-t / T).
    np.testing.assert_allclose(est.velocity, [1.0 - math.exp(-1.0 / 0.25), 0.0], atol=1e-9)
    x = 1.0 + 1.0 - 0.25 * (1.0 - math.exp(-1.0 / 0.25))
    np.testing.assert_allclose(est.position, [x, 0.0], atol=1e-9)
    np.testing.assert_allclose(est.lead, est.position + 0.25 * est.velocity)


@pytest.mark.parametrize("response_time", [0.0, 0.25])
def test_a_command_published_late_acts_from_when_it_left(response_time):
    """A loaded host publishes a command some time after the tick it was computed for: the
    own model has the vehicle follow the previous command until it left (the node tells it
    with ``AgentCore.sent``), exactly as if it had been commanded then."""
    late, on_time, told = (OwnModel(response_time, 0.3, 0.3, command_timeout=0.2)
                           for _ in range(3))
    for m in (late, on_time, told):
        m.command(0.0, [1.0, 0.0])
    late.command(0.1, [0.0, 1.0])
    late.sent(0.16)  # computed for 0.1 s, published at 0.16 s
    on_time.command(0.1, [0.0, 1.0])
    told.command(0.16, [0.0, 1.0])
    late.sent(0.15)  # not later than it already acts: nothing changes
    for t in (0.12, 0.16, 0.3, 0.5):
        for got, want in zip(late.displacement(t), told.displacement(t), strict=True):
            np.testing.assert_array_equal(got, want)
    # Until it left, the previous command: 6 cm further along x at 1 m/s when T = 0.
    dx = late.displacement(0.3)[0][0] - on_time.displacement(0.3)[0][0]
    assert dx > 0.0 and (response_time > 0.0 or math.isclose(dx, 0.06))
    # Through the core: the step's command, then the moment it left.
    c = core(response_time=response_time)
    c.on_own_pose([0.0, 0.0], 0.0, "world", 0.0, received=0.0)
    step(c, 0.1)
    moved = c.own.estimate(0.3).position
    c.sent(0.15)
    assert not np.array_equal(c.own.estimate(0.3).position, moved)


def test_commands_that_leave_late_lengthen_the_guards_horizon():
    """A saturated host steps every 0.15 s and publishes each command 0.1 s after its step.
    The vehicle holds a command until command_timeout after it arrived, so it may act until
    0.1 s later than the step assumed: the guard's horizon grows by how late commands left
    (their 99th percentile), and the agent nears a neighbour ahead that much more slowly."""
    cores = {lag: AgentCore("agent_0", 1.0, 0.3, 0.6, AgentSettings(command_timeout=0.2),
                            control_period=0.15) for lag in (0.0, 0.1)}
    for lag, c in cores.items():
        c.set_tube(TUBE)
        for k in range(20):  # at 1 m/s from when the first command left
            t = 0.15 * k
            c.on_own_pose([2.0 + max(0.0, t - lag), 0.0], 0.0, "world", 0.0, received=t)
            step(c, t)
            c.sent(t + lag)
    assert cores[0.0].guard_horizon == pytest.approx(0.2)  # command_timeout, > 0.15 s
    assert cores[0.1].guard_horizon == pytest.approx(0.3)
    t = 3.0
    for lag, c in cores.items():
        c.on_own_pose([2.0 + t - lag, 0.0], 0.0, "world", 0.0, received=t)
        own = c.own.estimate(t).position
        np.testing.assert_allclose(own, [2.0 + t - lag, 0.0], atol=1e-9)
        ahead = own + [0.95, 0.0]
        host(c).on_pose_frame([own, ahead], "world", 0.0, received=t)
        law = velocity_command(LAW, own, 1.0, [ahead])
        guarded = Guard(TUBE.leg_segments, 0.3).apply(law[None], [own, ahead],
                                                       horizon=c.guard_horizon)[0]
        np.testing.assert_allclose(step(c, t).velocity, guarded)
        # Half of the 0.35 m gap over the horizon: 0.875 m/s prompt, 0.58 m/s late.
        assert guarded[0] == pytest.approx(0.35 / (2 * c.guard_horizon))


def test_a_host_that_starts_to_starve_lengthens_the_guards_horizon_at_once():
    """The percentiles of the periods and of the publication delays lag behind a host that
    starts to starve (at go every agent starts computing): the last period and the last
    delay count at once."""
    c = core(command_timeout=0.2)
    for k in range(30):
        c.on_own_pose([2.0, 0.0], 0.0, "world", 0.0, received=0.02 * k)
        step(c, 0.02 * k)
        c.sent(0.02 * k)
    assert c.guard_horizon == pytest.approx(0.2)
    step(c, 0.58 + 0.5)  # half a second since the last step
    assert c.guard_horizon == pytest.approx(0.5 + 0.0)
    c.sent(0.58 + 0.5 + 0.15)  # and its command left 0.15 s after it
    assert c.guard_horizon == pytest.approx(0.5 + 0.15)
    assert c.timing.horizon == pytest.approx(0.02)  # the 99th percentile: not yet


def test_told_a_command_latency_the_agent_plans_for_when_its_vehicle_acts():
    """``command_latency``: the vehicle acts on a command that long after it is sent. The
    own model starts each command then, and the step plans with its own estimate and its
    neighbours' carried to that moment: with the latency 0.2 s, a neighbour flying at it
    is 0.2 s nearer, so the step at 0 is the step at 0.2 of an agent told nothing."""
    told, untold, untold_now = core(command_latency=0.2), core(), core()
    for c in (told, untold, untold_now):
        c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
        for k in range(12):  # a neighbour at 1 m/s along -x, straight at the agent
            t = k / 120
            host(c).on_pose_frame([[1.0, 0.0], [2.1 - 1.0 * t, 0.0]], "world", 0.0, received=t)
    t = 11 / 120
    st = step(told, t)
    # Until t + 0.2 the vehicle still follows what it had (nothing): it has not moved.
    np.testing.assert_array_equal(told.own.estimate(t + 0.2).position, [1.0, 0.0])
    moved = told.own.estimate(t + 0.3).position - [1.0, 0.0]
    np.testing.assert_allclose(moved, 0.1 * st.velocity, atol=1e-12)
    # Planned 0.2 s ahead: the command of an agent told nothing, stepped 0.2 s later.
    np.testing.assert_array_equal(st.velocity, step(untold, t + 0.2).velocity)
    now = step(untold_now, t).velocity
    assert np.hypot(*now) > 0.0 and not np.array_equal(st.velocity, now)


def test_neighbours_are_carried_to_now_with_their_velocity():
    c = core(latency_bound=0.03)
    c.on_own_pose([1.0, 0.0], 0.0, "world", 0.0, received=0.0)
    for k in range(12):  # a neighbour at 2 m/s along y, frames 30 ms old on arrival
        t = k / 120
        host(c).on_pose_frame([[1.0, 0.0], [3.0, -1.0 + 2.0 * t]], "world", 0.03,
                              received=t + 0.03)
    est = host(c).tracker(c).estimates(0.2)
    theirs = host(c).neighbour_mask(c, c.own.estimate(0.2).position, 0.2)
    assert theirs.tolist() == [False, True]  # the first track is the agent itself
    np.testing.assert_allclose(est.velocity[theirs], [[0.0, 2.0]], atol=1e-9)
    np.testing.assert_allclose(est.position[theirs], [[3.0, -1.0 + 2.0 * 0.2]], atol=1e-9)


@pytest.mark.parametrize("response_time", [0.0, 0.25])
def test_a_neighbour_seen_late_grows_uncertain_as_far_as_it_could_fly(response_time):
    """A neighbour's newest pose older than the declared latency by ``s`` (a starved
    process takes its frames late, or they arrive late, or frames are missed): since the
    latency ran out it may have changed its velocity by up to the agent's own v_m plus its
    fitted speed, and through its lag ``T`` flown off its line by that times
    ``s - T (1 - exp(-s / T))``; its uncertainty says so. Within the latency it is exactly
    the line's."""
    c = core(max_speed=1.0, latency_bound=0.03, response_time=response_time)
    mine = host(c).tracker(c)
    line = NeighbourTracker(mine.gate, mine.timeout, mine.response_time)
    for k in range(12):  # 2 m/s along y, frames 30 ms old on arrival
        t = k / 120
        frame = [[1.0, 0.0], [3.0, -1.0 + 2.0 * t]]
        host(c).on_pose_frame(frame, "world", 0.03, received=t + 0.03)
        line.observe_frame((t + 0.03) - 0.03, np.array(frame))  # the capture, as the core
    newest = 11 / 120
    ages = [0.02, 0.3]  # past the latency
    times = [newest + 0.025] + [newest + 0.03 + a for a in ages]
    views, plain = host(c).tracker(c).views(times), line.views(times)
    assert views.uncertainty[0].tobytes() == plain.uncertainty[0].tobytes()
    speed = 1.0 + np.hypot(*views.velocity.T)
    for row, a in enumerate(ages, start=1):
        off = a if response_time == 0 else a - response_time * (1 - math.exp(-a / response_time))
        np.testing.assert_allclose(views.uncertainty[row], plain.uncertainty[row] + speed * off,
                                   rtol=1e-9)
    if response_time == 0:
        assert views.uncertainty[2, 1] > 0.9  # (1 + 2 m/s) x 0.3 s
    else:  # through the lag: 20 ms late, 2.3 mm (not 60 mm); 0.3 s late, 0.38 m (not 0.9)
        assert 0.002 < views.uncertainty[1, 1] - plain.uncertainty[1, 1] < 0.0025
        assert 0.37 < views.uncertainty[2, 1] - plain.uncertainty[2, 1] < 0.38
    np.testing.assert_array_equal(views.position, plain.position)  # the line is the same


def test_arrival_flies_on_then_hovers_at_exit_distance():
    c = core(exit_distance=1.0)
    c.on_own_pose([10.2, 0.0], 0.0, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert s.level == OK and s.reason is Reason.LEAVING and s.state == "arrived"
    np.testing.assert_allclose(s.velocity, [1.0, 0.0])
    c = core(exit_distance=1.0)
    c.on_own_pose([11.5, 0.0], 0.0, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    assert not s.velocity.any() and s.reason is Reason.PAST_FINISH
    assert s.facts["past"] == pytest.approx(1.5)


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.0])
def test_body_mode_rotates_scales_and_clips(yaw):
    c = core(cmd_mode="body", body_scale=0.5)
    c.on_own_pose([1.0, 0.0], yaw, "world", 0.0, received=0.0)
    s = step(c, 0.0)
    np.testing.assert_allclose(s.velocity, [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.output, 0.5 * np.array([math.cos(yaw), -math.sin(yaw)]),
                               atol=1e-12)
    big = core(cmd_mode="body", body_scale=5.0)
    big.on_own_pose([1.0, 0.0], yaw, "world", 0.0, received=0.0)
    assert np.all(np.abs(step(big, 0.0).output) <= 1.0)


@pytest.mark.parametrize("kw, message", [
    ({"pose_timeout": -1.0}, "agents.pose_timeout: must be finite and > 0"),
    ({"cmd_mode": "ned"}, "agents.cmd_mode: must be one of"),
    ({"exit_distance": -1.0}, "agents.exit_distance"),
    ({"response_time": float("nan")}, "agents.response_time: must be finite"),
])
def test_settings_validation(kw, message):
    with pytest.raises(ValueError, match=message):
        AgentSettings(**kw)


def test_core_validation():
    with pytest.raises(ValueError, match="max_speed: must be finite and > 0"):
        AgentCore("a", 0.0, 0.3, 0.6)
    with pytest.raises(ValueError, match="must be greater than safety_radius"):
        AgentCore("a", 1.0, 0.6, 0.3)
    with pytest.raises(ValueError, match="controller: unknown key 'gain'"):
        AgentCore("a", 1.0, 0.3, 0.6, law_settings={"gain": 2.0})


def test_a_host_that_falls_behind_slows_its_agent_down():
    """Periods far longer than nominal for long (an overloaded host): the speed limit
    shrinks with the measured period, so that the distance flown per period stays bounded,
    and the status says why. A passing stall (under a tenth of the periods) does not slow
    it."""
    c = core(max_speed=1.0, guard=False, jump_threshold=10.0)  # control_period 0.02 s
    t, short = 0.0, PERIOD_WINDOW + 10
    for k in range(short + PERIOD_WINDOW):
        c.on_own_pose([2.0 + 0.002 * k, 0.0], 0.0, "world", 0.0, received=t)
        s = step(c, t)
        if k in (short - 1, short + PERIOD_WINDOW // 20):  # before; a 20th of the window
            assert s.level == OK and np.hypot(*s.velocity) == pytest.approx(1.0)
        t += 0.02 if k < short - 1 else 0.1  # then five times the nominal period
    assert c.timing.typical == pytest.approx(0.1) and c.timing.horizon == pytest.approx(0.1)
    assert s.state == "flying" and np.hypot(*s.velocity) == pytest.approx(2 * 0.02 / 0.1)
    assert s.level == WARN and s.noted(Reason.SLOWED)
    assert "slowed to 0.40 m/s" in s.message


def test_a_flight_log_keeps_the_last_steps_in_order_and_round_trips(tmp_path):
    c = core()
    c.reports_gap = True
    c.on_own_pose([5.0, 0.0], 0.0, "world", 0.0, received=0.0)
    host(c).on_pose_frame([[5.0, 0.0], [5.95, 0.0]], "world", 0.0, received=0.0)
    st = step(c, 0.0)
    log = FlightLog(tmp_path / "logs" / "a.npz", "agent_0")
    for k in range(flight_log.ROWS + 5):  # wraps round
        log.add(0.02 * k, st)
    rows = log.rows()
    assert rows.shape == (flight_log.ROWS, len(flight_log.COLUMNS))
    np.testing.assert_allclose(rows[:, 0], 0.02 * np.arange(5, flight_log.ROWS + 5))
    back = flight_log.load(log.save())
    assert back["name"] == "agent_0" and abs(back["clock_offset"]) > 1.0
    np.testing.assert_array_equal(back["t"], rows[:, 0])
    assert back["gap"][-1] == pytest.approx(st.gap) and back["neighbours"][-1] == 1
    assert back["vx"][-1] == st.velocity[0] and back["period"][-1] == pytest.approx(0.02)
    assert not (tmp_path / "logs" / "a.npz.partial").exists()
