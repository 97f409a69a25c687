"""Sphinx configuration of softctl's documentation.

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html`` (CI does,
warnings as errors). The ``>>>`` examples of the docstrings and of these pages
run as doctests in the test suite (``tests/test_doctests.py``).
"""
from __future__ import annotations

import os
from importlib import metadata
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")

project = "softctl"
author = "softctl developers"
copyright = "2026, softctl developers"
release = metadata.version("softctl")
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",       # numpy-style docstrings (Parameters, Returns, Notes)
    "sphinx.ext.viewcode",
    "myst_nb",                   # the guides are Markdown (MyST), the tutorials notebooks it executes
    "sphinxarg.ext",             # docs/cli.md: the command line's reference, from its argparse parser
]
source_suffix = {".rst": "restructuredtext", ".md": "myst-nb"}   # myst-nb: pages and notebooks
exclude_patterns = ["_build", "tuning/**"]
myst_enable_extensions = ["colon_fence"]
myst_heading_anchors = 3
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
autodoc_member_order = "bysource"
autodoc_default_options = {"members": True, "show-inheritance": False}
autodoc_typehints = "description"
html_theme = "alabaster"
html_static_path = ["_static"]
html_title = f"softctl {release}"


def _defaults_page() -> None:
    """docs/defaults.md from softctl.controllers.defaults: the table can never drift from the code."""
    from softctl.controllers.defaults import table
    text = ("# Controller defaults\n\n"
            "Every controller's defaults, with the source of each value "
            "(`softctl.controllers.defaults`; generated from the code at each build). "
            "The tuned values of the paper's comparison are data, per plant reading, in "
            "`softctl.experiment.TUNED`, each chosen by a tuning record under `docs/tuning/`.\n\n"
            + table() + "\n")
    page = Path(__file__).parent / "defaults.md"
    if not page.exists() or page.read_text() != text:
        page.write_text(text)


_defaults_page()
# The tutorials (docs/tutorials/*.md, MyST notebooks) run at every build; one that raises fails it.
nb_execution_mode = "auto"
nb_execution_raise_on_error = True
nb_execution_timeout = 600
nb_execution_show_tb = True
smartquotes_action = "qe"           # "--task" in the CLI reference stays two hyphens, not a dash
