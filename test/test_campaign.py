"""vtube-campaign's and vtube-bench's command lines: a subset of loops, hosting, laws
side by side, bad input."""

import json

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
