"""softctl.controllers.rnn_cache: trained networks kept on disk by everything that determines them."""

import json

import numpy as np
import pytest

from softctl import experiment
from softctl.controllers import rnn_cache as cache
from softctl.models import PseudoRigidFinger


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setenv("SOFTCTL_CACHE_DIR", str(tmp_path))
    monkeypatch.delenv("SOFTCTL_NO_CACHE", raising=False)
    monkeypatch.setattr(experiment, "_TRAINED", {})          # a new process, as far as the cache knows
    return tmp_path


def _weights(controller):
    return np.concatenate([v.ravel() for v in controller.export()["state"].values()])


def test_a_trained_network_is_read_back_exactly_instead_of_trained_again(folder, monkeypatch):
    plant = PseudoRigidFinger()
    first = experiment.make_controller("rnn_100", plant)
    entries = sorted(p.name for p in folder.iterdir() if p.name.startswith("rnn-"))   # not c/, xla/
    assert len(entries) == 2 and entries[0].endswith(".json") and entries[1].endswith(".npz")
    monkeypatch.setattr(experiment, "_TRAINED", {})
    from softctl.controllers import RNN
    monkeypatch.setattr(RNN, "fit", classmethod(lambda *a, **k: pytest.fail("trained again")))
    again = experiment.make_controller("rnn_100", plant)
    assert np.array_equal(_weights(first), _weights(again))
    assert again.fit_time_ms == first.fit_time_ms and again.report.epochs == first.report.epochs
    s = np.zeros(1)
    assert np.array_equal(first.act(s, np.ones(1)), again.act(s, np.ones(1)))


def test_another_seed_or_option_is_another_key():
    s, a = np.zeros((101, 1)), np.zeros((100, 1))
    base = cache.network_key(s, a, 100, 0, {"learning_rate": 1e-3})
    assert base != cache.network_key(s, a, 100, 1, {"learning_rate": 1e-3})
    assert base != cache.network_key(s, a, 100, 0, {"learning_rate": 1e-2})
    assert base != cache.network_key(s + 1e-12, a, 100, 0, {"learning_rate": 1e-3})
    assert base == cache.network_key(s.copy(), a.copy(), 100, 0, {"learning_rate": 1e-3})


def test_no_cache_trains_and_writes_nothing(folder, monkeypatch):
    monkeypatch.setenv("SOFTCTL_NO_CACHE", "1")
    experiment.make_controller("rnn_100", PseudoRigidFinger())
    assert list(folder.iterdir()) == []


def test_an_unreadable_entry_is_trained_again(folder, monkeypatch):
    plant = PseudoRigidFinger()
    first = experiment.make_controller("rnn_100", plant)
    for meta in folder.glob("*.json"):
        meta.write_text("{not json")
    monkeypatch.setattr(experiment, "_TRAINED", {})
    again = experiment.make_controller("rnn_100", plant)
    assert np.array_equal(_weights(first), _weights(again))
    assert all(json.loads(m.read_text()) for m in folder.glob("*.json"))     # rewritten whole


def test_the_cli_flag_turns_the_cache_off(folder, tmp_path, monkeypatch):
    from softctl.cli import main
    monkeypatch.setenv("SOFTCTL_NO_CACHE", "0")      # so that the flag's setting is undone after
    assert main(["run", "--controller", "rnn_100", "--out", str(tmp_path / "run"), "-q", "--no-cache"]) == 0
    assert not list(folder.glob("rnn-*"))


def test_table_4_2s_network_trained_ahead_in_another_process_is_read_back_by_the_table(folder, monkeypatch):
    """`reproduce all` trains Table 4.2's network in a spawned process meanwhile
    (table4_2.train_ahead); the table then reads it from the cache instead of training (that the
    entry read back is the network trained: the test above). Two epochs: the protocol's data, a
    shortened training."""
    from softctl.controllers import RNN
    from softctl.reproduce.table4_2 import initial_rnn, train_ahead
    short = {"max_epochs": 2}
    process = train_ahead(rnn_options=short)
    process.join(timeout=300)
    assert process.exitcode == 0
    assert len([p for p in folder.iterdir() if p.name.startswith("rnn-")]) == 2
    with monkeypatch.context() as m:
        m.setattr(RNN, "fit", classmethod(lambda *a, **k: pytest.fail("trained again")))
        read = initial_rnn(rnn_options=short)
    assert read.report.epochs == 2
    monkeypatch.setenv("SOFTCTL_NO_CACHE", "1")
    assert train_ahead(rnn_options=short) is None                # nothing to pass it on through


@pytest.mark.parametrize("damage", ["npz truncated", "npz garbage", "json key missing", "json wrong type",
                                    "weights misshapen"])
def test_a_damaged_entry_is_trained_again_and_replaced(folder, monkeypatch, damage):
    """Issue 35, defect 5: a truncated npz raised zipfile.BadZipFile, a key missing gave
    "error: 'hidden'", wrong types or shapes tracebacks; the docs promise a new training."""
    plant = PseudoRigidFinger()
    first = experiment.make_controller("rnn_100", plant)
    (meta,), (weights,) = folder.glob("rnn-*.json"), folder.glob("rnn-*.npz")
    record = json.loads(meta.read_text())
    if damage == "npz truncated":
        data = weights.read_bytes()
        weights.write_bytes(data[: len(data) // 2])
    elif damage == "npz garbage":
        weights.write_bytes(b"PK\x03\x04" + b"\x00" * 200)
    elif damage == "json key missing":
        record["export"].pop(next(iter(record["export"])))
        meta.write_text(json.dumps(record))
    elif damage == "json wrong type":
        record["export"]["action_bounds"] = 5
        meta.write_text(json.dumps(record))
    else:
        arrays = dict(np.load(weights))
        name = next(iter(arrays))
        arrays[name] = np.zeros((3, 1))
        np.savez(weights, **arrays)
    monkeypatch.setattr(experiment, "_TRAINED", {})
    again = experiment.make_controller("rnn_100", plant)
    assert np.array_equal(_weights(first), _weights(again))
    assert cache.load_network(meta.name[4:-5]) is not None          # healed: a whole entry again


def test_a_cache_that_cannot_be_written_keeps_the_run(tmp_path, monkeypatch):
    """Issue 35, defect 4: SOFTCTL_CACHE_DIR at a file lost the RNN's run after its training."""
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("SOFTCTL_CACHE_DIR", str(blocker))
    monkeypatch.delenv("SOFTCTL_NO_CACHE", raising=False)
    monkeypatch.setattr(experiment, "_TRAINED", {})
    with pytest.warns(RuntimeWarning, match="cannot keep the trained network"):
        controller = experiment.make_controller("rnn_100", PseudoRigidFinger())
    assert np.isfinite(controller.act(np.zeros(1), np.ones(1))).all()
