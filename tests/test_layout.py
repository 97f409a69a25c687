"""The layout rule: one import namespace, softctl; no top-level models, solvers or hil."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def python(code, cwd):
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True)


@pytest.mark.parametrize("name", ["models", "solvers", "hil"])
def test_no_top_level_package(name, tmp_path):
    done = python(f"import {name}", tmp_path)
    assert done.returncode != 0 and "ModuleNotFoundError" in done.stderr


def test_subpackages_come_from_the_top_level_folders(tmp_path):
    code = ("import softctl.models, softctl.solvers, softctl.hil, softctl.controllers; "
            "print(softctl.models.__file__); print(softctl.solvers.__file__); print(softctl.hil.__file__)")
    done = python(code, tmp_path)
    assert done.returncode == 0, done.stderr
    for name, line in zip(("models", "solvers", "hil"), done.stdout.split()):
        path = Path(line)
        editable = path == ROOT / name / "__init__.py"       # the design card's folder
        installed = path.parent.name == name and path.parent.parent.name == "softctl"
        assert editable or installed, path


def test_wheel_holds_only_the_softctl_namespace(tmp_path):
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                           "-q", "-w", str(tmp_path), str(ROOT)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    wheel, = tmp_path.glob("softctl-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"softctl", next(t for t in tops if t.endswith(".dist-info"))}
    # every module of the source tree is in the wheel, under softctl/
    folders = {"softctl": "softctl", "models": "softctl/models", "solvers": "softctl/solvers",
               "hil": "softctl/hil"}
    for folder, installed in folders.items():
        for source in (ROOT / folder).rglob("*.py"):
            relative = source.relative_to(ROOT / folder).as_posix()
            assert f"{installed}/{relative}" in names, f"{folder}/{relative} is missing from the wheel"
