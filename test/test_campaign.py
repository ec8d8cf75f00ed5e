"""vtube-campaign's and vtube-bench's command lines: a subset of loops, hosting, laws
side by side, bad input."""

import json

import pytest

from vtube_sim.campaign import main


def test_a_campaign_without_the_ideal_loop_says_so_and_hosts_agents(tmp_path, capsys):
    out = tmp_path / "camp"
    code = main(["--scenarios", "paper_lab", "--loops", "50 Hz", "--mismatch", "none",
                 "--jobs", "1", "--agents-per-process", "4", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "no ideal loop to compare completion with" in text
    cells = json.loads((out / "campaign.json").read_text())["cells"]
    assert [c["sim"]["agents_per_process"] for c in cells] == [4]
    assert cells[0]["pair_violation_samples"] == 0 and cells[0]["passed"] == 4


def test_bad_hosting_is_one_line(tmp_path, capsys):
    code = main(["--scenarios", "paper_lab", "--agents-per-process", "0",
                 "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == ["vtube-campaign: error: --agents-per-process: must be >= 1, "
                                 "got 0"]


@pytest.mark.slow
def test_laws_side_by_side(tmp_path, capsys):
    out = tmp_path / "camp"
    code = main(["--scenarios", "paper_lab", "--loops", "ideal", "50 Hz", "--mismatch",
                 "none", "--jobs", "1", "--laws", "modified", "vtube", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    cells = json.loads((out / "campaign.json").read_text())["cells"]
    assert [(c["law"], c["loop"]) for c in cells] == [
        ("modified", "ideal"), ("modified", "50 Hz"), ("vtube", "ideal"), ("vtube", "50 Hz")]
    paper_ideal = cells[0]["completion_time"]
    assert cells[3]["paper_ratio"] == cells[3]["completion_time"] / paper_ideal
    assert cells[3]["completion_ratio"] == cells[3]["completion_time"] / \
        cells[2]["completion_time"]
    assert "\nmodified:\n" in text and "\nvtube:\n" in text
    assert "vtube against modified: slower in " in text


def test_an_unknown_law_is_one_line(tmp_path, capsys):
    code = main(["--scenarios", "paper_lab", "--laws", "fastest", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "'fastest'" in err[0] and "controller.law" in err[0]


@pytest.mark.slow
def test_bench_flies_the_laws_in_the_ideal_and_the_harshest_loop(tmp_path, capsys):
    from vtube_sim.bench import main as bench

    assert bench(["--scenarios", "paper_lab", "--controllers", "modified", "vtube",
                  "--loops", "ideal", "harshest", "--out", str(tmp_path)]) == 0
    runs = json.loads((tmp_path / "bench.json").read_text())["runs"]
    assert [(r["loop"], r["controller"]) for r in runs] == [
        ("ideal", "modified"), ("ideal", "vtube"), ("harshest", "modified"),
        ("harshest", "vtube")]
    for r in runs:
        assert r["pair_violation_samples"] == 0 and r["never_passed"] == 0
        assert r["compute_per_agent_step_median"] > 0


@pytest.mark.slow
def test_the_bench_flies_each_scenario_from_several_starts_and_averages_them(tmp_path,
                                                                             capsys):
    from vtube_sim.bench import main as bench

    assert bench(["--scenarios", "lab_park", "--controllers", "vtube", "orca", "--starts", "2",
                  "--out", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "bench.json").read_text())
    runs, starts = data["runs"], data["over_starts"]
    assert [(r["controller"], r["start"]) for r in runs] == [
        ("vtube", 0), ("vtube", 1), ("orca", 0), ("orca", 1)]
    for row, mine in zip(starts, (runs[:2], runs[2:]), strict=True):
        done = [r["completion_time"] for r in mine]
        assert row["starts"] == 2 and row["completion_mean"] == sum(done) / 2
        assert row["completion_min"] == min(done) and row["completion_max"] == max(done)
        assert row["min_pair_distance"] == min(r["min_pair_distance"] for r in mine)
    orca = starts[1]
    assert orca["violation_samples"] == 0  # lab_park: ORCA's agents keep clear there
    assert starts[0]["vs_best_baseline"] == starts[0]["completion_mean"] - \
        orca["completion_mean"]
    assert "vs best safe baseline" in capsys.readouterr().out


def test_a_start_moved_out_of_assumption_1_is_one_line(capsys):
    from vtube_sim.bench import main as bench

    # paper_lab's back row starts r_s from the entry: any move may take it closer.
    code = bench(["--scenarios", "paper_lab", "--starts", "3", "--jitter", "0.05"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert err[0].startswith("vtube-bench: error: config/paper_lab.yaml: start ")
    assert "(--jitter 0.05 m)" in err[0] and "(Assumption 1)" in err[0]
