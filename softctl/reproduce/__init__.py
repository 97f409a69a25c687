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

REPRODUCTIONS = {"table2.1": reproduce_table2_1, "table4.1": reproduce_table4_1, "fig4.2": reproduce_fig4_2,
                 "table4.2": reproduce_table4_2, "fig4.4": reproduce_fig4_4}
# the plant each reproduction runs on (None: no plant), for --preset
PLANTS = {"table2.1": None, "table4.1": "finger", "fig4.2": "finger", "table4.2": "pneumatic",
          "fig4.4": "pneumatic"}

__all__ = ["REPRODUCTIONS", "PLANTS", "reproduce_table2_1", "reproduce_table4_1", "reproduce_fig4_2", "reproduce_table4_2",
           "reproduce_fig4_4"]
