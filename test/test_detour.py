"""Held up: an agent that makes no progress says so and goes round what holds it
(vtube_agent.detour), in the core and in the batch simulator's faults."""

import numpy as np
import pytest

from vtube_agent.detour import START_PATIENCE, HeldUp, detour, stopped_ahead, way_round
from vtube_agent.laws import make_law
from vtube_msgs_py.tube import Tube

TUBE = Tube([[0.0, 4.0], [30.0, 4.0]], [[0.0, -4.0], [30.0, -4.0]])
R_S, R_A = 0.45, 0.9


def _gain():
    return make_law("modified", TUBE, R_S, R_A, {}).pair_gain


def test_held_up_after_its_window_without_progress():
    held = HeldUp(2.0, R_S)
    for k in range(100):  # 1 m/s: never held up
        assert held.observe(0.02 * k, 0.02 * k) is None
    t0 = 2.0
    for k in range(150):  # then stuck at 2 m
        since = held.observe(t0 + 0.02 * k, 2.0)
    # Held from the first instant whose last two seconds brought less than r_s.
    assert since == pytest.approx(t0 + 2.0 - R_S, abs=0.021)
    held.observe(t0 + 3.0, 3.0)  # a metre in a step: moving again
    assert held.since is None
    held.clear()
    assert held.observe(10.0, 3.0) is None  # a new window


def test_a_flow_that_is_only_slow_or_dense_never_holds_an_agent_up():
    held = HeldUp(2.0, R_S)
    for k in range(50):  # flies a metre
        assert held.observe(0.02 * k, 0.02 * k, stopped=False) is None
    # Then no progress at all for 4 s, but nothing ahead is stopped.
    for k in range(50, 250):
        assert held.observe(0.02 * k, 1.0, stopped=False) is None
    # A stopped neighbour ahead at three steps in four (its tracked speed flickers over
    # the threshold now and then): held up by it once it was there at half the window's
    # steps, two thirds of the window after it came.
    for k in range(250, 450):
        since = held.observe(0.02 * k, 1.0, stopped=k % 4 != 0)
    assert since == pytest.approx(5.0 + 2.0 * 2.0 / 3.0, abs=0.05)
    # The way ahead moves again: the detour is handed back within a window.
    for k in range(450, 510):
        since = held.observe(0.02 * k, 1.0, stopped=False)
    assert since is None
    assert held.stopped_speed == pytest.approx(R_S / 2.0)


def test_at_a_packed_start_an_agent_waits_for_the_rows_ahead_before_it_goes_round():
    # Stopped neighbours ahead from the first step, and it has not moved since its flight
    # began: a queue about to flow. It is judged only after START_PATIENCE windows.
    held = HeldUp(2.0, R_S)
    since = [held.observe(0.02 * k, 0.0, stopped=True) for k in range(400)]
    first = next(0.02 * k for k, s in enumerate(since) if s is not None)
    assert first == pytest.approx(START_PATIENCE * 2.0, abs=0.021)
    # Once it has moved, a window is enough: held from when its last two seconds bring
    # less than r_s (it stopped at 1 m, at 1 s).
    held.clear()
    for k in range(50):
        held.observe(0.02 * k, 0.02 * k, stopped=False)
    since = [held.observe(1.0 + 0.02 * k, 1.0, stopped=True) for k in range(200)]
    first = next(1.0 + 0.02 * k for k, s in enumerate(since) if s is not None)
    assert first == pytest.approx(1.0 - R_S + 2.0, abs=0.03)


def test_a_stopped_neighbour_is_one_ahead_within_reach_and_slower_than_the_pace():
    own, forward, reach = np.array([0.0, 0.0]), np.array([1.0, 0.0]), 2.0 * (R_A + R_S)

    def ahead(others, velocities):
        others = np.asarray(others, float).reshape(-1, 2)
        k = len(others)
        return bool(stopped_ahead(np.vstack([own, others]),
                                  np.vstack([[0.0, 0.0], np.reshape(velocities, (-1, 2))]),
                                  np.zeros(k, np.int64), np.arange(1, k + 1), forward[None],
                                  np.array([reach]), np.array([R_S / 2.0]))[0])

    assert ahead([[1.0, 0.2]], [[0.0, 0.0]])
    assert ahead([[1.0, 0.2]], [[0.2, 0.0]])  # below R_S / 2 a second
    assert not ahead([[1.0, 0.2]], [[0.3, 0.0]])  # moving on
    assert ahead([[1.0, 0.2], [2.0, 0.0]], [[0.3, 0.0], [0.0, 0.1]])  # one of two
    assert not ahead([[-1.0, 0.0]], [[0.0, 0.0]])  # behind
    assert not ahead([[reach + 0.1, 0.0]], [[0.0, 0.0]])  # out of reach
    assert not ahead(np.zeros((0, 2)), np.zeros((0, 2)))
    # Every agent of a host in one pass: agent 1 has a stopped neighbour ahead, agent 0
    # none (its only neighbour is behind it).
    lead = np.array([[0.0, 0.0], [3.0, 0.0], [-1.0, 0.0], [4.0, 0.0]])
    velocities = np.zeros((4, 2))
    both = stopped_ahead(lead, velocities, np.array([0, 1]), np.array([2, 3]),
                         np.array([forward, forward]), np.array([reach, reach]),
                         np.array([R_S / 2.0, R_S / 2.0]))
    assert both.tolist() == [False, True]


def _detour(own, others, span=5.4):
    own = np.asarray(own, float)
    way = way_round(own, others, TUBE, R_S, R_A, span)
    return way, detour(own, others, TUBE, R_S, R_A, 1.0, _gain(), way)


def test_the_way_goes_round_a_row_on_the_side_with_room():
    # A stopped row across y = -2.4 .. 0.8 at x = 7.5: room above it (y > 1.7).
    row = np.array([[7.5, -2.4], [7.5, -0.8], [7.5, 0.8]])
    for y in (-0.8, 0.8, 2.4):
        way, (velocity, side) = _detour([6.2, y], row)
        # It ends well past the row, and passes it above, 2 r_s clear of each.
        assert way[-1, 0] > 10.0
        beside = way[np.abs(way[:, 0] - 7.5) < 0.1]
        assert len(beside) and (beside[:, 1] > 0.8 + 2 * R_S).all()
        assert np.linalg.norm(way[:, None] - row[None], axis=2).min() >= 2 * R_S
        assert side == ("ahead" if y == 2.4 else "left")  # the tube's left is +y here
        assert velocity[1] > 0.3 if side == "left" else velocity[0] > 0.5


def test_out_of_a_pocket_the_way_leads_back():
    # Stopped agents close a pocket against the right leg (y = -4) ahead of the agent and
    # above it; the way out is back, round the one above, then over the row.
    stopped = np.array([[7.5, -3.0], [7.5, -1.8], [6.4, -2.3], [7.5, -0.6]])
    way, (velocity, side) = _detour([6.6, -3.45], stopped)
    assert way is not None and way[-1, 0] > 10.0
    assert side == "back" and velocity[0] < 0.0
    assert way[:, 0].min() < 6.4 - 2 * R_S  # round the one above
    assert np.linalg.norm(way[1:, None] - stopped[None], axis=2).min() >= 2 * R_S


def test_no_passage_no_detour():
    wall = np.array([[7.5, y] for y in (-3.2, -1.6, 0.0, 1.6, 3.2)])
    way, (velocity, side) = _detour([6.2, 0.0], wall)
    assert way is None and side == "none" and not velocity.any()
