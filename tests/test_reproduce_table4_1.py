"""softctl reproduce table4.1, end to end (about a minute: it trains the RNN on 5000 samples)."""

import json

import pytest

from softctl.cli import main


def test_table4_1_writes_the_comparison(tmp_path, capsys):
    # every controller from held levels (the finger's tuned kinds but MPC's, which is a multisine)
    assert main(["reproduce", "table4.1", "--out", str(tmp_path), "--no-progress", "--babble-kind", "hold"]) == 0
    printed = capsys.readouterr().out
    assert "MAE ± std (mm) paper" in printed and "adapj" in printed and "(babble kind hold)" in printed
    doc = json.loads((tmp_path / "table4.1.json").read_text())
    rows = {r["controller"]: r for r in doc["rows"]}
    paper = {r["controller"]: r for r in doc["paper"]["rows"]}
    names = {"jacobian", "mpc", "rnn", "ifc", "rnn_100", "adapj"}
    assert set(paper) == names and set(rows) == names | {"nmpc", "nmpc-twin"}   # and the model-based reference
    assert rows["nmpc"]["n_fit_samples"] == 0 and rows["nmpc-twin"]["n_fit_samples"] == 5000
    assert rows["nmpc"]["mae_mm"] < rows["adapj"]["mae_mm"]       # knowing the model is worth something
    assert {k: rows[k]["n_params"] for k in names} == {k: paper[k]["n_params"] for k in names}
    assert rows["adapj"]["n_fit_samples"] == rows["rnn_100"]["n_fit_samples"] == 100
    assert rows["rnn"]["n_fit_samples"] == rows["mpc"]["n_fit_samples"] == 5000
    assert rows["adapj"]["mae_mm"] <= 1.0
    assert rows["rnn_100"]["mae_mm"] > rows["rnn"]["mae_mm"]        # the data requirement
    for name in names:
        assert (tmp_path / "runs" / name / "result.json").exists()
    assert (tmp_path / "fig4.1.png").read_bytes()[:4] == b"\x89PNG"
    assert "| sine-steps | adapj |" in (tmp_path / "table4.1.md").read_text()


@pytest.mark.parametrize("name", ["fig4.2", "all"])
def test_babble_kind_is_refused_outside_the_two_tables(tmp_path, capsys, name):
    assert main(["reproduce", name, "--babble-kind", "walk", "--out", str(tmp_path)]) == 2
    assert f"--babble-kind applies to table4.1 and table4.2, not {name}" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())


def test_a_preset_is_refused_where_no_plant_reading_is_run(tmp_path, capsys):
    assert main(["reproduce", "twins", "--preset", "smooth", "--out", str(tmp_path)]) == 2
    assert "twins takes no --preset" in capsys.readouterr().err
