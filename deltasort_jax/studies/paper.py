"""The paper's published numbers (Zhang et al. 2018) and its experimental protocol.

Every number of the paper that the studies compare against or the report prints lives
here: Tables 2-4 as machine-readable CSVs (``deltasort_jax/data/table{2,3,4}.csv``,
copied from the paper), the matching speeds, gains and planning times of its text,
and which strategies and belt speeds each table uses.
"""

from __future__ import annotations

import math
from importlib import resources

import pandas as pd

TABLE2_STRATEGIES = ("FS1", "GES1", "GRS1", "FS2", "GES2", "GRS2")


TABLE2_EXTRA = ("GRS1NC", "GRS2NC")  # not in the paper's Table 2; their BT feeds L_beat / BT


TABLE3_STRATEGIES = ("FS1", "GRS1", "FS2", "GRS2")


TABLE3_SPEEDS = (6.0, 6.5, 7.0, 7.5, 8.0, 8.5)


TABLE4_STRATEGIES = ("FS1", "GRS1NC", "GRS1", "FS2", "GRS2NC", "GRS2")


TABLE4_SPEEDS = (6.5, 7.0, 7.14, 7.41, 7.5, 7.72, 8.0, 8.5)


MATCHING_STRATEGIES = TABLE4_STRATEGIES


# The paper's matching speeds ("Numerical examples", the paragraph after Table 4):
# 7.14 mm/s for FS1 and FS2, 7.41 GRS1NC, 7.5 GRS1, 7.72 GRS2NC, 8.0 GRS2.
PAPER_MATCHING_SPEED = {"FS1": 7.14, "FS2": 7.14, "GRS1NC": 7.41, "GRS1": 7.5,
                        "GRS2NC": 7.72, "GRS2": 8.0}
# Table 2's mean gains over FS of the same order, %
PAPER_GAINS_PCT = {"GRS1": 5.18, "GES1": 9.87, "GRS2": 10.32, "GES2": 10.61}
# numbers quoted in the paper's text, with our note on each (rendered by the report)
PAPER_TEXT_NUMBERS = (
    ("FS1 / FS2 belt travel per beat at 7 mm/s (text)", "196.21 / 196.7 mm", "Table 3 lists 196.24 / 196.74"),
    ("matching speeds from Table 3 (text)", "FS1 7.0, GRS1 7.5, FS2 7.0, GRS2 8.0 mm/s", "L_beat / BT"),
    ("gain in matching speed (text)", "GRS1 7.14 %, GRS2 14.28 %", "(7.5 - 7) / 7 and (8 - 7) / 7"),
    ("matching speeds from Table 4 (text)", "FS1/FS2 7.14, GRS1NC 7.41, GRS1 7.5, GRS2NC 7.72, GRS2 8.0 mm/s",
     "see the matching-speed table"),
    ("ST_GRS1/60, ST_GRS2/60 (text)", "0.00171, 0.00136 s", "0.0996/60 = 0.00166 s: the text's 0.00136 is a slip"),
    ("ST_GES1, ST_GES2 (text)", "21.26, 21.58 s", "Table 2 has 21.85 s for GES2"),
    ("cycle budget", "0.4286 s", "60/140"),
)
# planning times quoted in the text (s): GRS per step, GES per beat
PAPER_ST_TEXT = {"GRS1_per_step": 0.00171, "GRS2_per_step": 0.00136, "GES1_per_beat": 21.26, "GES2_per_beat": 21.58}
CYCLE_BUDGET_S = 60.0 / 140.0  # the paper's planning budget per step (60 items at 140 picks/min)


def paper_table(n: int, as_str: bool = False) -> pd.DataFrame:
    """Table ``n`` (2, 3 or 4) of the paper from ``deltasort_jax/data`` (as printed)."""
    path = resources.files("deltasort_jax") / "data" / f"table{n}.csv"
    with resources.as_file(path) as p:
        return pd.read_csv(p, dtype=str, keep_default_na=False) if as_str else pd.read_csv(p)


def paper_table2_stats() -> dict[str, dict[str, float]]:
    """Per strategy of Table 2: mean BT, SD, mean gain P, mean ST (NaN where absent)."""
    t2 = paper_table(2).set_index("beat")
    out = {}
    for s in TABLE2_STRATEGIES:
        row = {"mean": t2.loc["mean", f"BT_{s}_s"], "sd": t2.loc["sd", f"BT_{s}_s"],
               "gain": math.nan, "st": math.nan}
        if not s.startswith("FS"):
            row["gain"] = t2.loc["mean", f"P_{s}_pct"]
            row["st"] = t2.loc["mean", f"ST_{s}_s"]
        out[s] = {k: float(v) for k, v in row.items()}
    return out
