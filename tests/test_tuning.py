"""The tuning procedure (softctl.tuning): its trials are the closed-loop runs it says it makes,
from one seed or from several."""

import numpy as np
import pytest

from softctl.cli import main
from softctl.experiment import make_controller, make_plant
from softctl.runner import run
from softctl.tuning import tune, tuning_task


def direct(name, params, seed, preset=None):
    """One candidate's run, made here as the procedure describes it: step 1 babbles the
    reading's default kind (the finger's: held levels) unless the candidate names one."""
    plant = make_plant("finger", preset=preset)
    kind = {"babble_kind": "hold"} if name in ("adapj", "mpc", "rnn", "rnn_100") else {}
    controller = make_controller(name, plant, seed=seed, **{**kind, **params})
    return run(plant, controller, tuning_task(plant, plant.dt), seed=seed).mae


def test_each_trial_is_its_candidates_run_and_the_lowest_wins():
    result = tune("jacobian", plant="finger", budget=3)
    assert len(result.trials) == 3 and result.margin() is None
    for trial in result.trials:
        assert trial["mae_mm"] == direct("jacobian", trial["params"], 0)
        assert "mae_mm_by_seed" not in trial
    assert result.best == min(result.trials, key=lambda t: t["mae_mm"])["params"]
    assert "seeds" not in result.to_dict()


def test_several_seeds_rank_the_candidates_by_their_mean():
    """AdapJ: its initial matrices come from the seeded babbling (the finger's Jacobian
    baseline scores the same from every seed)."""
    one = tune("adapj", plant="finger", budget=3)
    several = tune("adapj", plant="finger", budget=3, seeds=3)
    assert [t["params"] for t in several.trials] == [t["params"] for t in one.trials]
    for trial, single in zip(several.trials, one.trials):
        by_seed = trial["mae_mm_by_seed"]
        assert by_seed == [direct("adapj", trial["params"], k) for k in range(3)]
        assert by_seed[0] == single["mae_mm"]
        assert trial["mae_mm"] == pytest.approx(np.mean(by_seed), rel=1e-15)
        assert trial["mae_sd_mm"] == pytest.approx(np.std(by_seed, ddof=1), rel=1e-12)
        assert len(set(by_seed)) == 3                  # the seeds do differ
    ranked = sorted(several.trials, key=lambda t: t["mae_mm"])
    assert {k: v for k, v in several.best.items() if k != "babble_kind"} == ranked[0]["params"]
    gap, sd = several.margin()
    assert gap == ranked[1]["mae_mm"] - ranked[0]["mae_mm"] >= 0 and sd == ranked[0]["mae_sd_mm"]
    assert several.to_dict()["seeds"] == 3


def test_step_4_runs_the_winner_under_each_kind_and_keeps_the_lowest():
    """The excitation stage (softctl.tuning, step 4): the winner's run under each of KINDS,
    the default kind's being step 1's own; the lowest MAE's kind joins the winner."""
    from softctl.tuning import KINDS
    result = tune("mpc", plant="finger", budget=2)
    winner = min(result.trials, key=lambda t: t["mae_mm"])
    assert [t["babble_kind"] for t in result.kind_trials] == list(KINDS)
    for trial in result.kind_trials:
        expected = winner["mae_mm"] if trial["step_1"] else direct("mpc", {**winner["params"],
                                                                           "babble_kind": trial["babble_kind"]}, 0)
        assert trial["mae_mm"] == expected
    assert [t["babble_kind"] for t in result.kind_trials if t["step_1"]] == ["hold"]
    assert result.best == {**winner["params"], "babble_kind": min(result.kind_trials, key=lambda t: t["mae_mm"])["babble_kind"]}
    assert len({t["mae_mm"] for t in result.kind_trials}) == len(KINDS)      # the kinds do differ
    assert tune("jacobian", plant="finger", budget=1).kind_trials is None     # it probes, it does not babble


@pytest.mark.parametrize("seeds", [0, -1, 1.5])
def test_a_seed_count_below_one_or_fractional_is_refused(seeds):
    with pytest.raises(ValueError, match="seeds"):
        tune("jacobian", plant="finger", budget=1, seeds=seeds)


def test_the_cli_refuses_seeds_below_one_before_any_run(tmp_path, capsys):
    assert main(["tune", "--controller", "jacobian", "--seeds", "0", "--out", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert "seeds must be a whole number >= 1" in captured.err and "tuning jacobian" not in captured.out
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("name", ["adapj", "jacobian", "mpc", "nmpc"])
def test_the_fingers_tuning_records_reproduce_their_winners_run(name, preset):
    """The records under docs/tuning/ are what the code gives: each of the finger's readings'
    AdapJ, Jacobian and MPC winners, run again as the procedure runs it, has its record's MAE to
    1e-5 relative. A change in the last bits (a compiled step, another machine's BLAS) moved
    these by 1e-14 to 4e-7 when the records were run again; a change of behaviour moves them by
    more, and then the records and TUNED are to be run again (`softctl tune --controller all
    --plant finger --preset P`). The manipulator's closed loops carry last-bit changes to
    percents (docs/tuning.md), so its records are not checked so."""
    import json
    from pathlib import Path
    reading = "finger" if preset == "default" else "finger_paper"
    record = json.loads((Path(__file__).resolve().parent.parent / "docs" / "tuning" / reading
                         / f"tuning_{name}.json").read_text())
    winner = min(record["trials"], key=lambda t: t["mae_mm"])
    params = {k: (tuple(v) if isinstance(v, list) else v) for k, v in winner["params"].items()}
    mae = direct(name, params, 0, preset=preset)
    assert mae == pytest.approx(winner["mae_mm"], rel=1e-5), (reading, name, params)
