"""Markdown tables as softctl writes them (the reproductions' tables, the defaults page).

A leaf module: it imports nothing of softctl's, so that a controller's defaults and the
reproductions write rows the same way.
"""
from __future__ import annotations

__all__ = ["markdown_row"]


def markdown_row(cells) -> str:
    """One row of a Markdown table, each cell's ``|`` escaped (``|A1|`` would split a cell,
    and the table would drop what follows: ``tests/test_docs_site.py``).

    >>> print(markdown_row(["|A1| falls", "yes"]))
    | \\|A1\\| falls | yes |
    """
    return "| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |"
