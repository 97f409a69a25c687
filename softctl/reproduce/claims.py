"""The paper's claims, checked against the reproductions in one output folder.

    softctl reproduce all --out DIR      # writes DIR/claims.json and DIR/claims.md at the end

Each claim is a sentence of the paper (Sec. 4) turned into a comparison of our figures;
``agrees`` is None where the reproduction that would check it is missing. The claims and
their thresholds are fixed here, before any run, and never tuned to a result.
"""

from __future__ import annotations

import json
from pathlib import Path

from softctl._markdown import markdown_row

__all__ = ["check_claims", "write_claims"]


def _load(out: Path, name: str):
    for path in (out / name / f"{name}.json", out / f"{name}.json"):
        if path.is_file():
            return json.loads(path.read_text())
    return None


def check_claims(out) -> list[dict]:
    """``[{"source", "claim", "ours", "agrees"}]`` for the reproductions found under ``out``."""
    out = Path(out)
    claims = []

    def add(source, claim, ours, agrees):
        claims.append({"source": source, "claim": claim, "ours": ours,
                       "agrees": None if agrees is None else bool(agrees)})

    t41 = _load(out, "table4.1")
    if t41:
        # among the paper's six: NMPC, the model-based reference, is not in the paper
        mae = {r["controller"]: r["mae_mm"] for r in t41["rows"]
               if r["controller"] in ("jacobian", "mpc", "rnn", "ifc", "rnn_100", "adapj")}
        best = min(mae, key=lambda k: mae[k])
        add("Table 4.1", "AdapJ has the lowest MAE of the six controllers",
            f"lowest: {best} ({mae[best]:.2f} mm); AdapJ {mae['adapj']:.2f} mm", best == "adapj")
        for other in ("jacobian", "mpc", "rnn", "ifc", "rnn_100"):
            if other in mae:
                add("Table 4.1", f"AdapJ's MAE is below {other}'s",
                    f"{mae['adapj']:.2f} vs {mae[other]:.2f} mm", mae["adapj"] < mae[other])
    f42 = _load(out, "fig4.2")
    if f42:
        for t in f42["trends"]:
            if t["matrices"] in ("mean", "-"):
                ours = (f"rho {t['spearman_rho']:+.2f}" if t["spearman_rho"] is not None
                        else f"worst {t['worst_mae_mm']:.2f} mm")
                add("Fig. 4.2", t["claim"], ours, t["agrees"])
    t42 = _load(out, "table4.2")
    if t42:
        rows = t42["rows"]
        scenarios = list(dict.fromkeys(r["scenario"] for r in rows))
        wins = 0
        for sc in scenarios:          # among the paper's controllers (NMPC is not in the paper)
            cell = {r["controller"]: r["mae_mm"] for r in rows
                    if r["scenario"] == sc and r["controller"] in ("mpc", "rnn", "ifc", "adapj")}
            wins += min(cell, key=lambda k: cell[k]) == "adapj"
        add("Table 4.2", "AdapJ has the lowest MAE in every row (10 of 10 in the paper)",
            f"{wins} of {len(scenarios)} rows", wins == len(scenarios))
        mae = {(r["scenario"], r["controller"]): r["mae_mm"] for r in rows}
        for task in ("spiral", "star"):
            key10, key8 = f"{task}-10Hz", f"{task}-8Hz"
            if (key10, "rnn") in mae and (key8, "rnn") in mae:
                ratio_rnn = mae[(key8, "rnn")] / mae[(key10, "rnn")]
                ratio_aj = mae[(key8, "adapj")] / mae[(key10, "adapj")]
                add("Table 4.2", f"{task}: at 8 Hz RNN's error grows far more than AdapJ's "
                    "(paper: 4.2x and 1.1x)", f"RNN {ratio_rnn:.2f}x, AdapJ {ratio_aj:.2f}x",
                    ratio_rnn > 2 * ratio_aj)
    f44 = _load(out, "fig4.4")
    if f44:
        rounds = {r["round"]: r["mae_mm"] for r in f44["rounds"]}
        add("Fig. 4.4", "AdapJ's error returns to the free level after the disturbance (round 3)",
            f"round 3 / round 1 = {rounds[3] / rounds[1]:.2f}", rounds[3] / rounds[1] < 1.2)
        add("Fig. 4.4", "AdapJ's error returns to the free level once the obstacle is removed (round 5)",
            f"round 5 / round 1 = {rounds[5] / rounds[1]:.2f}", rounds[5] / rounds[1] < 1.2)
    return claims


def write_claims(out) -> list[Path]:
    """``out/claims.json`` and ``out/claims.md`` from :func:`check_claims`."""
    out = Path(out)
    claims = check_claims(out)
    (out / "claims.json").write_text(json.dumps(claims, indent=2) + "\n")
    lines = ["| source | the paper's claim | ours | agrees |", "|---|---|---|---|"]
    for c in claims:
        agree = "–" if c["agrees"] is None else ("yes" if c["agrees"] else "no")
        lines.append(markdown_row([c["source"], c["claim"], c["ours"], agree]))
    (out / "claims.md").write_text("\n".join(lines) + "\n")
    return [out / "claims.json", out / "claims.md"]
