"""softctl reproduce table2.1 and softctl analyze, as a user runs them."""

import json

import pytest

from softctl.cli import main


def test_table2_1_reproduces_the_paper_with_the_corrected_grid(tmp_path, capsys):
    assert main(["reproduce", "table2.1", "--out", str(tmp_path), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "independent: 26.67   paper 26.67" in printed and "coupling: 58.67   paper 58.67" in printed
    rows = {r["scenario"]: r for r in json.loads((tmp_path / "table2.1.json").read_text())["rows"]}
    assert rows["independent"]["mae_1e-3"] == pytest.approx(26.67, abs=0.005)
    assert rows["coupling"]["mae_1e-3"] == pytest.approx(58.67, abs=0.005)
    assert rows["independent"]["mae_1e-3_as_printed_grid"] == pytest.approx(46.67, abs=0.005)
    for name in ("fig2.2.png", "fig2.3.png"):
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"


def test_analyze_writes_the_report_of_a_run(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["run", "--task", "tuning", "--out", str(run), "--no-progress"]) == 0
    assert main(["analyze", str(run), "--out", str(tmp_path / "report")]) == 0
    report = json.loads((tmp_path / "report" / "analysis.json").read_text())
    assert report["controller_stable"] and report["closed_loop"]["stable"]
    assert report["arx"]["from"] == "run" and report["arx"]["fit_percent_free_run"][0] > 90
    assert set(report["identification"]) == {"run", "babbling"}
    assert len(report["implied_model"]["poles"]) == 2
    for name in ("analysis.md", "pole_zero.png", "closed_loop.png", "parameters.png"):
        assert (tmp_path / "report" / name).exists()
    assert "closed loop (AdapJ + ARX) poles" in capsys.readouterr().out


def test_analyze_refuses_a_folder_without_a_run(tmp_path, capsys):
    assert main(["analyze", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "no result.json" in capsys.readouterr().err
