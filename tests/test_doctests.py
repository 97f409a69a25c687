"""Every ``>>>`` example in softctl's docstrings and documentation pages runs, and passes.

Examples that need hardware or files of the user's own are written as literal
blocks (``::``), not as ``>>>``; everything written with ``>>>`` is run here,
in a temporary folder, with the outputs it shows.
"""

import doctest
import importlib
import pkgutil
from pathlib import Path

import pytest

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
DOCS = Path(__file__).resolve().parents[1] / "docs"


def _modules() -> list[str]:
    # softctl.models, .solvers and .hil live in top-level folders mapped into the package
    # (pyproject's package-dir), which an editable install's path does not list: named here
    names: list[str] = []
    todo = ["softctl", "softctl.models", "softctl.solvers", "softctl.hil"]
    while todo:
        name = todo.pop()
        if name in names or name == "softctl.__main__":
            continue
        names.append(name)
        module = importlib.import_module(name)
        if hasattr(module, "__path__"):
            todo += [info.name for info in pkgutil.iter_modules(module.__path__, name + ".")]
    return sorted(names)


MODULES = _modules()


def test_every_package_is_searched():
    for package in ("softctl.models", "softctl.solvers", "softctl.hil", "softctl.controllers",
                    "softctl.reproduce", "softctl.models.calibration", "softctl.solvers.qp"):
        assert package in MODULES


@pytest.mark.parametrize("name", MODULES)
def test_docstring_examples_run(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)            # nothing an example writes lands in the tree
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    for test in finder.find(module, name):
        runner.run(test)
    result = runner.summarize(verbose=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {name} failed"


def test_there_are_examples_to_run():
    finder = doctest.DocTestFinder(exclude_empty=True)
    n = sum(len(t.examples) for name in MODULES for t in finder.find(importlib.import_module(name), name))
    assert n >= 40


@pytest.mark.parametrize("page", sorted(p.name for p in DOCS.glob("*.md")) + ["../README.md"])
def test_documentation_page_examples_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = (DOCS / page).resolve()
    result = doctest.testfile(str(path), module_relative=False, optionflags=FLAGS, report=False)
    assert result.failed == 0, f"{result.failed} of {result.attempted} examples in {page} failed"
