"""The paper's results regenerated in simulation: ``softctl reproduce NAME --out DIR``.

Each reproduction prints our numbers beside the paper's and writes them as
JSON (``{"rows": [...], "paper": {"rows": [...]}}``), a Markdown table and
its figure. Whatever comes out is reported as it is.
"""

from __future__ import annotations

from .fig4_2 import reproduce_fig4_2
from .fig4_4 import reproduce_fig4_4
from .table2_1 import reproduce_table2_1
from .table4_1 import reproduce_table4_1
from .table4_2 import reproduce_table4_2
from .twins import reproduce_twins

REPRODUCTIONS = {"table2.1": reproduce_table2_1, "table4.1": reproduce_table4_1, "fig4.2": reproduce_fig4_2,
                 "table4.2": reproduce_table4_2, "fig4.4": reproduce_fig4_4, "twins": reproduce_twins}
# the plant each reproduction runs on (None: no plant), for --preset
PLANTS = {"table2.1": None, "table4.1": "finger", "fig4.2": "finger", "table4.2": "pneumatic",
          "fig4.4": "pneumatic", "twins": None}
# what `reproduce all` runs: the paper's results (twins is softctl's own check, not the paper's)
PAPER = ("table2.1", "table4.1", "fig4.2", "table4.2", "fig4.4")

__all__ = ["REPRODUCTIONS", "PLANTS", "PAPER", "reproduce_twins", "reproduce_table2_1", "reproduce_table4_1", "reproduce_fig4_2", "reproduce_table4_2",
           "reproduce_fig4_4"]
