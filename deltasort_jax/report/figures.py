"""Figures: the analogues of the paper's Figs. 4, 6-9 and of our own analyses.

Rendering only: every number drawn comes from the data files of a results folder
(:mod:`deltasort_jax.studies.figures` writes ``figures_summary.json`` and the
``figures_*.csv`` files; the other studies ``table3.csv``, ``lambda_grid.csv``,
``matching_speed.csv``, ``bounds_ga_history.csv``, ``bounds.csv``), the paper's from
:mod:`deltasort_jax.studies.paper`, strategy colours and orders from
:mod:`deltasort_jax.studies.strategies`. Plotting is matplotlib's object API (no pyplot state), saved as PNG by its Agg
renderer.
:func:`plot_all` writes ``out_dir/figures/*.png``:

* ``fig9_speed.png`` -- mean beat time and belt travel during a beat vs belt speed
  for FS1, GRS1, FS2, GRS2 (Fig. 9 / Table 3), ours beside the paper's;
* ``fig8_bow.png`` -- one bow move (Fig. 8) and its s, v, a, jerk profiles;
* ``layout_sequences.png`` -- a beat's belt, box, items and the pick sequences of
  FS and GRS for both orders (Figs. 4, 6, 7);
* ``lambda_sensitivity.png`` -- from ``lambda_grid.csv``;
* ``matching_speed.png`` -- from ``matching_speed.csv``;
* ``ga_convergence.png`` -- the GA's best-so-far beat time per generation.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..files import atomic_savefig, read_csv_columns
from ..studies.figures import SUMMARY, ga_refs
from ..studies.paper import PAPER_MATCHING_SPEED, TABLE3_STRATEGIES, paper_table
from ..studies.strategies import canonical_index, get_strategy
from .sections import read_summary, section_md

N_ARROWS = 12  # picks drawn per strategy in layout_sequences.png


def fig9_speed(t3: pd.DataFrame, path: Path) -> None:
    """Beat time and belt travel vs belt speed, ours (solid) and the paper's (dashed).

    Args:
        t3: Table 3's columns: strategy, v_conveyor_mm_s, mean_beat_time_s,
            sd_beat_time_s (s), conveyor_distance_mm.
        path: the PNG to write.
    """
    paper = paper_table(3)
    fig = Figure(figsize=(11, 4.2))
    axes = fig.subplots(1, 2)
    for strat in TABLE3_STRATEGIES:
        ours = t3[t3["strategy"] == strat].sort_values("v_conveyor_mm_s")
        pap = paper[paper["strategy"] == strat].sort_values("v_conveyor_mm_s")
        c = get_strategy(strat).color
        if len(ours):
            axes[0].errorbar(ours["v_conveyor_mm_s"], ours["mean_beat_time_s"], yerr=ours["sd_beat_time_s"],
                             color=c, marker="o", capsize=3, label=f"{strat} (ours, ±SD)")
            axes[1].plot(ours["v_conveyor_mm_s"], ours["conveyor_distance_mm"], color=c, marker="o",
                         label=f"{strat} (ours)")
        axes[0].plot(pap["v_conveyor_mm_s"], pap["mean_beat_time_s"], color=c, ls="--", marker="x",
                     label=f"{strat} (paper)")
        axes[1].plot(pap["v_conveyor_mm_s"], pap["conveyor_distance_mm"], color=c, ls="--", marker="x",
                     label=f"{strat} (paper)")
    axes[1].axhline(200.0, color="k", lw=0.8, ls=":", label="one beat of belt (200 mm)")
    axes[0].set(xlabel="belt speed (mm/s)", ylabel="mean beat time (s)", title="Beat time vs belt speed")
    axes[1].set(xlabel="belt speed (mm/s)", ylabel="belt travel during a beat (mm)",
                title="Belt travel per beat (Fig. 9)")
    axes[0].legend(fontsize=7, ncol=2)
    axes[1].legend(fontsize=7, ncol=2)
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def fig8_bow(profile: pd.DataFrame, bow_path: pd.DataFrame, bow: dict, geometry: dict, path: Path) -> None:
    """A bow move (Fig. 8) and its motion-law profiles (eqs. 17-20).

    Args:
        profile: t_s, s_mm, v_mm_s, a_g, j_mm_s3 samples of the move.
        bow_path: x_mm, z_mm points of the path.
        bow: the summary's ``bow`` (path_mm, duration_s).
        geometry: the summary's ``geometry`` (bow_d_mm, h_mm, corner_radius_mm, a_max_g,
            v_max_mm_s).
        path: the PNG to write.
    """
    fig = Figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(2, 4, height_ratios=(1.0, 1.1))
    ax0 = fig.add_subplot(grid[0, :])
    ax0.plot(bow_path["x_mm"], bow_path["z_mm"], "k-")
    ax0.set(xlabel="horizontal distance (mm)", ylabel="height (mm)",
            title=f"Bow path (Fig. 8): d = {geometry['bow_d_mm']:g} mm, h = {geometry['h_mm']:g} mm, "
                  f"R = {geometry['corner_radius_mm']:g} mm; S = {bow['path_mm']:.1f} mm, "
                  f"T = {bow['duration_s'] * 1000:.1f} ms")
    ax0.set_aspect("equal")
    ax0.grid(alpha=0.3)
    t_ms = profile["t_s"] * 1000
    for k, (col, lab) in enumerate((("s_mm", "s (mm)"), ("v_mm_s", "v (mm/s)"), ("a_g", "a (g)"),
                                    ("j_mm_s3", "jerk (mm/s³)"))):
        ax = fig.add_subplot(grid[1, k])
        ax.plot(t_ms, profile[col])
        ax.set(xlabel="t (ms)", ylabel=lab)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Modified trapezoidal motion law: a_max = {geometry['a_max_g']:.2f} g, "
                 f"v_max = {geometry['v_max_mm_s']:g} mm/s")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def layout_sequences(steps: pd.DataFrame, items: pd.DataFrame, summary: dict, path: Path) -> None:
    """One beat's items, the box, and the first picks of each strategy (2 x 2 panels).

    Args:
        steps: one row per (strategy, slot): slot_x_mm, slot_y_mm, item, pick_x_mm,
            pick_y_mm, beat_time_s, in fill order.
        items: x_mm, y_mm of the beat's items at t = 0.
        summary: the figures summary (``geometry``, ``seed``, ``scene``).
        path: the PNG to write.
    """
    g = summary["geometry"]
    x_min, x_max, y_min, y_max = g["x_min_mm"], g["x_max_mm"], g["y_min_mm"], g["y_max_mm"]
    start = np.asarray(g["start_xy_mm"], np.float64)
    fig = Figure(figsize=(12, 11))
    axes = fig.subplots(2, 2)
    groups = list(steps.groupby("strategy", sort=False))
    for ax, (strat, st) in zip(axes.ravel(), groups, strict=True):
        slots = st[["slot_x_mm", "slot_y_mm"]].to_numpy()
        pick = st[["pick_x_mm", "pick_y_mm"]].to_numpy()
        item = st["item"].to_numpy()
        ax.add_patch(Rectangle((x_min, y_min), x_max - x_min, y_max - y_min, fill=False, ec="k", lw=1.2))
        ax.axhspan(g["belt_y_min_mm"], g["belt_y_max_mm"], color="0.85", zorder=0)
        ax.scatter(items["x_mm"], items["y_mm"], s=14, c="0.4", label="items at t = 0")
        ax.scatter(slots[:, 0], slots[:, 1], s=18, marker="s", facecolors="none", edgecolors="tab:blue",
                   label="box slots")
        for i in (0, len(slots) - 1):
            ax.annotate(f"B{i + 1}", slots[i], fontsize=7, color="tab:blue", xytext=(3, 3),
                        textcoords="offset points")
        prev = start
        cmap = matplotlib.colormaps["viridis"]
        for i in range(min(N_ARROWS, len(slots))):
            if item[i] < 0:
                continue
            col = cmap(i / max(N_ARROWS - 1, 1))
            ax.annotate("", xy=pick[i], xytext=prev, arrowprops={"arrowstyle": "->", "color": col, "lw": 0.8,
                                                                  "ls": "--"})
            ax.annotate("", xy=slots[i], xytext=pick[i], arrowprops={"arrowstyle": "->", "color": col, "lw": 1.2})
            ax.annotate(str(i + 1), pick[i], fontsize=7, color=col, xytext=(2, -8), textcoords="offset points")
            prev = slots[i]
        ax.plot(*start, "k*", ms=10, label="start O")
        ax.annotate("", xy=(x_max - 150, g["belt_y_min_mm"] + 15), xytext=(x_max - 40, g["belt_y_min_mm"] + 15),
                    arrowprops={"arrowstyle": "->", "color": "k"})
        ax.text(x_max - 150, g["belt_y_min_mm"] + 25, "belt", fontsize=8)
        ax.set(title=f"{strat}: first {N_ARROWS} picks (dashed: to the item, solid: to the slot), "
                     f"BT = {st['beat_time_s'].iloc[0]:.2f} s", xlabel="x (mm)", ylabel="y (mm)", aspect="equal",
               xlim=(x_min - 20, x_max + 20), ylim=(y_min - 20, y_max + 20))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7, loc="upper left")
    fig.suptitle(f"One beat at {g['layout_speed_mm_s']:g} mm/s (seed {summary['seed']}), "
                 f"scene `{summary['scene']}`")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)


def lambda_sensitivity(grid: pd.DataFrame, path: Path) -> None:
    """Success rate vs speed per lambda, and the matching speed vs lambda.

    Args:
        grid: ``lambda_grid.csv`` (strategy, lambda, belt_speed_mm_s, success_rate,
            matching_speed_{mean,min,max}_mm_s).
        path: the PNG to write.
    """
    strats = sorted(grid["strategy"].unique())
    fig = Figure(figsize=(5 * (len(strats) + 1), 4))
    axes = fig.subplots(1, len(strats) + 1)
    lams = sorted(grid["lambda"].unique())
    cmap = matplotlib.colormaps["plasma"]
    for ax, strat in zip(axes[:-1], strats, strict=True):
        g = grid[grid["strategy"] == strat]
        for k, lam in enumerate(lams):
            gl = g[g["lambda"] == lam].sort_values("belt_speed_mm_s")
            ax.plot(gl["belt_speed_mm_s"], gl["success_rate"], marker=".", color=cmap(k / max(len(lams) - 1, 1)),
                    label=f"λ = {lam:g}" + (" (GRS-NC)" if lam == 0 else ""))
        fail = g[g["success_rate"] < 1.0]["belt_speed_mm_s"]
        if len(fail):  # zoom on the transition
            ax.set_xlim(fail.min() - 0.3, min(g["belt_speed_mm_s"].max(), fail.min() + 0.4) + 0.02)
        ax.set(xlabel="belt speed (mm/s)", ylabel="share of runs without a miss", title=f"{strat}: continuous runs")
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    ax = axes[-1]
    for k, strat in enumerate(strats):
        per = grid[grid["strategy"] == strat].groupby("lambda")[
            ["matching_speed_mean_mm_s", "matching_speed_min_mm_s", "matching_speed_max_mm_s"]].first()
        x = np.where(per.index.to_numpy() == 0, 0.3, per.index.to_numpy()) * 1.12**k  # offset: no overlap
        ax.errorbar(x, per["matching_speed_mean_mm_s"],
                    yerr=[per["matching_speed_mean_mm_s"] - per["matching_speed_min_mm_s"],
                          per["matching_speed_max_mm_s"] - per["matching_speed_mean_mm_s"]],
                    marker="o", capsize=3, color=get_strategy(strat).color, label=strat)
    ax.set_xscale("log")
    ax.set(xlabel="λ (λ = 0 drawn at 0.3)", ylabel="matching speed (mm/s), mean and range",
           title="Matching speed vs λ")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def matching_speed_fig(ms: pd.DataFrame, path: Path) -> None:
    """Distribution of the matching speed over seeds per strategy (box plot), with the
    paper's matching speeds (red stars).

    Args:
        ms: ``matching_speed.csv`` (strategy, matching_speed_mm_s).
        path: the PNG to write.
    """
    strats = sorted(ms["strategy"].unique(), key=lambda s: (canonical_index(s), s))
    data = [ms.loc[ms["strategy"] == s, "matching_speed_mm_s"].dropna().to_numpy() for s in strats]
    fig = Figure(figsize=(8, 4))
    ax = fig.subplots()
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(range(1, len(strats) + 1), strats)
    for i, s in enumerate(strats):
        if s in PAPER_MATCHING_SPEED:
            ax.plot(i + 1, PAPER_MATCHING_SPEED[s], "r*", ms=10, label="paper" if i == 0 else None)
    ax.set(ylabel="matching speed (mm/s)", title="Matching speed over random streams (red: paper)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def ga_convergence(hist: pd.DataFrame, path: Path, bounds: pd.DataFrame | None = None) -> None:
    """The GA's best-so-far beat time per generation, per beat, as its excess over that
    beat's exact optimum in % (dotted: FS's), or in seconds when no optimum is known.

    Args:
        hist: order, beat, generation, best_fitness_s (s).
        path: the PNG to write.
        bounds: a ``bounds.csv``-format frame; its static rows (belt speed 0) give each
            beat's FS (``bt_fs_s``) and exact optimum (``bt_opt_exact_s``), s.
    """
    refs = ga_refs(bounds) if bounds is not None else None
    fig = Figure(figsize=(8, 4.5))
    ax = fig.subplots()
    for (order, beat), g in hist.groupby(["order", "beat"]):
        c = "tab:red" if order == "top_to_bottom" else "tab:blue"
        y = g["best_fitness_s"].to_numpy()
        if refs and (order, beat) in refs:
            fs, opt = refs[(order, beat)]
            ax.plot(g["generation"], (y - opt) / opt * 100, color=c, alpha=0.8, lw=1)
            ax.plot(g["generation"].iloc[[0, -1]], [(fs - opt) / opt * 100] * 2, color=c, ls=":", lw=1)
        else:
            ax.plot(g["generation"], y, color=c, alpha=0.8, lw=1)
    if refs:
        ax.set_yscale("symlog", linthresh=0.01)
        ax.set(ylabel="GA best so far above the exact optimum (%)")
        ax.plot([], [], "k:", label="FS above the optimum (same beat)")
        ax.legend(fontsize=8)
    else:
        ax.set(ylabel="best beat time so far (s)")
    ax.set(xlabel="generation", title="GA convergence per beat (blue: bottom_to_top, red: top_to_bottom; static belt)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


# figure name -> draw(frames of its data files, summary, PNG path)
DRAW = {
    "fig9_speed.png": lambda fr, s, dst: fig9_speed(fr[0], dst),
    "fig8_bow.png": lambda fr, s, dst: fig8_bow(fr[0], fr[1], s["bow"], s["geometry"], dst),
    "layout_sequences.png": lambda fr, s, dst: layout_sequences(fr[0], fr[1], s, dst),
    "lambda_sensitivity.png": lambda fr, s, dst: lambda_sensitivity(fr[0], dst),
    "matching_speed.png": lambda fr, s, dst: matching_speed_fig(fr[0], dst),
    "ga_convergence.png": lambda fr, s, dst: ga_convergence(fr[0], dst, fr[1] if len(fr) > 1 else None),
}


def plot_all(out_dir) -> list[str]:
    """Draw every figure that ``figures_summary.json`` lists into ``out_dir/figures``,
    each from the data files the summary names for it.

    Args:
        out_dir: a results folder in which :func:`deltasort_jax.studies.figures.run`
            ran (without its summary nothing is drawn).
    Returns:
        The names of the PNGs written (relative to ``out_dir/figures``).
    """
    out = Path(out_dir)
    s = read_summary(out, SUMMARY)
    if s is None:
        return []
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    for name in s["files"]:
        DRAW[name]([read_csv_columns(out / f, ()) for f in s["data"][name]], s, fig_dir / name)
    return list(s["files"])


def _render(s: dict) -> str:
    pslope = s["paper_fig9_slope_s_per_mm_s"]
    lines = ["## Figures", ""]
    cap = {
        "fig9_speed.png": "Fig. 9 analogue: mean beat time (±SD) and belt travel per beat vs belt speed, ours "
                          "(solid) and the paper's Table 3 (dashed). Slope of beat time vs speed (s per mm/s), "
                          "ours / paper: " + ", ".join(
                              f"{k} {v:+.3f} / {pslope.get(k, float('nan')):+.3f}"
                              for k, v in s["fig9_slope_s_per_mm_s"].items()) + f" ({s['notes'].get('fig9')}).",
        "fig8_bow.png": f"Fig. 8 analogue: a {s['bow']['path_mm']:.0f} mm bow path and its s, v, a, jerk "
                        f"profiles; the move takes {s['bow']['duration_s'] * 1000:.0f} ms, peak speed "
                        f"{s['bow']['peak_v_mm_s']:.0f} mm/s, peak acceleration {s['bow']['peak_a_g']:.2f} g.",
        "layout_sequences.png": "Figs. 4/6/7 analogue: one beat's items, the box slots and the first picks of "
                                "FS and GRS for both orders; beat times " + ", ".join(
                                    f"{k} {v:.2f} s" for k, v in s["layout_beat_time_s"].items()) + ".",
        "lambda_sensitivity.png": "Share of continuous runs without a miss vs belt speed for each lambda, and "
                                  "the matching speed vs lambda (from lambda_grid.csv).",
        "matching_speed.png": "Matching speed over random streams per strategy (red stars: the paper).",
        "ga_convergence.png": "GA (paper's 100 x 300) best-so-far beat time per generation on static beats, "
                              "as its excess over each beat's exact optimal assignment (dotted: FS).",
    }
    for f in s["files"]:
        lines.append(f"- `figures/{f}`: {cap.get(f, '')}")
    for k, v in s["notes"].items():
        if isinstance(v, str) and v.startswith("skipped"):
            lines.append(f"- {k}: {v}.")
    if "ga_final_mean_s" in s["notes"] and "ga_refs_fs_opt_s" in s["notes"]:
        for o, v in s["notes"]["ga_final_mean_s"].items():
            fs, opt = s["notes"]["ga_refs_fs_opt_s"][o]
            lines.append(f"- GA ({o}): final mean {v:.3f} s vs FS {fs:.3f} s and the exact optimum {opt:.3f} s "
                         "on the same beats.")
    lines.append("")
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section listing the figures with what each shows (from
    ``out_dir/figures_summary.json``)."""
    return section_md(out_dir, SUMMARY, "Figures", "figures", _render)
