"""Figures: the analogues of the paper's Figs. 4, 6-9 and of our own analyses.

All data are computed by the jitted simulator (or read from the experiment CSVs);
plotting is plain matplotlib (Agg backend) outside any ``jit``. Files go to
``out_dir/figures/*.png``:

* ``fig9_speed.png`` -- mean beat time and belt travel during a beat vs belt speed
  for FS1, GRS1, FS2, GRS2 (Fig. 9 / Table 3), ours beside the paper's;
* ``fig8_bow.png`` -- one bow move (Fig. 8) and its s, v, a, jerk profiles;
* ``layout_sequences.png`` -- a beat's belt, box, items and the pick sequences of
  FS and GRS for both orders (Figs. 4, 6, 7);
* ``lambda_sensitivity.png`` -- from ``lambda_grid.csv``;
* ``matching_speed.png`` -- from ``matching_speed.csv`` (if present);
* ``ga_convergence.png`` -- the GA's best-so-far beat time per generation.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from ..model.scene import Scene, load_scene, make_params

STRATEGIES = {"FS1": ("fs", "bottom_to_top"), "GRS1": ("greedy", "bottom_to_top"),
              "FS2": ("fs", "top_to_bottom"), "GRS2": ("greedy", "top_to_bottom")}
COLORS = {"FS1": "tab:blue", "GRS1": "tab:orange", "FS2": "tab:green", "GRS2": "tab:red",
          "GRS1NC": "tab:purple", "GRS2NC": "tab:brown", "GES1": "tab:olive", "GES2": "tab:cyan"}
TABLE3_SPEEDS = (6.0, 6.5, 7.0, 7.5, 8.0, 8.5)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def _paper_table(name):
    import pandas as pd

    return pd.read_csv((Path(__file__).resolve().parents[1] / "data") / name)


# ---------------------------------------------------------------------------------
# data
# ---------------------------------------------------------------------------------
def table3_data(scene: Scene, beats: int, seed: int, speeds=TABLE3_SPEEDS):
    """Table 3's columns computed with the simulator (single beats, same layouts).

    Returns:
        DataFrame: strategy, v_conveyor_mm_s, mean_beat_time_s, sd_beat_time_s,
        conveyor_distance_mm (= speed x mean beat time).
    """
    import pandas as pd

    from ..model.layouts import random_beats
    from ..studies.bounds import fs_beats, single_beats, stack_params

    dtype = _dtype()
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, beats, dtype=dtype))
    rows = []
    for strat, (pol, order) in STRATEGIES.items():
        params = stack_params([make_params(scene, order, v, dtype=dtype) for v in speeds for _ in range(beats)])
        flat = np.concatenate([lay] * len(speeds))
        res = fs_beats(flat, params) if pol == "fs" else single_beats(flat, params, pol)
        bt = res.beat_time_s.reshape(len(speeds), beats).astype(np.float64)
        for i, v in enumerate(speeds):
            rows.append({"strategy": strat, "v_conveyor_mm_s": v, "mean_beat_time_s": bt[i].mean(),
                         "sd_beat_time_s": bt[i].std(ddof=1), "conveyor_distance_mm": v * bt[i].mean()})
    return pd.DataFrame(rows)


# ---------------------------------------------------------------------------------
# figures
# ---------------------------------------------------------------------------------
def fig9_speed(t3, path: Path):
    """Beat time and belt travel vs belt speed, ours (solid) and the paper's (dashed)."""
    plt = _plt()
    paper = _paper_table("table3.csv")
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for strat in STRATEGIES:
        ours = t3[t3["strategy"] == strat].sort_values("v_conveyor_mm_s")
        pap = paper[paper["strategy"] == strat].sort_values("v_conveyor_mm_s")
        c = COLORS[strat]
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


