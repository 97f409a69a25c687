"""The rig's reproductions on the simulated manipulator: Table 4.2 (shrunk) and Fig. 4.4."""

import json

from softctl.reproduce import reproduce_fig4_4, reproduce_table4_2


def test_table4_2_machinery_on_two_workers(tmp_path):
    # the twin's calibration on 5000 samples is minutes here: nmpc-twin's rows come from
    # `softctl reproduce table4.2`, and its calibration is Table 4.1's test's
    outcome = reproduce_table4_2(tmp_path, n_jobs=2, progress=False, trials=(1,),
                                 scenarios=["10Hz", "Robot 3"], rnn_options={"max_epochs": 2},
                                 controllers=["mpc", "rnn", "ifc", "adapj", "nmpc"])
    doc = json.loads((tmp_path / "table4.2.json").read_text())
    cells = {(r["scenario"], r["controller"]) for r in doc["rows"]}
    assert len(cells) == 2 * 2 * 5 and ("star-Robot 3", "adapj") in cells and ("spiral-10Hz", "nmpc") in cells
    assert len(doc["paper"]["rows"]) == 40
    samples = {"adapj": 100, "nmpc": 0}
    for row in doc["rows"]:
        assert row["mae_mm"] > 0 and len(row["trial_mae_mm"]) == 1
        assert row["n_fit_samples"] == samples.get(row["controller"], 5000)
    assert (tmp_path / "fig4.3.png").read_bytes()[:4] == b"\x89PNG"
    assert "table4.2.md" in " ".join(outcome["files"])


def test_fig4_4_adapj_recovers_after_disturbance_and_obstacle(tmp_path):
    reproduce_fig4_4(tmp_path, progress=False)
    doc = json.loads((tmp_path / "fig4.4.json").read_text())
    rounds = doc["rounds"]
    assert rounds[1]["mae_mm"] > 2 * rounds[0]["mae_mm"]              # the disturbance is felt
    assert doc["recovery"]["round3_over_round1"] < 1.2               # and recovered from
    assert doc["recovery"]["round5_over_round1"] < 1.2
    assert rounds[3]["mean_positive_a_v"] > rounds[0]["mean_positive_a_v"]   # more a_v at the obstacle
    assert (tmp_path / "fig4.4.png").exists()
