"""The softctl command line, used as a user would."""

import json
import subprocess
import sys

from softctl.cli import main


def test_run_writes_result_and_plot(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--task", "tuning", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "MAE ± std (mm)" in printed and "adapj" in printed
    doc = json.loads((out / "result.json").read_text())
    assert doc["task"] == "tuning" and doc["mae_mm"] < 5 and doc["n_fit_samples"] == 100
    assert (out / "tracking.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (out / "result.npz").exists()


def test_bad_values_give_a_clear_error(tmp_path, capsys):
    assert main(["run", "--dt", "-1", "--out", str(tmp_path)]) == 2
    assert "dt must be a positive" in capsys.readouterr().err


def test_help_texts_work():
    for args in (["--help"], ["run", "--help"]):
        done = subprocess.run([sys.executable, "-m", "softctl.cli", *args],
                              capture_output=True, text=True)
        assert done.returncode == 0 and "usage: softctl" in done.stdout
    done = subprocess.run([sys.executable, "-m", "softctl.cli", "run", "--controller", "nope"],
                          capture_output=True, text=True)
    assert done.returncode == 2 and "invalid choice" in done.stderr


def test_importing_the_plots_leaves_matplotlibs_backend_alone():
    code = ("import matplotlib; matplotlib.use('svg'); import softctl.plots, softctl.reproduce; "
            "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr


def test_json_prints_one_object_and_quiet_prints_nothing(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--task", "tuning", "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out
    doc = json.loads(printed)                      # the whole of stdout is one JSON object
    assert doc["summary"]["mae_mm"] == json.loads((out / "result.json").read_text())["mae_mm"]
    assert str(out / "result.json") in doc["files"]
    assert main(["analyze", str(out), "--out", str(tmp_path / "a"), "--json"]) == 0
    analysis = json.loads(capsys.readouterr().out)
    assert analysis == json.loads((tmp_path / "a" / "analysis.json").read_text())
    assert main(["reproduce", "table2.1", "--out", str(tmp_path / "t"), "--json"]) == 0
    captured = capsys.readouterr()
    assert list(json.loads(captured.out)["reproductions"]) == ["table2.1"]
    assert "Table 2.1" in captured.err              # what the reproduction says goes to stderr
    assert main(["run", "--task", "tuning", "--out", str(out), "-q"]) == 0
    assert capsys.readouterr().out == ""


def test_every_option_of_every_command_says_what_it_is():
    """Each option's --help has a line of its own, and none ends in "(default: None)"."""
    import argparse

    from softctl import cli

    missing, none_default = [], []

    def walk(parser, name):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for command, sub in action.choices.items():
                    walk(sub, f"{name} {command}")
            elif action.option_strings and action.help is None:
                missing.append(f"{name} {action.option_strings[0]}")
        if "(default: None)" in " ".join(parser.format_help().split()):
            none_default.append(name)

    walk(cli._parser(), "softctl")
    assert not missing, missing
    assert not none_default, none_default


def _subcommands(parser, path=()):
    import argparse
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield (*path, name), sub
                yield from _subcommands(sub, (*path, name))


def test_every_commands_help_ends_with_an_example_that_parses():
    """Issue 37: each subcommand's --help ends with one example line, and that line is a
    command its own parser accepts (so an option renamed breaks this test, not a reader)."""
    import shlex

    from softctl.cli import _parser
    commands = list(_subcommands(_parser()))
    assert {" ".join(c) for c, _ in commands} >= {"run", "fit", "calibrate", "validate", "hil run", "tune"}
    for command, sub in commands:
        lines = [line for line in sub.format_help().splitlines() if line.strip()]
        assert lines[-2] == "example:", (command, lines[-3:])
        example = shlex.split(lines[-1])
        assert example[: 1 + len(command)] == ["softctl", *command], (command, lines[-1])
        args = _parser().parse_args(example[1:])          # exits (SystemExit) on an unknown option
        assert args.command == command[0]
