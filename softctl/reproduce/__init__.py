"""The paper's results regenerated in simulation: ``softctl reproduce NAME --out DIR``.

Each reproduction prints our numbers beside the paper's and writes them as
JSON (``{"rows": [...], "paper": {"rows": [...]}}``), a Markdown table and
its figure. Whatever comes out is reported as it is.
"""

from __future__ import annotations

from .table4_1 import reproduce_table4_1

REPRODUCTIONS = {"table4.1": reproduce_table4_1}

__all__ = ["REPRODUCTIONS", "reproduce_table4_1"]
