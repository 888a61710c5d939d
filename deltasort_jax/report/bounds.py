"""The report section of the optimal-bounds study (:mod:`deltasort_jax.studies.bounds`).

Rendering only: the gains and their intervals come from ``bounds_summary.json``, the
paper's gains from :mod:`deltasort_jax.studies.paper`.
"""

from __future__ import annotations

import math
from pathlib import Path

from ..studies.bounds import SUMMARY
from ..studies.paper import PAPER_GAINS_PCT
from ..studies.strategies import ORDER_TAG
from .sections import section_md


def _fmt_ci(x) -> str:
    """A gain ``[mean, lo, hi]`` (%) as ``mean [lo, hi]`` (the mean alone without an interval)."""
    m, lo, hi = x
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if math.isfinite(lo) else f"{m:.2f}"


def _render(s: dict) -> str:
    res = s["results"]
    moving = ", ".join(f"{v:g}" for v in sorted({d["belt_speed_mm_s"] for d in res.values()} - {0.0}))
    lines = [
        "## How much headroom has any planner? (optimal bounds)",
        "",
        f"Scene `{s['scene']}`, {s['beats']} random single beats (seed {s['seed']}), the same layouts for "
        "every method. Gains are `(BT_FS - BT_X) / BT_FS` in %, mean over beats with a 95 % t-interval. "
        "At speed 0 the assignment optimum is the exact best beat time over all 60! pick orders; at "
        f"{moving} mm/s the optimum lies between the best achieved schedule and the lower bound.",
        "",
        "| order | belt mm/s | BT FS s | GRS-NC gain % | GRS gain % | GES gain % | optimum / best achieved gain % "
        "| lower-bound gain % (max possible) | paper GRS / GES % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in res.values():
        tag = ORDER_TAG[d["order"]]
        ga = "n/a"
        if "gain_ga_pct" in d:
            ga = _fmt_ci(d["gain_ga_pct"]) + f" (n={d['ga_beats']}"
            ga += f"; optimum on them {d['gain_opt_on_ga_beats_pct']:.2f})" if "gain_opt_on_ga_beats_pct" in d else ")"
        best = d.get("gain_opt_exact_pct", d.get("gain_best_known_pct"))
        lines.append(
            f"| {d['order']} | {d['belt_speed_mm_s']:g} | {d['mean_bt_fs_s']:.3f} | "
            f"{_fmt_ci(d['gain_greedy_nc_pct'])} | {_fmt_ci(d['gain_greedy_pct'])} | {ga} | "
            f"{_fmt_ci(best)} | {_fmt_ci(d['gain_lower_bound_pct'])} | "
            f"{PAPER_GAINS_PCT['GRS' + tag]:.2f} / {PAPER_GAINS_PCT['GES' + tag]:.2f} |"
        )
    lines.append("")
    for d in res.values():
        tag = ORDER_TAG[d["order"]]
        ub = d["gain_lower_bound_pct"][0]
        paper = PAPER_GAINS_PCT["GRS" + tag]
        verdict = "within" if ub >= paper else "beyond"
        lines.append(
            f"- Order {tag} at {d['belt_speed_mm_s']:g} mm/s: no pick order can gain more than "
            f"{ub:.2f} % over FS on average in this scene (lower bound), so the paper's GRS{tag} gain of "
            f"{paper:.2f} % is {verdict} reach; our GRS gains {d['gain_greedy_pct'][0]:.2f} %. GRS (lambda = "
            f"{s['lambda']:g}) and GRS-NC give the same beat time in "
            f"{100 * d['share_beats_grs_equals_grs_nc']:.0f} % of the beats (f of eq. 12 is 0 for x >= 0, and a "
            "single beat's items rarely pass x = 0)."
        )
    lines.append("")
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the bounds study, from ``out_dir/bounds_summary.json``."""
    return section_md(out_dir, SUMMARY, "Optimal bounds", "bound", _render)
