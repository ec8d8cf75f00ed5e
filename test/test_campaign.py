"""vtube-campaign's command line: a subset of loops, hosting, bad input."""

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