def fig8_bow(scene: Scene, path: Path, d_mm: float = 400.0):
    """A bow move across ``d_mm`` (Fig. 8) and its motion-law profiles (eqs. 17-20)."""
    import jax.numpy as jnp

    from ..model.motion import (
        bow_path_length,
        bow_point,
        modified_trapezoid_duration,
        modified_trapezoid_profile,
    )

    plt = _plt()
    p = make_params(scene, dtype=_dtype())

    @jax.jit
    def profiles(p):  # one compiled call instead of ~100 eager ops
        s_tot = bow_path_length(jnp.asarray(d_mm, p.h_mm.dtype), p.h_mm, p.corner_radius_mm)
        dur = modified_trapezoid_duration(s_tot, p.v_max_mm_s, p.a_max_mm_s2)
        t = jnp.linspace(0.0, 1.0, 600, dtype=p.h_mm.dtype) * dur
        prof = modified_trapezoid_profile(t, s_tot, p.v_max_mm_s, p.a_max_mm_s2)
        pts = bow_point(jnp.linspace(0.0, 1.0, 300, dtype=p.h_mm.dtype) * s_tot, jnp.zeros(2, p.h_mm.dtype),
                        jnp.asarray([d_mm, 0.0], p.h_mm.dtype), 0.0, p.h_mm, p.corner_radius_mm)
        return s_tot, dur, t, prof, pts

    s_tot, dur, t, (s, v, a, j), pts = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64), profiles(p))
    s_tot, dur = float(s_tot), float(dur)
    fig = plt.figure(figsize=(12, 6.5))
    grid = fig.add_gridspec(2, 4, height_ratios=(1.0, 1.1))
    ax0 = fig.add_subplot(grid[0, :])
    ax0.plot(pts[:, 0], pts[:, 2], "k-")
    ax0.set(xlabel="horizontal distance (mm)", ylabel="height (mm)",
            title=f"Bow path (Fig. 8): d = {d_mm:g} mm, h = {scene.h_mm:g} mm, R = {scene.corner_radius_mm:g} mm; "
                  f"S = {s_tot:.1f} mm, T = {dur * 1000:.1f} ms")
    ax0.set_aspect("equal")
    ax0.grid(alpha=0.3)
    for k, (y, lab) in enumerate(((s, "s (mm)"), (v, "v (mm/s)"), (a / 9806.65, "a (g)"), (j, "jerk (mm/s³)"))):
        ax = fig.add_subplot(grid[1, k])
        ax.plot(t * 1000, y)
        ax.set(xlabel="t (ms)", ylabel=lab)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Modified trapezoidal motion law: a_max = {scene.a_max_mm_s2 / 9806.65:.2f} g, "
                 f"v_max = {scene.v_max_mm_s:g} mm/s")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return {"path_mm": s_tot, "duration_s": dur, "peak_v_mm_s": float(v.max()), "peak_a_g": float(a.max() / 9806.65)}


def layout_sequences(scene: Scene, path: Path, seed: int, speed: float = 7.0, n_arrows: int = 12):
    """One beat's items, the box, and the pick sequences of FS and GRS (both orders)."""
    from ..model.layouts import random_beats
    from ..studies.bounds import fs_beats, single_beats, stack_params

    plt = _plt()
    dtype = _dtype()
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, 1, dtype=dtype))
    fig, axes = plt.subplots(2, 2, figsize=(12, 11))
    info = {}
    for ax, (strat, (pol, order)) in zip(axes.ravel(), STRATEGIES.items(), strict=True):
        params = stack_params([make_params(scene, order, speed, dtype=dtype)])
        res = fs_beats(lay, params) if pol == "fs" else single_beats(lay, params, pol)
        slots = scene.slots(order)
        items = lay[0]
        ax.add_patch(plt.Rectangle((scene.x_min_mm, scene.y_min_mm), scene.x_max_mm - scene.x_min_mm,
                                   scene.y_max_mm - scene.y_min_mm, fill=False, ec="k", lw=1.2))
        ax.axhspan(scene.belt_y_min_mm, scene.belt_y_max_mm, color="0.85", zorder=0)
        ax.scatter(items[:, 0], items[:, 1], s=14, c="0.4", label="items at t = 0")
        ax.scatter(slots[:, 0], slots[:, 1], s=18, marker="s", facecolors="none", edgecolors="tab:blue",
                   label="box slots")
        for i in (0, len(slots) - 1):
            ax.annotate(f"B{i + 1}", slots[i], fontsize=7, color="tab:blue", xytext=(3, 3),
                        textcoords="offset points")
        pick = res.pick_xy[0]
        prev = np.asarray(scene.start_xy_mm)
        cmap = plt.get_cmap("viridis")
        for i in range(min(n_arrows, len(slots))):
            if res.item[0, i] < 0:
                continue
            col = cmap(i / max(n_arrows - 1, 1))
            ax.annotate("", xy=pick[i], xytext=prev, arrowprops={"arrowstyle": "->", "color": col, "lw": 0.8,
                                                                  "ls": "--"})
            ax.annotate("", xy=slots[i], xytext=pick[i], arrowprops={"arrowstyle": "->", "color": col, "lw": 1.2})
            ax.annotate(str(i + 1), pick[i], fontsize=7, color=col, xytext=(2, -8), textcoords="offset points")
            prev = slots[i]
        ax.plot(*scene.start_xy_mm, "k*", ms=10, label="start O")
        ax.annotate("", xy=(scene.x_max_mm - 150, scene.belt_y_min_mm + 15),
                    xytext=(scene.x_max_mm - 40, scene.belt_y_min_mm + 15),
                    arrowprops={"arrowstyle": "->", "color": "k"})
        ax.text(scene.x_max_mm - 150, scene.belt_y_min_mm + 25, "belt", fontsize=8)
        bt = float(res.beat_time_s[0])
        ax.set(title=f"{strat}: first {n_arrows} picks (dashed: to the item, solid: to the slot), "
                     f"BT = {bt:.2f} s", xlabel="x (mm)", ylabel="y (mm)", aspect="equal",
               xlim=(scene.x_min_mm - 20, scene.x_max_mm + 20), ylim=(scene.y_min_mm - 20, scene.y_max_mm + 20))
        ax.title.set_fontsize(9)
        ax.legend(fontsize=7, loc="upper left")
        info[strat] = bt
    fig.suptitle(f"One beat at {speed:g} mm/s (seed {seed}), scene `{scene.name}`")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return info


