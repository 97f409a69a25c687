"""The paper's claims are checked from the reproductions' JSON files, whatever the numbers."""

import json

from softctl.reproduce.claims import check_claims, write_claims


def _write(folder, name, doc):
    (folder / name).mkdir(parents=True)
    (folder / name / f"{name}.json").write_text(json.dumps(doc))


def test_claims_follow_the_numbers_both_ways(tmp_path):
    rows = [{"controller": c, "mae_mm": m} for c, m in
            [("jacobian", 1.0), ("mpc", 0.2), ("rnn", 0.9), ("ifc", 0.8), ("rnn_100", 2.0), ("adapj", 0.3)]]
    _write(tmp_path, "table4.1", {"rows": rows})
    _write(tmp_path, "fig4.4", {"rounds": [{"round": i, "mae_mm": m} for i, m in
                                           enumerate([1.0, 3.0, 1.1, 1.5, 1.3], 1)]})
    claims = {c["claim"]: c["agrees"] for c in check_claims(tmp_path)}
    assert claims["AdapJ has the lowest MAE of the six controllers"] is False   # MPC is lower
    assert claims["AdapJ's MAE is below jacobian's"] is True
    assert claims["AdapJ's MAE is below mpc's"] is False
    assert claims["AdapJ's error returns to the free level after the disturbance (round 3)"] is True
    assert claims["AdapJ's error returns to the free level once the obstacle is removed (round 5)"] is False
    files = write_claims(tmp_path)
    assert "| Table 4.1 |" in files[1].read_text()


def test_no_reproduction_no_claims(tmp_path):
    assert check_claims(tmp_path) == []
