"""The report section of the lambda study (:mod:`deltasort_jax.studies.lambda_search`).

Rendering only: the matching speeds, total times and misses come from
``lambda_summary.json``, which also carries the paper's matching speeds it compares
against (from :data:`deltasort_jax.studies.paper.PAPER_MATCHING_SPEED`).
"""

from __future__ import annotations

from pathlib import Path

from ..studies.lambda_search import SUMMARY
from .sections import section_md


def _render(s: dict) -> str:
    lines = [
        "## Tuning lambda (eqs. 11-12)",
        "",
        f"Scene `{s['scene']}`: exact continuous runs of {s['beats_per_run']} beats, {s['streams']} random "
        f"streams, lambda in {s['lambdas']} (0 = GRS-NC), belt speeds {s['speeds_mm_s'][0]:g}-"
        f"{s['speeds_mm_s'][-1]:g} mm/s, one compiled program. Matching speed = largest grid speed below "
        "the first speed with a missed item (mean over streams). The gradient tuner optimises log lambda "
        f"with Adam ({s['tuner_steps']} steps) on the softmin surrogate; its lambda is then scored with the "
        "exact simulator.",
        "",
        "| strategy | lambda grid best | matching speed (grid best) | lambda optax | matching speed (optax, exact) "
        "| matching speed lambda=0 | total time @ ref speed: grid / optax / lambda=0 (s) | paper |",
        "|---|---|---|---|---|---|---|---|",
    ]
    paper = s["paper_matching_speed_mm_s"]
    for strat, d in s["results"].items():
        lines.append(
            f"| {strat} | {d['lambda_grid_best']:g} | {d['matching_speed_grid_best_mm_s']:.2f} | "
            f"{d['lambda_optax']:.3g} | {d['matching_speed_optax_mm_s']:.2f} | "
            f"{d['matching_speed_lambda0_mm_s']:.2f} | {d['total_time_at_reference_grid_best_s']:.1f} / "
            f"{d['total_time_at_reference_optax_s']:.1f} / {d['total_time_at_reference_lambda0_s']:.1f} "
            f"(@ {d['reference_speed_mm_s']:g} mm/s) | {strat}NC {paper[strat + 'NC']}, {strat} {paper[strat]} |"
        )
    lines.append("")
    for strat, r in s["matching_speed_range_over_lambda"].items():
        d = s["results"][strat]
        gain = d["matching_speed_grid_best_mm_s"] - d["matching_speed_lambda0_mm_s"]
        lines.append(
            f"- {strat}: over the lambda grid the mean matching speed ranges {r['min_mm_s']:.2f}-"
            f"{r['max_mm_s']:.2f} mm/s; the best lambda gains {gain:+.2f} mm/s over GRS-NC (lambda = 0). "
            f"The paper's cost function gained {paper[strat] - paper[strat + 'NC']:+.2f} mm/s. Just past every "
            f"lambda's matching speed ({d['speed_above_reference_mm_s']:g} mm/s) a run misses on average "
            f"{d['misses_above_reference_lambda0']:.1f} items with lambda = 0, "
            f"{d['misses_above_reference_grid_best']:.1f} with the grid's best lambda, "
            f"{d['misses_above_reference_optax']:.1f} with the tuned lambda and "
            f"{d['misses_above_reference_fewest']:.1f} with lambda = {d['lambda_fewest_misses_above_reference']:g} "
            "(fewest)."
        )
    lines.append("")
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the lambda study, from ``out_dir/lambda_summary.json``."""
    return section_md(out_dir, SUMMARY, "Tuning lambda", "tune-lambda", _render)
