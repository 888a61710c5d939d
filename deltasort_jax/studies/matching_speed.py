"""The matching speed: the largest belt speed with no miss over a run."""

from __future__ import annotations

import math
import sys

import numpy as np
import pandas as pd
from tqdm import tqdm

from ..runtime.sweeps import check_seed
from .context import Context, check_count, check_speeds
from .paper import MATCHING_STRATEGIES, PAPER_MATCHING_SPEED, paper_table, paper_table2_stats
from .runs import continuous_runs, policy_groups, single_beats
from .stats import mean_ci
from .strategies import check_strategies


def bisect_matching_speed(ctx: Context, policy: str, strategies, seeds, beats: int, lo: float, hi: float,
                          iters: int, bar=None) -> dict[str, dict[str, np.ndarray]]:
    """Largest belt speed with no miss over ``beats`` beats, per strategy and stream.

    A bisection with a fixed number of steps, all streams (and both orders) at once:
    each step is one vmapped sweep. Invariant: no miss at ``low``, a miss at
    ``high``; after ``iters`` steps ``high - low = (hi - lo) / 2**iters``. Streams
    that miss already at ``lo`` get NaN (status ``below_bracket``), streams that miss
    nothing at ``hi`` get ``hi`` (status ``above_bracket``).

    Returns:
        ``{strategy: {"matching_speed_mm_s", "low_mm_s", "high_mm_s", "status"}}``, (B,).
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    b = seeds.size
    ns = len(strategies)
    ends = continuous_runs(ctx, policy, strategies, seeds, [lo, hi], beats,
                           name=f"match-{policy}-{beats}", progress=False)
    if bar is not None:
        bar.update(1)
    ok_lo = np.stack([ends[s]["missed_items"][0] == 0 for s in strategies])
    ok_hi = np.stack([ends[s]["missed_items"][1] == 0 for s in strategies])
    low = np.full((ns, b), lo)
    high = np.full((ns, b), hi)
    for _ in range(iters):
        mid = 0.5 * (low + high)
        res = continuous_runs(ctx, policy, strategies, seeds, mid, beats,
                              name=f"match-{policy}-{beats}", progress=False)
        ok = np.stack([res[s]["missed_items"] == 0 for s in strategies])
        low = np.where(ok, mid, low)
        high = np.where(ok, high, mid)
        if bar is not None:
            bar.update(1)
    status = np.where(~ok_lo, "below_bracket", np.where(ok_hi, "above_bracket", "ok"))
    speed = np.where(~ok_lo, np.nan, np.where(ok_hi, hi, low))
    return {s: {"matching_speed_mm_s": speed[i], "low_mm_s": low[i], "high_mm_s": high[i],
                "status": status[i]} for i, s in enumerate(strategies)}


def run_matching_speed(ctx: Context, *, seed: int = 0, seeds: int = 200, beats: int = 50,
                       bracket=(4.0, 12.0), iters: int = 10, grid_seeds: int = 16, grid_step: float = 0.1,
                       bt_beats: int = 1000, strategies=MATCHING_STRATEGIES) -> dict:
    """Matching speed per stream and strategy, its distribution, and the paper's estimates.

    Non-monotonicity: "no miss over the run" need not be monotone in the belt speed
    (a faster belt can, by luck, present items in a kinder order). The bisection
    returns a speed ``v`` with no miss at ``v`` and a miss at ``v + tol``. For the
    first ``grid_seeds`` streams the run is also evaluated on the grid ``lo, lo +
    grid_step, ..., hi``; the per-seed CSV then says whether the no-miss speeds form
    one interval ``[lo, v_first_miss)`` (monotone) and the summary compares the
    bisection with the grid's first miss.

    Writes ``matching_speed.csv`` (per stream), ``matching_speed_summary.csv`` and
    ``matching_speed_grid.csv`` (the grid runs). ``L_beat / BT`` uses the single-beat
    mean at 7 mm/s over ``bt_beats`` beats (the same sample as Table 2's).
    """
    seed = check_seed(seed)
    seeds = check_count("seeds", seeds, 1, 10_000_000)
    beats = check_count("beats", beats, 1, 100_000)
    iters = check_count("iters", iters, 1, 60)
    grid_seeds = check_count("grid_seeds", grid_seeds, 0, seeds)
    bt_beats = check_count("bt_beats", bt_beats, 2, 10_000_000)
    if len(bracket) != 2:
        raise ValueError(f"bracket must be two speeds LO HI, got {bracket!r}")
    lo, hi = check_speeds(bracket, ctx.scene, "bracket")
    if not lo < hi:
        raise ValueError(f"bracket must satisfy LO < HI, got {lo} >= {hi}")
    if not (math.isfinite(grid_step) and 0 < grid_step <= hi - lo):
        raise ValueError(f"grid_step must be in (0, {hi - lo}] mm/s, got {grid_step}")
    strategies = check_strategies(strategies, planners=False)
    tol = (hi - lo) / 2**iters
    seed_arr = seed + np.arange(seeds)
    groups = policy_groups(strategies)

    bar = tqdm(total=len(groups) * (iters + 1), desc="matching-speed bisection", unit="step",
               disable=not ctx.progress, file=sys.stderr, leave=False)
    found: dict[str, dict[str, np.ndarray]] = {}
    try:
        for policy, group in groups.items():
            found.update(bisect_matching_speed(ctx, policy, group, seed_arr, beats, lo, hi, iters, bar))
    finally:
        bar.close()

    # monotonicity check on a grid for the first grid_seeds streams
    grid = np.round(np.arange(lo, hi + 0.5 * grid_step, grid_step), 10)
    grid = grid[grid <= hi + 1e-9]
    grid_rows = []
    grid_info: dict[str, dict[str, np.ndarray]] = {}
    if grid_seeds:
        for policy, group in groups.items():
            res = continuous_runs(ctx, policy, group, seed_arr[:grid_seeds], grid, beats,
                                  name=f"match-grid-{policy}-{beats}")
            for s in group:
                ok = res[s]["missed_items"] == 0  # (n_grid, grid_seeds)
                first_miss = np.array([grid[np.argmax(~ok[:, i])] if (~ok[:, i]).any() else np.nan
                                       for i in range(grid_seeds)])
                last_ok = np.array([grid[ok[:, i]].max() if ok[:, i].any() else np.nan
                                    for i in range(grid_seeds)])
                # monotone: ok on a prefix of the grid, a miss on the rest
                monotone = np.array([not np.any(np.diff(ok[:, i].astype(int)) > 0) for i in range(grid_seeds)])
                grid_info[s] = {"first_miss": first_miss, "last_ok": last_ok, "monotone": monotone}
                for j, v in enumerate(grid):
                    grid_rows.append(pd.DataFrame({
                        "strategy": s, "seed": seed_arr[:grid_seeds], "v_conveyor_mm_s": v, "n_beats": beats,
                        "missed_items": res[s]["missed_items"][j],
                        "total_time_s": res[s]["total_time_s"][j].astype(np.float64)}))

    # L_beat / BT from single beats at 7 mm/s (Table 2's sample: cache hit after table2)
    bt7: dict[str, dict[str, float]] = {}
    for policy, group in groups.items():
        res = single_beats(ctx, policy, group, seed, bt_beats, [7.0])
        for s in group:
            bt7[s] = mean_ci(res[s]["beat_time_s"][0].astype(np.float64))
    paper2 = paper_table2_stats()
    paper4 = paper_table(4)
    L = ctx.scene.beat_length_mm

    per_seed, summary = [], []
    for s in strategies:
        f = found[s]
        d = pd.DataFrame({"strategy": s, "seed": seed_arr, "n_beats": beats,
                          "matching_speed_mm_s": f["matching_speed_mm_s"], "status": f["status"],
                          "no_miss_at_mm_s": f["low_mm_s"], "miss_at_mm_s": f["high_mm_s"],
                          "tolerance_mm_s": tol, "bracket_low_mm_s": lo, "bracket_high_mm_s": hi})
        for col in ("grid_first_miss_mm_s", "grid_last_ok_mm_s", "grid_monotone"):
            d[col] = pd.Series([pd.NA] * seeds, dtype="object")
        if s in grid_info:
            g = grid_info[s]
            d.loc[: grid_seeds - 1, "grid_first_miss_mm_s"] = g["first_miss"]
            d.loc[: grid_seeds - 1, "grid_last_ok_mm_s"] = g["last_ok"]
            d.loc[: grid_seeds - 1, "grid_monotone"] = g["monotone"]
        per_seed.append(d)
        v = f["matching_speed_mm_s"][f["status"] == "ok"]
        m = mean_ci(v)
        q = np.quantile(v, [0.05, 0.25, 0.5, 0.75, 0.95]) if v.size else [math.nan] * 5
        p4 = paper4[paper4.strategy == s]
        succ = p4[p4.total_time_50_beats_s.notna()].v_conveyor_mm_s
        fail = p4[p4.total_time_50_beats_s.isna()].v_conveyor_mm_s
        bt = bt7[s]
        row = {
            "strategy": s, "n_seeds": seeds, "n_beats": beats, "n_ok": int(v.size),
            "n_below_bracket": int((f["status"] == "below_bracket").sum()),
            "n_above_bracket": int((f["status"] == "above_bracket").sum()),
            "mean_matching_speed_mm_s": m["mean"], "sd_matching_speed_mm_s": m["sd"],
            "ci95_low_mm_s": m["lo"], "ci95_high_mm_s": m["hi"],
            "q05_mm_s": q[0], "q25_mm_s": q[1], "median_mm_s": q[2], "q75_mm_s": q[3], "q95_mm_s": q[4],
            "min_mm_s": float(v.min()) if v.size else math.nan, "max_mm_s": float(v.max()) if v.size else math.nan,
            "tolerance_mm_s": tol,
            "bt_7mm_s_s": bt["mean"], "bt_n_beats": bt["n"],
            "estimate_l_over_bt_mm_s": L / bt["mean"],
            "estimate_l_over_bt_ci95_low_mm_s": L / bt["hi"], "estimate_l_over_bt_ci95_high_mm_s": L / bt["lo"],
            "paper_matching_speed_mm_s": PAPER_MATCHING_SPEED.get(s, math.nan),
            "paper_bt_7mm_s_s": paper2.get(s, {}).get("mean", math.nan),
            "paper_l_over_bt_mm_s": L / paper2[s]["mean"] if s in paper2 else math.nan,
            "paper_table4_last_success_mm_s": float(succ.max()) if len(succ) else math.nan,
            "paper_table4_first_failure_mm_s": float(fail[fail > (succ.max() if len(succ) else -1)].min())
            if len(fail) else math.nan,
        }
        if s in grid_info:
            g = grid_info[s]
            bis = f["matching_speed_mm_s"][:grid_seeds]
            okm = np.isfinite(bis) & np.isfinite(g["first_miss"])
            row.update(grid_n_seeds=grid_seeds, grid_step_mm_s=grid_step,
                       grid_monotone_fraction=float(g["monotone"].mean()),
                       grid_mean_first_miss_mm_s=float(np.nanmean(g["first_miss"])) if np.isfinite(g["first_miss"]).any() else math.nan,
                       grid_max_abs_diff_bisection_mm_s=float(np.max(np.abs(bis[okm] - g["first_miss"][okm])))
                       if okm.any() else math.nan)
        summary.append(row)
    ctx.write_csv("matching_speed.csv", pd.concat(per_seed, ignore_index=True))
    ctx.write_csv("matching_speed_summary.csv", pd.DataFrame(summary))
    if grid_rows:
        ctx.write_csv("matching_speed_grid.csv", pd.concat(grid_rows, ignore_index=True))
    return {"strategies": list(strategies), "seeds": seeds, "beats": beats, "bracket_mm_s": [lo, hi],
            "iters": iters, "tolerance_mm_s": tol, "grid_seeds": grid_seeds, "grid_step_mm_s": grid_step,
            "seed": seed,
            "median_matching_speed_mm_s": {r["strategy"]: r["median_mm_s"] for r in summary}}
