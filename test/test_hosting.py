"""Hosting: a process's agents stepped together get exactly what each gets alone."""

import numpy as np
import pytest

from vtube_agent.agent_core import AgentCore
from vtube_agent.hosting import AgentGroup
from vtube_msgs_py.exit_area import make_exit_area
from vtube_msgs_py.settings import AgentSettings
from vtube_msgs_py.tube import Tube

R_S, R_A = 0.3, 0.6
TUBE = Tube([[0.0, 2.4], [6.0, 2.4]], [[0.0, -2.4], [6.0, -2.4]])
EXIT = make_exit_area(TUBE, [[6.0, 2.4], [6.0, -2.4], [10.0, -2.4], [10.0, 2.4]],
                      safety_radius=R_S, avoidance_radius=R_A)
# One neighbour_speed for all, or (None) each agent's own max_speed: either way the agents
# of a host share one tracker, and each applies its own to the tracks that go stale.
TOLD = AgentSettings(response_time=0.1, latency_bound=0.02, neighbour_speed=1.2)
OWN_SPEEDS = AgentSettings(response_time=0.1, latency_bound=0.02)


def cores(n, speeds, exit_area, told=TOLD):
    out = [AgentCore(f"agent_{k}", speeds[k], R_S, R_A, told, own_key=f"/agent_{k}/pose")
           for k in range(n)]
    for c in out:
        c.set_tube(TUBE, exit_area)
    return out


@pytest.mark.parametrize("told", [TOLD, OWN_SPEEDS], ids=["one_speed", "own_speeds"])
@pytest.mark.parametrize("instants", ["one", "own"])
@pytest.mark.parametrize("exit_area", [None, EXIT], ids=["fly_on", "park"])
def test_a_hosted_agent_gets_what_it_gets_alone(exit_area, instants, told):
    """Twelve agents in a 4 m wide tube, then past the finishing line, from noisy frames
    with dropout and a stall that makes every neighbour stale: the host's one call per
    period gives each agent the same command, to the bit, as twelve agents each stepped
    alone from the same inputs; at one instant (a host's period), or each at its own (the
    batch simulator's agents between two deliveries); told one neighbour speed, or each
    its own max speed (twelve speeds, one tracker)."""
    rng = np.random.default_rng(3)
    n = 12
    pos = np.array([[0.5 + 0.7 * (k // 4), -1.2 + 0.8 * (k % 4)] for k in range(n)])
    speeds = rng.uniform(0.6, 1.2, n)
    hosted = cores(n, speeds, exit_area, told)
    group = AgentGroup(hosted)
    alone = [AgentGroup([c]) for c in cores(n, speeds, exit_area, told)]
    assert len({id(group.tracker(c)) for c in hosted}) == 1  # one tracker for the host
    period, steps, guarded, parking = 0.02, 0, 0, 0
    phase = rng.uniform(0.0, period, n) if instants == "own" else np.zeros(n)
    for k in range(600):
        t = k * period
        seen = rng.random(n) > 0.1
        frame = pos + rng.normal(0.0, 0.005, pos.shape)
        if 300 <= k < 312:  # a stall: no poses for 0.24 s, neighbours go stale
            seen[:] = False
        for i in np.flatnonzero(seen):
            hosted[i].on_own_pose(frame[i], 0.0, "world", 0.02, t)
            alone[i].cores[0].on_own_pose(frame[i], 0.0, "world", 0.02, t)
        group.on_pose_frame(frame[seen], "world", 0.02, t)
        for single in alone:
            single.on_pose_frame(frame[seen], "world", 0.02, t)
        together = group.step(t + phase) if instants == "own" else group.step(t)
        each = [single.step(t + phase[a])[0] for a, single in enumerate(alone)]
        for a, b in zip(together, each, strict=True):
            assert np.array_equal(a.velocity, b.velocity), (k, a.message, b.message)
            assert (a.state, a.neighbours, a.level) == (b.state, b.neighbours, b.level)
            assert (a.reason, a.notes) == (b.reason, b.notes)
        if k == 311:
            stale = group.tracker(group.cores[0]).views([t])
            assert stale.uncertainty[0, stale.fresh[0]].min() > 0.1  # grown (1.2 m/s x)
        commands = np.array([s.velocity for s in together])
        pos = pos + period * commands
        steps += sum(s.state == "flying" for s in together)
        guarded += sum(s.guarded > 0 for s in together)
        parking += sum(s.state in ("parking", "parked") for s in together)
    assert steps > 1000 and guarded > 0  # they flew, and the guard had work
    assert (parking > 0) == (exit_area is not None)


def test_keyed_neighbours_leave_out_the_agents_own_topic():
    """From one PoseStamped topic per body a host tracks every topic once; each agent
    leaves out its own."""
    hosted = cores(2, [1.0, 1.0], None)
    group = AgentGroup(hosted)
    for k, c in enumerate(hosted):
        c.on_own_pose([2.0 + 0.8 * k, 0.0], 0.0, "world", 0.0, 0.0)
    for key, p in (("/agent_0/pose", [2.0, 0.0]), ("/agent_1/pose", [2.8, 0.0]),
                   ("/other/pose", [2.0, 1.2])):
        group.on_neighbour_pose(key, p, "world", 0.0, 0.0)
    assert len(group.tracker(hosted[0])) == 3
    steps = group.step(0.0)
    assert [s.neighbours for s in steps] == [2, 2]


def test_a_host_refuses_two_agents_of_one_name():
    with pytest.raises(ValueError, match="agent_0 twice"):
        AgentGroup(cores(1, [1.0], None) * 2)
