"""How much headroom does any pick-order planner have? Optimal and bounding beat times.

On the same random single beats: FS, GRS-NC, GRS, optionally GES (the GA), and the
exact assignment machinery of :mod:`deltasort_jax.planners.assignment` -- at speed 0
the exact best beat time over all N! pick orders (:func:`static_optimum`), on a moving
belt an achievable assignment schedule (an upper bound on the optimum) and a lower
bound that holds for every pick order. The optimum lies between the two.

Entry point for experiments: :func:`run` (``results/bounds.csv``, ``bounds_summary.json``);
the report section is :mod:`deltasort_jax.report.bounds`.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_beats
from ..model.scene import ORDERS, Scene, load_scene, make_params
from ..planners import plan_run
from ..planners.assignment import achievable_schedule, lower_bound, rounding_tol, static_optimum
from ..planners.ga import GAConfig
from ..runtime.evaluate import fs_beats, single_beats, stack_params
from ..runtime.progress import progress_bar
from . import stats
from .paper import PAPER_GAINS_PCT
from .sizes import SIZES, profile_for
from .strategies import ORDER_TAG

SUMMARY = "bounds_summary.json"  # written by run, rendered by deltasort_jax.report.bounds

# ---------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------
def mean_ci(values, level: float = stats.LEVEL):
    """Mean and two-sided t confidence interval of the finite values of a sample:
    (mean, lo, hi) (:func:`deltasort_jax.studies.stats.mean_ci`)."""
    v = np.asarray(values, dtype=np.float64)
    d = stats.mean_ci(v[np.isfinite(v)], level)
    return (d["mean"], d["lo"], d["hi"])


def gain_pct(baseline, other):
    """Per-beat gain of ``other`` over ``baseline``: (BT_base - BT_other) / BT_base * 100."""
    b = np.asarray(baseline, np.float64)
    return (b - np.asarray(other, np.float64)) / b * 100.0


# ---------------------------------------------------------------------------------
# the experiment
# ---------------------------------------------------------------------------------
def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def evaluate_bounds(scene: Scene, layout, speeds=(0.0, 7.0), ga_beats: int = 0, ga_config=None,
                    seed: int = 0, rounds: int = 3, grid: int = 33, progress: bool = False,
                    ga_speeds=(0.0,), return_ga_history: bool = False):
    """FS, GRS-NC, GRS, (GES), the optimum / achievable schedule and the lower bound.

    GRS-NC is the ``greedy`` policy with lambda = 0 (eq. 11 without its cost term is
    eq. 8, the ``greedy_nc`` cost), so both share one compiled program.

    Args:
        scene: the scene.
        layout: (K, N, 2) single beats (every item inside the workspace).
        speeds: belt speeds, mm/s (0 = static: the assignment optimum is exact).
        ga_beats: plan the first ``ga_beats`` beats with the GA too (0: no GA), at the
            belt speeds ``ga_speeds``.
        ga_config: :class:`deltasort_jax.planners.ga.GAConfig` (default: the paper's 100 x 300).
    Returns:
        a pandas DataFrame, one row per (order, speed, beat); with
        ``return_ga_history`` also the GA's best-so-far fitness per generation (or None).
    """
    dtype = _dtype()
    layout = np.asarray(layout, dtype)
    k, n, _ = layout.shape
    jobs = [(o, float(v)) for o in ORDERS for v in speeds]
    flat = np.concatenate([layout] * len(jobs))
    params = stack_params([make_params(scene, o, v, dtype=dtype) for o, v in jobs for _ in range(k)])
    params_nc = params._replace(lam=np.zeros_like(params.lam))
    bar = progress_bar(len(flat) * 5, "bounds", progress)
    fs = fs_beats(flat, params, progress=bar.update)
    gnc = single_beats(flat, params_nc, "greedy", progress=bar.update)
    gr = single_beats(flat, params, "greedy", progress=bar.update)
    speed = np.asarray(params.belt_speed_mm_s, np.float64)
    static = speed == 0.0
    # static beats: the exact optimum; moving beats: assignment at predicted times
    opt = np.full(len(flat), np.nan)
    achieved = np.full(len(flat), np.nan)
    if static.any():
        sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[static], params)
        opt_s, pri = static_optimum(flat[static], sub)
        opt[static] = opt_s
        achieved[static] = single_beats(flat[static], sub, "order", pri).beat_time_s
    moving = ~static
    lb = opt - rounding_tol(n, dtype)
    bar.update(len(flat))
    if moving.any():
        sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[moving], params)
        ach, _ = achievable_schedule(flat[moving], sub, fs.t_start_s[moving], rounds=rounds)
        achieved[moving] = ach
        no_miss = lambda r: np.where(r.misses[moving] == 0, r.beat_time_s[moving], np.inf)
        upper = np.min(np.stack([ach, no_miss(fs), no_miss(gnc), no_miss(gr)]), axis=0)
        lb[moving] = lower_bound(flat[moving], sub, upper, rounds=rounds, grid=grid)
    bar.update(len(flat))
    ga = np.full(len(flat), np.nan)
    ga_hist = []
    if ga_beats > 0:
        for j, (o, v) in enumerate(jobs):
            if v not in ga_speeds:
                continue
            p1 = make_params(scene, o, v, dtype=dtype)
            bt, hist = _ga_beat_times(layout[:ga_beats], p1, ga_config, seed)
            ga[j * k: j * k + ga_beats] = bt
            for b in range(ga_beats):
                ga_hist.append(pd.DataFrame({"order": o, "belt_speed_mm_s": v, "beat": b,
                                             "generation": np.arange(1, hist.shape[1] + 1),
                                             "best_fitness_s": hist[b]}))
    best_known = np.nanmin(np.stack([achieved, fs.beat_time_s, gnc.beat_time_s, gr.beat_time_s, ga]), axis=0)
    bar.close()
    order = np.repeat([o for o, _ in jobs], k)
    frame = pd.DataFrame({
        "beat": np.tile(np.arange(k), len(jobs)),
        "order": order,
        "belt_speed_mm_s": speed,
        "bt_fs_s": fs.beat_time_s, "bt_greedy_nc_s": gnc.beat_time_s, "bt_greedy_s": gr.beat_time_s,
        "bt_ga_s": ga, "bt_opt_exact_s": opt, "bt_assignment_s": achieved,
        "bt_best_known_s": best_known, "bt_lower_bound_s": lb,
        "misses_fs": fs.misses, "misses_greedy_nc": gnc.misses, "misses_greedy": gr.misses,
    })
    history = pd.concat(ga_hist, ignore_index=True) if ga_hist else None
    return (frame, history) if return_ga_history else frame


def _ga_beat_times(layout, params, ga_config, seed):
    """GA beat times (K,) (NaN where the plan lost an item) and best-so-far fitness
    (K, generations) of single beats."""
    res = plan_run("ga", jax.random.PRNGKey(seed), layout, params, ga_config or GAConfig(), mode="single")
    bt = np.asarray(res.beat_time_s, np.float64)
    return np.where(np.asarray(res.misses) == 0, bt, np.nan), np.asarray(res.aux["history"], np.float64)


def summarize(df):
    """Gains with 95 % CIs per order and speed (JSON-able dict)."""
    out = {}
    for (order, speed), g in df.groupby(["order", "belt_speed_mm_s"], sort=False):
        tag = ORDER_TAG[order]
        key = f"{tag}@{speed:g}"
        fs = g["bt_fs_s"].to_numpy()
        d = {"order": order, "belt_speed_mm_s": float(speed), "beats": int(len(g)),
             "mean_bt_fs_s": float(fs.mean())}
        if len(g) < 2:
            d["gain_ci95_reason"] = "one beat: the 95 % intervals of the gains are null"
        cols = {"greedy_nc": "bt_greedy_nc_s", "greedy": "bt_greedy_s", "ga": "bt_ga_s",
                "assignment": "bt_assignment_s", "best_known": "bt_best_known_s",
                "lower_bound": "bt_lower_bound_s", "opt_exact": "bt_opt_exact_s"}
        for name, col in cols.items():
            vals = g[col].to_numpy()
            if not np.isfinite(vals).any():
                continue
            sel = np.isfinite(vals)
            m, lo, hi = mean_ci(gain_pct(fs[sel], vals[sel]))
            d[f"mean_bt_{name}_s"] = float(np.nanmean(vals))
            d[f"gain_{name}_pct"] = [m, lo, hi]
            if name == "ga":
                d["ga_beats"] = int(sel.sum())
                ref = g["bt_opt_exact_s"].to_numpy()[sel]
                if np.isfinite(ref).all():
                    d["gain_opt_on_ga_beats_pct"] = mean_ci(gain_pct(fs[sel], ref))[0]
        d["share_beats_grs_equals_grs_nc"] = float(np.mean(np.isclose(g["bt_greedy_s"], g["bt_greedy_nc_s"],
                                                                     rtol=0, atol=1e-9)))
        if "bt_lower_bound_s" in g and np.isfinite(g["bt_lower_bound_s"]).all():
            gap = (g["bt_best_known_s"] - g["bt_lower_bound_s"]).to_numpy()
            d["mean_gap_best_known_minus_lb_s"] = float(gap.mean())
        out[key] = d
    return out


def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, beats: int | None = None,
        ga_beats: int | None = None) -> dict:
    """Bounds experiment: ``out_dir/bounds.csv`` (one row per beat, order and speed) and
    ``out_dir/bounds_summary.json``.

    Args:
        out_dir: output folder.
        quick: the sizes of :data:`deltasort_jax.studies.sizes.SIZES` ``["quick"]`` (12
            beats, no GA) instead of ``["full"]`` (200 beats, and the GA with the paper's
            100 x 300 on 4 of them at speed 0; its convergence goes to
            ``bounds_ga_history.csv``).
        seed: layouts ``random_beats(PRNGKey(seed))``; GA key ``PRNGKey(seed)``.
        scene: scene file or preset name (default ``paper``).
        beats, ga_beats: override the sample sizes.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    size = SIZES[profile_for(quick)]["bounds"]
    n_beats = beats if beats is not None else size["beats"]
    n_ga = ga_beats if ga_beats is not None else size["ga_beats"]
    if n_beats < 1:
        raise ValueError(f"beats must be >= 1, got {n_beats}")
    if not 0 <= n_ga <= n_beats:
        raise ValueError(f"ga_beats must be in [0, beats={n_beats}], got {n_ga}")
    layout = random_beats(jax.random.PRNGKey(seed), sc, n_beats, dtype=_dtype())
    df, hist = evaluate_bounds(sc, layout, ga_beats=n_ga, seed=seed, progress=progress, return_ga_history=True)
    atomic_write_csv(out / "bounds.csv", df, float_format="%.6f")
    if hist is not None:
        atomic_write_csv(out / "bounds_ga_history.csv", hist, float_format="%.6f")
    summary = {"scene": sc.name, "seed": seed, "quick": quick, "beats": n_beats, "ga_beats": n_ga,
               "lambda": sc.lambda_,
               "results": summarize(df), "paper_gain_pct": PAPER_GAINS_PCT,
               "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_text(out / SUMMARY, json_text(summary))
    return summary
