"""The report section and figure of the continuous fixed-drop-off study
(:mod:`deltasort_jax.studies.han_continuous`). Rendering only: every number comes from
``han_continuous_summary.json`` and ``han_continuous.csv``."""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure

from ..files import atomic_savefig
from ..studies.han_continuous import SUMMARY
from .sections import read_summary, section_md

FIGURE = "figures/han_continuous.png"


def plot(out_dir: str | Path, s: dict) -> str:
    """Draw throughput and loss rate against the arrival rate, one line per policy."""
    out = Path(out_dir)
    fig = Figure(figsize=(11, 4))
    ax = fig.subplots(1, 2)
    for name, rows in s["policies"].items():
        r = [x["rate_per_s"] for x in rows]
        ax[0].errorbar(r, [x["throughput_per_min"] for x in rows],
                       yerr=[[x["throughput_per_min"] - x["ci"][0] for x in rows],
                             [x["ci"][1] - x["throughput_per_min"] for x in rows]], fmt="o-", capsize=2, label=name)
        ax[1].plot(r, [100 * x["loss_rate"] for x in rows], "o-", label=name)
    ax[0].plot([0, max(r)], [0, 60 * max(r)], "k:", lw=1, label="arrivals")
    ax[0].set_xlabel("arrival rate, items/s")
    ax[0].set_ylabel("items picked per minute (mean, 95 %)")
    ax[0].set_title(f"throughput, one drop-off point, belt {s['belt_speed_mm_s']:g} mm/s")
    ax[1].set_xlabel("arrival rate, items/s")
    ax[1].set_ylabel("items lost, %")
    ax[1].set_title("loss rate")
    for a in ax:
        a.legend(fontsize=7)
    fig.tight_layout()
    (out / "figures").mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, out / FIGURE, dpi=110)
    return FIGURE


def _vs_best(s: dict, names, i: int) -> str:
    """FIFO's throughput at rate index ``i`` beside the best policy's (both from the summary)."""
    rows = {n: s["policies"][n][i]["throughput_per_min"] for n in names}
    best = max(rows, key=rows.get)
    return (f"{rows['FIFO']:.1f} items/min against the best's {rows[best]:.1f} ({best})" if "FIFO" in rows
            else "(no FIFO run)")


def _pct(x) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:+.1f} %"


def _render(s: dict, out: Path) -> str:
    figure = plot(out, s)
    size = s["sizes"]
    names = list(s["policies"])
    rates = [x["rate_per_s"] for x in s["policies"][names[0]]]
    lines = [
        "## Look-ahead planners in continuous runs (one drop-off point)",
        "",
        f"Han, Feng & Yu's continuous setting in this engine's physics: the `{s['scene']}` preset, belt at "
        f"{s['belt_speed_mm_s']:g} mm/s, Poisson arrivals, one robot that may take any item of its window (the "
        f"line's window scope with K = 1); {size['streams']} streams of {size['beats']} x {s['items_per_beat']} items per "
        "rate, the same "
        "streams for every policy. Throughput is items picked per minute of the run.",
        "",
        "| rate /s | " + " | ".join(names) + " |",
        "| --- | " + " | ".join("---" for _ in names) + " |",
    ]
    for i, rate in enumerate(rates):
        cells = [f"{s['policies'][n][i]['throughput_per_min']:.1f} ({100 * s['policies'][n][i]['loss_rate']:.1f} %)"
                 for n in names]
        lines.append(f"| {rate:g} | " + " | ".join(cells) + " |")
    lines += ["", "(items/min, in brackets the share of items lost)", ""]
    anchor = s["anchor_rate_per_s"]
    lines += ["| planner | over | largest gain | at rate /s | gain at the anchor rate |", "| --- | --- | --- | --- | --- |"]
    for name, per in s["gains"].items():
        for base, g in per.items():
            lines.append(f"| {name} | {base} | {_pct(g['largest_gain'])} | {g['at_rate_per_s']:g} | "
                         f"{_pct(g['gain_at_anchor'])} |")
    lines += [
        "",
        f"The anchor rate ({anchor if anchor is not None else 'none'} items/s) is the highest rate at which some "
        f"policy still loses under 1 % of the items; Han et al. report about {100 * s['han']['over_nearest']:.0f} % "
        f"more throughput than nearest-first and up to {100 * s['han']['over_fifo']:.0f} % more than FIFO at high "
        "rates, with FIFO best at low rates. Here, at the lowest rate FIFO picks "
        + _vs_best(s, names, 0) + "; at the highest " + _vs_best(s, names, -1)
        + f" (FIFO {'is' if s['fifo_worst_at_highest_rate'] else 'is not'} the worst there).",
        "",
    ]
    best = {base: max((g[base]["largest_gain"] for g in s["gains"].values() if base in g), default=None)
            for base in ("FIFO", "nearest")}
    short = [base for base, han in (("nearest", s["han"]["over_nearest"]), ("FIFO", s["han"]["over_fifo"]))
             if best[base] is not None and best[base] < han]
    if short:
        top = rates[-1]
        losses = ", ".join(f"{n} {100 * s['policies'][n][-1]['loss_rate']:.0f} %" for n in names)
        lines += [
            f"The largest gains here ({', '.join(f'{_pct(best[b])} over {b}' for b in short)}) are below Han's. In "
            "this physics every pick with one drop-off point costs two moves, and the move time grows slowly with "
            "the distance (bow path and modified trapezoid: "
            + ", ".join(f"{d} mm in {t:.3f} s" for d, t in s["move_s"].items())
            + f"; dwells {s['dwell_s']:.3f} s per pick), so the pick order changes a cycle by tens of milliseconds; "
            f"what a planner can still win is items not lost, which matters near capacity, where at {top:g} items/s "
            f"every policy loses many ({losses}).",
            "",
        ]
    if figure:
        lines += [f"![continuous fixed drop-off]({figure})", ""]
    lines.append(f"(wall time {s['wall_s']:.0f} s)")
    lines.append("")
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the continuous fixed-drop-off study (draws its figure)."""
    out = Path(out_dir)
    title = "Look-ahead planners in continuous runs (one drop-off point)"
    if read_summary(out, SUMMARY) is None:
        return section_md(out, SUMMARY, title, "reproduce --steps han_continuous", lambda s: "")
    return section_md(out, SUMMARY, title, "reproduce --steps han_continuous", lambda s: _render(s, out))
