"""Fault-free liveness of the default law on generated tubes (vtube_sim.shapes): going round
what does not move never jams a flow that only is slow or dense (vtube_agent.detour's
held-up rule), in the harshest campaign loop. The benchmark with every shape, size and
loop is test/bench/bench_liveness.py."""

from dataclasses import replace

import pytest

from vtube_msgs_py.scenario import scenario_from_dict
from vtube_sim.batch import simulate
from vtube_sim.campaign import HARSHEST, LOOPS, _told
from vtube_sim.shapes import SHAPES, SIZES, u_turn


def _fly(tmp_path, name: str, data: dict, loop: str = HARSHEST) -> dict:
    scenario = scenario_from_dict(data, source=name)
    scenario = replace(scenario, agent=replace(scenario.agent, **_told(LOOPS[loop])))
    return simulate(scenario, tmp_path / name, progress=False,
                    loop=replace(scenario.sim, **LOOPS[loop]), figures=False)


@pytest.mark.slow
def test_a_u_turn_in_the_harshest_loop_is_flown_as_without_the_held_up_rule(tmp_path):
    # A U-turn: the leg back lies behind the first section's line. Twelve agents came
    # through the bend in a dense flow; none is stopped, so the rule never acts: the same
    # flight as with it off, every agent parked.
    data = u_turn(m=12, leg=8.0)
    on = _fly(tmp_path, "on", data)
    off_data = {**data, "agents": {**data["agents"], "held_up_after": 0.0}}
    off = _fly(tmp_path, "off", off_data)
    assert on["never_arrived"] == {} and on["parked"] == 12
    assert on["flight_pair_violation_samples"] == on["flight_boundary_violation_samples"] == 0
    assert on["completion_time"] == off["completion_time"]
    assert on["rest_time"] == off["rest_time"]
    assert on["flight_min_pair_distance"] == off["flight_min_pair_distance"]


@pytest.mark.parametrize("shape", sorted(SHAPES))
def test_every_generated_shape_at_every_size_is_a_scenario_its_agents_can_fly(shape):
    for m in SIZES[shape]:
        scenario = scenario_from_dict(SHAPES[shape](m=m), source=f"{shape}-{m}")
        assert scenario.n_agents == m and len(scenario.exit_area.slots) >= m
        assert scenario.tube.contains(scenario.positions).all()
