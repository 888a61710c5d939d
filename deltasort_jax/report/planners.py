"""The report sections of the look-ahead planner studies (issue 12).

Rendering only: the numbers come from the studies' summaries
(:mod:`deltasort_jax.studies.han_oneshot`, :mod:`deltasort_jax.studies.planners_decision`);
the Pareto figure (gain against decision time) is drawn from them.
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure

from ..files import atomic_savefig
from ..studies.han_oneshot import SUMMARY as ONESHOT
from ..studies.planners_decision import SUMMARY as DECISION
from ..studies.planners_paper import SUMMARY as PAPER
from .sections import section_md

PARETO_PNG = "planners_pareto.png"


def _ci(m, lo, hi, digits=2) -> str:
    if m is None or not math.isfinite(m):
        return "n/a"
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def _oneshot(s: dict) -> str:
    rows = s["rows"]
    inst = ", ".join(f"{k}: {v}" for k, v in s["instances"].items())
    lines = [
        "## Look-ahead planners 1: one-shot instances, one drop-off point",
        "",
        f"Scene `{s['scene']}` (drop-off at {tuple(s['dropoff_xy_mm'])} mm, the workspace as the reachable window), "
        f"belt {s['belt_speed_mm_s']:g} mm/s; instances per n: {inst} (seed {s['seed']}); the GA "
        f"({s['ga']['pop_size']} x {s['ga']['generations']}) on the first {s['ga_instances']} at n = "
        f"{', '.join(str(n) for n in s.get('ga_ns', s['ns']))}. Every number is the "
        "engine's replay. `exact` is the optimum (most items picked, then least time): time over it "
        "`100 (mean T - mean T_exact) / mean T_exact` % (paired 95 % interval), extra items lost per instance, "
        "share of instances solved optimally. A method that loses more items may finish earlier (negative time).",
        "",
        "| n | method | instances | time over exact % | extra items lost | mean lost | optimal % | wall ms / instance |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        wall = r.get("wall_s_per_instance")
        wall_txt = f"{1e3 * wall:.2f}" if wall is not None and math.isfinite(wall) else ""
        lines.append(
            f"| {r['n_items']} | {r['method']} | {r['instances']} | "
            f"{_ci(r['time_over_exact_pct'], r['ci95_low_pct'], r['ci95_high_pct'], 3)} | "
            f"{_ci(r['extra_misses'], r['extra_misses_ci95_low'], r['extra_misses_ci95_high'], 3)} | "
            f"{r['mean_misses']:.3f} | {100 * r['share_optimal']:.1f} | {wall_txt} |")
    lo, hi = s["han_greedy_over_opt_pct"]
    dp9 = [r for r in rows if r["method"] == "dp W=9"]
    lines += ["", f"Han et al.'s anchors: greedy {lo:g}-{hi:g} % more time than the optimum; the windowed DP "
              f"(W = 9) within {s['han_dp_within_pct']:g} %."]
    if dp9:
        cfg = s.get("dp")
        how = (f" (base {cfg['base']}, tail {cfg['tail']}, tail horizon {cfg['tail_horizon']}"
               f"{', shifts ' + str(cfg['shifts']) if 'shifts' in cfg else ''})" if cfg else "")
        over = ", ".join(f"{r['time_over_exact_pct']:.3f} % at n = {r['n_items']}" for r in dp9)
        extra = max(r["extra_misses"] for r in dp9)
        opt = [100 * r["share_optimal"] for r in dp9]
        lines.append(f"Here `dp` W = 9{how} takes {over} over the optimum's time (negative where it loses more "
                     f"items), loses at most {extra:.3f} more items per instance, and finds the optimum on "
                     f"{min(opt):.1f}-{max(opt):.1f} % of the instances.")
    exact = {r["n_items"]: r["wall_s_per_instance"] for r in rows if r["method"] == "exact"}
    if exact:
        lines.append("`exact` wall time per instance (batched, this machine): "
                     + ", ".join(f"n = {n}: {1e3 * w:.1f} ms" for n, w in exact.items()) + ".")
    lines.append("")
    return "\n".join(lines)


def _paper(s: dict) -> str:
    lines = [
        "## Look-ahead planners 3: the paper's scene",
        "",
        f"Scene `{s['scene']}`, {s['beats']} random single beats (seed {s['seed']}) at {s['belt_speed_mm_s']:g} mm/s, "
        "the same beats for every method. Gain over FS `100 (mean BT_FS - mean BT_X) / mean BT_FS` % with the paired "
        "95 % interval; planning wall time per beat batched, compilation excluded. GES and the optimum: sections "
        "Table 2 and Optimal bounds.",
        "",
        "| order | method | mean beat time s | gain over FS % | misses | wall ms / beat |",
        "|---|---|---|---|---|---|",
    ]
    for r in s["rows"]:
        wall = r.get("wall_s_per_beat")
        wall_txt = f"{1e3 * wall:.1f}" if wall is not None and math.isfinite(wall) else ""
        lines.append(f"| {r['order']} | {r['method']} | {r['mean_beat_time_s']:.3f} | "
                     f"{_ci(r['gain_over_fs_pct'], r['ci95_low_pct'], r['ci95_high_pct'], 3)} | {r['misses']} | "
                     f"{wall_txt} |")
    lines.append("")
    return "\n".join(lines)


def _pareto(out_dir: Path, s: dict) -> str | None:
    rows = [r for r in s["rows"] if r.get("gain_over_fs_pct") is not None]
    if not rows:
        return None
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for scene in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == scene]
        ax.scatter([r["p50_ms"] for r in rs], [r["gain_over_fs_pct"] for r in rs], label=scene)
        for r in rs:
            ax.annotate(r["setting"], (r["p50_ms"], r["gain_over_fs_pct"]), fontsize=7)
    ax.axvline(1e3 * s["budget_s"], color="k", ls="--", lw=0.8, label="real-time budget")
    ax.set_xscale("log")
    ax.set_xlabel("decision time p50, ms (batch 1)")
    ax.set_ylabel("beat time gain over FS, %")
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_savefig(fig, out_dir / PARETO_PNG, dpi=120)
    return PARETO_PNG


def _decision(out_dir: Path, s: dict) -> str:
    lines = [
        "## Look-ahead planners 4: decision time",
        "",
        f"One line (batch 1), each decision one jitted call after a warm-up, {s['beats']} beat(s) per setting on "
        f"`{s['device']}`; budget {1e3 * s['budget_s']:.1f} ms per pick cycle (60 / 140 s). `exact` plans once per "
        "beat (its time is per beat). Gain: beat time over FS on the same beats (a few beats; rough), with the "
        "items lost beside it.",
        "",
        "| scene | setting | decisions | p50 ms | p99 ms | max ms | real-time | beat time s | lost | FS beat time s "
        "| FS lost | gain over FS % |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in s["rows"]:
        lines.append(
            f"| {r['scene']} | {r['setting']} | {r['decisions']} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | "
            f"{r['max_ms']:.3f} | {'yes' if r['real_time'] else '**not real-time**'} | "
            f"{r['mean_beat_time_s']:.3f} | {r['mean_misses']:.2f} | {r['fs_mean_beat_time_s']:.3f} | "
            f"{r['fs_mean_misses']:.2f} | {r['gain_over_fs_pct']:.2f} |")
    png = _pareto(out_dir, s)
    if png:
        lines += ["", f"![gain against decision time]({png})"]
    lines.append("")
    return "\n".join(lines)


def oneshot_md(out_dir: str | Path) -> str:
    """Markdown section of study 1, from ``out_dir/han_oneshot_summary.json``."""
    return section_md(out_dir, ONESHOT, "Look-ahead planners 1: one-shot instances", "reproduce --steps han_oneshot",
                      _oneshot)


def paper_md(out_dir: str | Path) -> str:
    """Markdown section of study 3, from ``out_dir/planners_paper_summary.json``."""
    return section_md(out_dir, PAPER, "Look-ahead planners 3: the paper's scene", "reproduce --steps planners_paper",
                      _paper)


def decision_md(out_dir: str | Path) -> str:
    """Markdown section of study 4, from ``out_dir/planners_decision_summary.json`` (and its figure)."""
    out_dir = Path(out_dir)
    return section_md(out_dir, DECISION, "Look-ahead planners 4: decision time", "reproduce --steps planners_decision",
                      lambda s: _decision(out_dir, s))
