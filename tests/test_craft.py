"""The toolbox's craft: optional extras, defaults in one place, reprs, tabular export."""

import csv
import inspect

import numpy as np
import pytest

import softctl
from softctl import _optional
from softctl.controllers import IFC, RNN, AdapJ, IterativeMPC, Jacobian, defaults
from softctl.models import PneumaticManipulator, PseudoRigidFinger


def _without(monkeypatch, *missing):
    """softctl's optional imports of ``missing`` fail, as where the extra is not installed
    (sys.modules itself is left alone: scipy inspects it for torch)."""
    real = _optional.importlib.import_module

    def import_module(name, *args):
        if name in missing:
            raise ModuleNotFoundError(f"No module named {name!r}")
        return real(name, *args)
    monkeypatch.setattr(_optional, "importlib", type("fake", (), {"import_module": staticmethod(import_module)}))


def test_a_missing_extra_is_one_line_naming_it(monkeypatch):
    _without(monkeypatch, "torch", "cvxpy")
    with pytest.raises(_optional.MissingExtra) as caught:
        RNN.fit(softctl.babble(PseudoRigidFinger(), 200, seed=0), 200, max_epochs=1)
    message = str(caught.value)
    assert "\n" not in message and "pip install 'softctl[rnn]'" in message
    with pytest.raises(_optional.MissingExtra, match=r"softctl\[cvxpy\]"):
        Jacobian(np.ones((1, 1)), backend="cvxpy")


def test_the_cli_prints_the_missing_extra_in_one_line(monkeypatch, tmp_path, capsys):
    from softctl.cli import main
    _without(monkeypatch, "torch")
    code = main(["run", "--controller", "rnn", "--out", str(tmp_path), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "softctl[rnn]" in err[0]


@pytest.mark.parametrize("function, table", [
    (AdapJ.fit, defaults.ADAPJ_DEFAULTS), (Jacobian.__init__, defaults.JACOBIAN_DEFAULTS),
    (Jacobian.initialise, defaults.JACOBIAN_DEFAULTS), (IterativeMPC.__init__, defaults.MPC_DEFAULTS),
    (IterativeMPC.fit, defaults.MPC_DEFAULTS), (RNN.fit, defaults.RNN_DEFAULTS),
    (IFC.__init__, defaults.IFC_DEFAULTS)])
def test_signature_defaults_are_the_defaults_table(function, table):
    """Every default a signature shares with its controller's table is the table's value,
    and every entry of the table has a source."""
    values = defaults.sources(table)
    shared = 0
    for name, parameter in inspect.signature(function).parameters.items():
        if name in values and parameter.default is not inspect.Parameter.empty:
            assert parameter.default == values[name][0], name
            shared += 1
    assert shared >= 1
    assert all(source.strip() for _, source in values.values())


def test_adapj_update_defaults_come_from_the_table():
    controller = AdapJ(np.ones((1, 1)), np.ones((1, 1)), np.ones((1, 1)))
    for key in ("rule", "trust_radius", "step_size", "damping"):
        assert controller.update_options[key] == getattr(defaults.ADAPJ_DEFAULTS, key)


def test_reprs_are_short():
    plant = PseudoRigidFinger()
    data = softctl.babble(plant, 100, seed=0)
    controller = AdapJ.fit(data)
    result = softctl.run(plant, controller, softctl.tasks.sine(10, 2, 20))
    mpc = IterativeMPC.fit(softctl.babble(plant, 300, seed=0), 300)
    for thing in (plant, PneumaticManipulator(), data, controller, result, mpc,
                  Jacobian(np.ones((1, 1)))):
        text = repr(thing)
        assert len(text) < 200 and "array" not in text and "\n" not in text, text
    assert repr(PneumaticManipulator(preset="smooth")).startswith("PneumaticManipulator(preset='smooth'")
    assert "MAE" in repr(result) and "adapj on finger" in repr(result)


def test_result_as_a_table(tmp_path):
    plant = PseudoRigidFinger()
    result = softctl.run(plant, AdapJ.fit(softctl.babble(plant, 100, seed=0)), softctl.tasks.sine(10, 2, 5))
    frame = result.to_frame()
    T = result.a.shape[0]
    assert len(frame) == T + 1
    assert np.allclose(frame["s_0"], result.s[:, 0]) and np.allclose(frame["sd_0"], result.sd[:, 0])
    assert np.allclose(frame["a_0"][:T], result.a[:, 0]) and np.isnan(frame["a_0"].iloc[T])
    assert np.isnan(frame["error_mm"].iloc[0]) and np.allclose(frame["error_mm"][1:], result.error)
    path = result.to_csv(tmp_path / "run.csv")
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == T + 1 and rows[-1]["a_0"] == "" and rows[0]["error_mm"] == ""
    assert np.allclose([float(r["s_0"]) for r in rows], result.s[:, 0])


def test_the_plot_returns_its_figure_and_saves_only_when_asked(tmp_path):
    from matplotlib.figure import Figure

    from softctl.plots import tracking_figure
    plant = PseudoRigidFinger()
    result = softctl.run(plant, AdapJ.fit(softctl.babble(plant, 100, seed=0)), softctl.tasks.sine(10, 2, 5))
    fig = tracking_figure(result)
    assert isinstance(fig, Figure) and not list(tmp_path.iterdir())
    tracking_figure(result, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 10_000


def test_one_version_source():
    from importlib.metadata import version
    assert softctl.__version__ == version("softctl")


def test_the_tuned_options_are_the_winners_their_records_name():
    """softctl.experiment.TUNED is data chosen by the tuning records under docs/tuning/: each
    controller's tuned options there are the record's winner, the lowest MAE of its trials."""
    import json
    from pathlib import Path

    from softctl.experiment import TUNED
    root = Path(__file__).resolve().parent.parent / "docs" / "tuning"
    checked = 0
    for reading, controllers in TUNED.items():
        for name, options in controllers.items():
            record = json.loads((root / reading.replace(":", "_") / f"tuning_{name}.json").read_text())
            winner = dict(min(record["trials"], key=lambda t: t["mae_mm"])["params"])
            if "kind_trials" in record:            # step 4: the excitation, chosen after the rest
                winner["babble_kind"] = min(record["kind_trials"], key=lambda t: t["mae_mm"])["babble_kind"]
                step_1 = [t for t in record["kind_trials"] if t["step_1"]]
                assert len(step_1) == 1 and step_1[0]["mae_mm"] == min(t["mae_mm"] for t in record["trials"])
            assert record["best"] == winner, (reading, name)
            assert {k: (tuple(v) if isinstance(v, list) else v) for k, v in winner.items()} == options, \
                (reading, name, winner, options)
            checked += 1
    assert checked >= 20
