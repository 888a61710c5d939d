"""The report section and figure of the line study (:mod:`deltasort_jax.studies.line`).

Rendering only: every number comes from the files the study wrote (``line_summary.json``,
``line_matching_speed.csv``, ``line_overload.csv``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from ..files import atomic_savefig, read_csv_columns
from ..studies.line import SUMMARY
from .sections import read_summary, section_md

FIGURE = "figures/line.png"


def plot(out_dir: str | Path) -> str | None:
    """Draw ``figures/line.png``: matching speed against K per rule (median, 5-95 %), and the
    utilisation per robot at overload (None where the CSVs are missing)."""
    out = Path(out_dir)
    if not (out / "line_matching_speed.csv").exists() or not (out / "line_overload.csv").exists():
        return None
    ms = read_csv_columns(out / "line_matching_speed.csv", ())
    ov = read_csv_columns(out / "line_overload.csv", ())
    fig = Figure(figsize=(13, 4.5))
    ax = fig.subplots(1, 2)
    one = float(ms[(ms.robots == 1) & (ms.rule == "free")]["matching_speed_mm_s"].median())
    ks = np.sort(ms.robots.unique())
    ax[0].plot(ks, ks * one, "k:", lw=1, label="K x one robot (window)")
    rules = list(dict.fromkeys(ms.rule))
    for i, rule in enumerate(rules):
        g = ms[(ms.rule == rule) | ((ms.robots == 1) & (ms.rule == "free") & (rule != "beat"))]
        q = g.groupby("robots")["matching_speed_mm_s"].quantile([0.05, 0.5, 0.95]).unstack()
        x = q.index.to_numpy() + 0.04 * (i - len(rules) / 2)
        ax[0].errorbar(x, q[0.5], yerr=[q[0.5] - q[0.05], q[0.95] - q[0.5]], fmt="o-", capsize=3, label=rule)
    ax[0].set_xlabel("robots K")
    ax[0].set_ylabel("matching speed, mm/s (median, 5-95 %)")
    ax[0].set_title("line matching speed by rule")
    ax[0].set_xticks(ks)
    ax[0].legend(fontsize=7)
    util = [c for c in ov.columns if c.startswith("utilisation_r")]
    kmax = int(ov.robots.max())
    sub = ov[ov.robots == kmax]
    width = 0.8 / max(len(util[:kmax]), 1)
    for r, col in enumerate(util[:kmax]):
        ax[1].bar(np.arange(len(sub)) + r * width, 100 * sub[col], width, label=f"robot {r}")
    ax[1].set_xticks(np.arange(len(sub)) + 0.4 - width / 2)
    ax[1].set_xticklabels(sub.rule, rotation=30, fontsize=8)
    ax[1].set_ylabel("busy, % of the run")
    ax[1].set_title(f"utilisation per robot at {float(sub.speed_mm_s.iloc[0]):.1f} mm/s (K = {kmax}, overload)")
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    (out / "figures").mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, out / FIGURE, dpi=110)
    return FIGURE


def _f(x, nd=2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _render(s: dict, out_dir: Path) -> str:
    figure = plot(out_dir)
    size = s["sizes"]
    one = s["single_robot_mm_s"]
    lines = [
        "## A line of robots",
        "",
        f"K robots one workspace length ({s['spacing_mm']:g} mm) apart on one belt, every robot `{s['policy']}`, the "
        f"paper's streams ({size['streams']} streams of {size['beats']} beats; the matching speed of a stream is the "
        f"largest belt speed with no lost item, bisection with {size['iters']} steps, final bracket "
        + ", ".join(f"K = {k}: {_f(r)} mm/s" for k, r in s["resolution_mm_s"].items())
        + "). `quota` uses the upstream-heavy shares "
        + "; ".join(f"K = {k}: " + " / ".join(f"{q:.2f}" for q in qs) for k, qs in s["quota_shares"].items())
        + ". `beat` is the paper's beat convention "
        "(beat k to the k-th box opened on the line); the other rules share a window scope (any robot may take any "
        "item in its window that the rule gives it; `docs/line.md`). One robot: "
        f"{_f(one['window'])} mm/s in the window scope, {_f(one['beat'])} mm/s in the beat scope "
        "(these streams are short: the 50-beat matching speed of one robot is lower, see Table 4).",
        "",
        "| K | rule | median mm/s | 5-95 % | x one robot (same scope) | of K x one robot | streams out of bracket |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for d in s["matching_speed"].values():
        lines.append(f"| {d['robots']} | {d['rule']} | {_f(d['median'])} | {_f(d['p5'])}-{_f(d['p95'])} | "
                     f"{_f(d['ratio_to_one'])} | {100 * d['of_k_times_one']:.0f} % | {d.get('out_of_bracket', 0)} |")
    lines += ["", "(a stream out of the bisection's bracket counts as the bracket's end: below it, the lower end "
              "is an upper bound of its matching speed)"]
    lines.append("")
    best = s["best_rule"]
    goal = []
    for k, need in (("2", 1.8), ("3", 2.7)):
        if k in best:
            b = best[k]
            verdict = "reached" if b["ratio_to_one"] >= need else "not reached"
            goal.append(f"K = {k}: best rule `{b['rule']}`, {_f(b['ratio_to_one'])}x the better single robot "
                        f"(goal {need}x: {verdict})")
    if goal:
        lines += ["Goals: " + "; ".join(goal) + ".", ""]
    lines += ["**Robots needed against belt speed** (the fewest robots whose 5th-percentile matching speed reaches "
              "the speed, with the best rule for that K):", "", "| belt speed mm/s | robots | rule |", "| --- | --- | --- |"]
    kmax = max(int(k) for k in best)
    for r in s["robots_needed"]:
        k = r["robots_needed"]
        found = isinstance(k, (int, float)) and math.isfinite(k)
        lines.append(f"| {_f(r['belt_speed_mm_s'])} | {int(k) if found else f'more than {kmax}'} | "
                     f"{r['rule'] if found else '-'} |")
    lines += ["", f"**Overload** (every rule at {s['overload_factor']:g}x the best rule's median matching speed for that K; "
              "with perfect "
              "sensing every lost item is `passed`):", "",
              "| K | rule | speed mm/s | loss rate | utilisation per robot | share of picks per robot |",
              "| --- | --- | --- | --- | --- | --- |"]
    for r in s["overload"]:
        k = r["robots"]
        util = " / ".join(f"{100 * r[f'utilisation_r{i}']:.0f} %" for i in range(k))
        share = " / ".join(f"{100 * r[f'share_r{i}']:.0f} %" for i in range(k))
        lines.append(f"| {k} | {r['rule']} | {_f(r['speed_mm_s'])} | {100 * r['loss_rate']:.2f} % | {util} | {share} |")
    lines.append("")
    if s["winners"]:
        dens = sorted({w["density_per_m"] for w in s["winners"]})
        ks = sorted({w["robots"] for w in s["winners"]})
        rules = list(dict.fromkeys(w["rule"] for w in s["winners"]))
        lines += ["**Which rule wins where** (median matching speed, mm/s; the winner in bold; the paper density from "
                  f"the streams above, the others from {size['density_streams']} streams of {size['density_beats']} "
                  "beats):", "",
                  "| density /m | K | " + " | ".join(rules) + " |", "| --- | --- | " + " | ".join("---" for _ in rules) + " |"]
        for d in dens:
            for k in ks:
                cells = []
                for rule in rules:
                    w = [x for x in s["winners"] if x["density_per_m"] == d and x["robots"] == k and x["rule"] == rule]
                    if not w:
                        cells.append("-")
                        continue
                    v = _f(w[0]["median_matching_speed_mm_s"])
                    cells.append(f"**{v}**" if w[0]["winner"] else v)
                lines.append(f"| {d:g} | {k} | " + " | ".join(cells) + " |")
        lines.append("")
    if figure:
        lines += [f"![line]({figure})", ""]
    lines.append(f"(wall time {s['wall_s']:.0f} s)")
    lines.append("")
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the line study (draws its figure)."""
    out = Path(out_dir)
    if read_summary(out, SUMMARY) is None:
        return section_md(out, SUMMARY, "A line of robots", "reproduce --steps line", lambda s: "")
    return section_md(out, SUMMARY, "A line of robots", "reproduce --steps line", lambda s: _render(s, out))