def lambda_sensitivity(grid, path: Path):
    """Success rate vs speed per lambda, and the matching speed vs lambda."""
    plt = _plt()
    strats = sorted(grid["strategy"].unique())
    fig, axes = plt.subplots(1, len(strats) + 1, figsize=(5 * (len(strats) + 1), 4))
    lams = sorted(grid["lambda"].unique())
    cmap = plt.get_cmap("plasma")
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
                    marker="o", capsize=3, color=COLORS.get(strat), label=strat)
    ax.set_xscale("log")
    ax.set(xlabel="λ (λ = 0 drawn at 0.3)", ylabel="matching speed (mm/s), mean and range",
           title="Matching speed vs λ")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def matching_speed_fig(ms, path: Path):
    """Distribution of the matching speed over seeds per strategy (box plot)."""
    plt = _plt()
    strats = [s for s in COLORS if s in set(ms["strategy"])] + sorted(set(ms["strategy"]) - set(COLORS))
    data = [ms.loc[ms["strategy"] == s, "matching_speed_mm_s"].dropna().to_numpy() for s in strats]
    paper = {"FS1": 7.14, "GRS1NC": 7.41, "GRS1": 7.5, "FS2": 7.14, "GRS2NC": 7.72, "GRS2": 8.0}
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.boxplot(data, showmeans=True)
    ax.set_xticks(range(1, len(strats) + 1), strats)
    for i, s in enumerate(strats):
        if s in paper:
            ax.plot(i + 1, paper[s], "r*", ms=10, label="paper" if i == 0 else None)
    ax.set(ylabel="matching speed (mm/s)", title="Matching speed over random streams (red: paper)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def ga_convergence(hist, path: Path, refs=None):
    """The GA's best-so-far beat time per generation, per beat, as its excess over that
    beat's exact optimum (``refs``: (order, beat) -> (FS, optimum) beat times) in %, or
    in seconds when no optimum is known."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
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
    fig.savefig(path, dpi=120)
    plt.close(fig)


# ---------------------------------------------------------------------------------
# the experiment
# ---------------------------------------------------------------------------------
def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, beats: int | None = None,
        ga_beats: int | None = None) -> dict:
    """Write every figure that its data allow into ``out_dir/figures``; summary in
    ``out_dir/figures_summary.json``.

    Args:
        quick: 16 beats per speed for Fig. 9 when ``table3.csv`` is absent (else 100),
            and no GA run unless ``bounds_ga_history.csv`` is there (else 3 beats with
            the paper's 100 x 300 GA).
    """
    import pandas as pd
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    out = Path(out_dir)
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    n_beats = beats if beats is not None else (16 if quick else 100)
    notes, files = {}, []
    bar = tqdm(total=6, desc="figures", disable=not progress, leave=False)

    t3_path = out / "table3.csv"
    if t3_path.exists():
        t3 = pd.read_csv(t3_path)
        notes["fig9"] = f"data from {t3_path.name}"
    else:
        t3 = table3_data(sc, n_beats, seed)
        t3.to_csv(out / "figures_table3_data.csv", index=False, float_format="%.6f")
        notes["fig9"] = f"computed: {n_beats} single beats per speed (seed {seed})"
    fig9_speed(t3, fig_dir / "fig9_speed.png")
    files.append("fig9_speed.png")
    slopes = {}
    for strat in STRATEGIES:
        g = t3[t3["strategy"] == strat].sort_values("v_conveyor_mm_s")
        if len(g) >= 2:
            slopes[strat] = float(np.polyfit(g["v_conveyor_mm_s"], g["mean_beat_time_s"], 1)[0])
    bar.update(1)

    bow = fig8_bow(sc, fig_dir / "fig8_bow.png")
    files.append("fig8_bow.png")
    bar.update(1)
    seq = layout_sequences(sc, fig_dir / "layout_sequences.png", seed)
    files.append("layout_sequences.png")
    bar.update(1)

    lam_path = out / "lambda_grid.csv"
    if lam_path.exists():
        lambda_sensitivity(pd.read_csv(lam_path), fig_dir / "lambda_sensitivity.png")
        files.append("lambda_sensitivity.png")
    else:
        notes["lambda_sensitivity"] = "skipped: lambda_grid.csv not found (run `deltasort tune-lambda`)"
    bar.update(1)
    ms_path = out / "matching_speed.csv"
    if ms_path.exists():
        matching_speed_fig(pd.read_csv(ms_path), fig_dir / "matching_speed.png")
        files.append("matching_speed.png")
    else:
        notes["matching_speed"] = "skipped: matching_speed.csv not found (run `deltasort matching-speed`)"
    bar.update(1)

    ga_path = out / "bounds_ga_history.csv"
    from ..studies.bounds import ga_available

    hist, refs = None, None
    if ga_path.exists():
        hist = pd.read_csv(ga_path)
        b_path = out / "bounds.csv"
        if b_path.exists():
            b = pd.read_csv(b_path)
            st = b[b["belt_speed_mm_s"] == 0.0]
            refs = {(r.order, int(r.beat)): (float(r.bt_fs_s), float(r.bt_opt_exact_s)) for r in st.itertuples()}
        notes["ga_convergence"] = f"data from {ga_path.name}"
    elif ga_available() and not quick:
        from ..model.layouts import random_beats
        from ..studies.bounds import evaluate_bounds

        n_ga = ga_beats or 3
        lay = random_beats(jax.random.PRNGKey(seed), sc, n_ga, dtype=_dtype())
        b, hist = evaluate_bounds(sc, lay, speeds=(0.0,), ga_beats=n_ga, seed=seed, return_ga_history=True)
        refs = {(r.order, int(r.beat)): (float(r.bt_fs_s), float(r.bt_opt_exact_s)) for r in b.itertuples()}
        notes["ga_convergence"] = f"computed: GA (100 x 300) on {n_ga} static beats"
    else:
        notes["ga_convergence"] = ("skipped: " + ("quick mode and no bounds_ga_history.csv" if ga_available()
                                                  else "deltasort_jax.planners.ga not available"))
    if hist is not None:
        ga_convergence(hist, fig_dir / "ga_convergence.png", refs)
        files.append("ga_convergence.png")
        last = hist.sort_values("generation").groupby(["order", "beat"]).last()["best_fitness_s"]
        notes["ga_final_mean_s"] = {o: float(v) for o, v in last.groupby(level=0).mean().items()}
        if refs:
            keys = list(last.index)
            notes["ga_refs_fs_opt_s"] = {
                o: [float(np.mean([refs[k][0] for k in keys if k[0] == o and k in refs])),
                    float(np.mean([refs[k][1] for k in keys if k[0] == o and k in refs]))]
                for o in last.index.get_level_values(0).unique()}
    bar.update(1)
    bar.close()
    summary = {"scene": sc.name, "seed": seed, "quick": quick, "files": files, "notes": notes,
               "fig9_slope_s_per_mm_s": slopes, "bow": bow, "layout_beat_time_s": seq,
               "wall_s": round(time.perf_counter() - t0, 2)}
    (out / "figures_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def report_md(out_dir) -> str:
    """Markdown section listing the figures with what each shows."""
    path = Path(out_dir) / "figures_summary.json"
    if not path.exists():
        return "## Figures\n\n(figures_summary.json not found: run `deltasort figures` first.)\n"
    s = json.loads(path.read_text())
    paper = _paper_table("table3.csv")
    pslope = {k: float(np.polyfit(g["v_conveyor_mm_s"], g["mean_beat_time_s"], 1)[0])
              for k, g in paper.groupby("strategy")}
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
