"""Issue 34: a small case of `softctl reproduce twins` (one truth, AdapJ on the spiral).

The full table (four truths, four controllers, two tasks, three twins) takes about a quarter
of an hour; this runs its machinery end to end on 1000 samples and checks what it must hold
whatever the numbers: every cell, the truth's own spread, the goal marked per cell, the files;
and that the ARX twin of the truth's own babbling predicts its closed loop within 30 %."""

import json

import numpy as np
import pytest

from softctl.reproduce.twins import GOAL, reproduce_twins


@pytest.mark.same_process("calibration derivatives")
def test_reproduce_twins_small_case(tmp_path):
    out = reproduce_twins(tmp_path, truths=["Robot 1"], controllers=["adapj"], tasks=["spiral"], samples=1000,
                          seeds=2, twins=["calibrated", "arx"], n_jobs=1, progress=False)
    rows = out["rows"]
    assert [(r["twin"], r["controller"], r["task"]) for r in rows] == [("calibrated", "adapj", "spiral"),
                                                                       ("arx", "adapj", "spiral")]
    for r in rows:
        assert np.isfinite(r["ratio"]) and r["ratio"] == pytest.approx(r["predicted_mae_mm"] / r["measured_mae_mm"])
        assert r["in_goal"] == (abs(r["ratio"] - 1) <= GOAL) and r["goal_applies"]
        assert r["truth_mae_std_mm"] > 0              # the truth's own draws differ: the noise is seeded per draw
    # the ARX twin of the truth's own babbling predicts the closed loop (1000 samples: within 30 %)
    arx = rows[1]
    assert abs(arx["ratio"] - 1) < 0.3, arx
    record = json.loads((tmp_path / "twins.json").read_text())
    assert record["summary"]["of"] == 2 and record["twins"]["Robot 1"]["arx"]["order"] in (1, 2, 3, 4)
    md = (tmp_path / "twins.md").read_text()
    assert "| Robot 1 | adapj | spiral |" in md and "met in" in md
    assert (tmp_path / "twins.png").stat().st_size > 10_000
    with pytest.raises(ValueError, match="unknown truths"):
        reproduce_twins(tmp_path, truths=["Robot 4"], progress=False)
