"""Writing a comparison: the JSON (``{"rows", "paper": {"rows"}}``) and our figures beside the
paper's, built once (:func:`comparison_cells`) for the Markdown file and the CLI's table."""

from __future__ import annotations

import json
from pathlib import Path

from softctl._markdown import markdown_row

__all__ = ["write_comparison", "markdown_table", "comparison_cells"]


def write_comparison(out: Path, name: str, rows: list[dict], paper_rows: list[dict],
                     notes: list[str] | None = None, columns=None) -> tuple[Path, Path]:
    """``out/name.json`` (rows + paper) and ``out/name.md``; returns both paths."""
    out.mkdir(parents=True, exist_ok=True)
    doc = {"rows": rows, "paper": {"rows": paper_rows}}
    if notes:
        doc["notes"] = notes
    json_path = out / f"{name}.json"
    json_path.write_text(json.dumps(doc, indent=2) + "\n")
    md_path = out / f"{name}.md"
    md = markdown_table(rows, paper_rows, columns)
    if notes:
        md += "\n" + "\n".join(f"- {n}" for n in notes) + "\n"
    md_path.write_text(md)
    return json_path, md_path


def _paper_row(paper_rows, row):
    for p in paper_rows:
        if p["controller"] == row["controller"] and p["scenario"] == row["scenario"]:
            return p
    return {}


def comparison_cells(rows, paper_rows, columns=None) -> list[dict]:
    """One dict per row: scenario, controller, then per column ``"H ours"`` and ``"H paper"``
    (text, "–" if none); columns empty on both sides are left out.

    ``columns``: ``[(header, formatter(row) -> str), ...]``; formatter gets
    a row (ours or the paper's) and returns its text, or "" if it has none.
    """
    columns = columns or DEFAULT_COLUMNS
    table = []
    for row in rows:
        paper = _paper_row(paper_rows, row)
        cells = {"scenario": row["scenario"], "controller": row["controller"]}
        for header, fmt in columns:
            cells[f"{header} ours"] = fmt(row) or "–"
            cells[f"{header} paper"] = (fmt(paper) if paper else "") or "–"
        table.append(cells)
    empty = {h for h, _ in columns
             if all(c[f"{h} ours"] == c[f"{h} paper"] == "–" for c in table)}   # a pair, both sides
    return [{k: v for k, v in c.items() if k.rsplit(" ", 1)[0] not in empty} for c in table]


def markdown_table(rows, paper_rows, columns=None) -> str:
    """:func:`comparison_cells` as a Markdown table."""
    table = comparison_cells(rows, paper_rows, columns)
    if not table:
        return ""
    keys = list(table[0])
    lines = [markdown_row(keys), "|" + "---|" * len(keys)]
    lines += [markdown_row(c[k] for k in keys) for c in table]
    return "\n".join(lines) + "\n"


def _get(row, key, fmt):
    value = row.get(key)
    return "" if value is None else format(value, fmt)


DEFAULT_COLUMNS = [
    ("MAE ± std (mm)", lambda r: f"{r['mae_mm']:.2f} ± {r['std_mm']:.2f}" if "mae_mm" in r else ""),
    ("step time mean (ms)", lambda r: _get(r, "step_time_us_mean", "") and f"{r['step_time_us_mean'] / 1e3:.3f}"),
    ("params", lambda r: _get(r, "n_params", "d")),
    ("fit time (ms)", lambda r: _get(r, "fit_time_ms", ".2f")),
]
