"""Table 4: continuous 50-beat runs, success rates and total times."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..runtime.sweeps import check_seed
from .context import Context, check_count, check_speeds
from .paper import TABLE4_SPEEDS, TABLE4_STRATEGIES, paper_table
from .runs import continuous_runs, policy_groups
from .stats import mean_ci, wilson
from .strategies import check_strategies


def run_table4(ctx: Context, *, seed: int = 0, seeds: int = 200, beats: int = 50,
               speeds=TABLE4_SPEEDS, strategies=TABLE4_STRATEGIES) -> dict:
    """Table 4: continuous ``beats``-beat runs of ``seeds`` streams at each speed.

    Writes ``table4.csv`` (per strategy and speed: success rate = share of streams
    with no missed item, total time over the successful ones) and ``table4_runs.csv``.
    """
    seed = check_seed(seed)
    seeds = check_count("seeds", seeds, 1, 10_000_000)
    beats = check_count("beats", beats, 1, 100_000)
    speeds = check_speeds(speeds, ctx.scene)
    strategies = check_strategies(strategies, planners=False)
    paper = {(r.strategy, round(r.v_conveyor_mm_s, 3)): r.total_time_50_beats_s
             for r in paper_table(4).itertuples()}
    seed_arr = seed + np.arange(seeds)
    rows, runs = [], []
    for policy, group in policy_groups(strategies).items():
        res = continuous_runs(ctx, policy, group, seed_arr, speeds, beats)
        for s in group:
            r = res[s]
            for j, speed in enumerate(speeds):
                total = r["total_time_s"][j].astype(np.float64)
                missed = r["missed_items"][j]
                ok = missed == 0
                k = int(ok.sum())
                m = mean_ci(total[ok])
                lo, hi = wilson(k, seeds)
                p = paper.get((s, round(speed, 3)), math.nan)
                rows.append({
                    "strategy": s, "v_conveyor_mm_s": speed, "n_beats": beats, "n_seeds": seeds,
                    "n_success": k, "success_rate": k / seeds, "success_ci95_low": lo, "success_ci95_high": hi,
                    "mean_total_time_s": m["mean"], "sd_total_time_s": m["sd"],
                    "ci95_low_s": m["lo"], "ci95_high_s": m["hi"],
                    "mean_beat_time_s": m["mean"] / beats if k else math.nan,
                    "mean_missed_items": float(missed.mean()),
                    "paper_total_time_s": p,
                    "paper_success": (not math.isnan(p)) if (s, round(speed, 3)) in paper else None,
                })
                runs.append(pd.DataFrame({
                    "strategy": s, "v_conveyor_mm_s": speed, "seed": seed_arr, "n_beats": beats,
                    "total_time_s": total, "missed_items": missed,
                    "first_miss_beat": r["first_miss_beat"][j],
                    "mean_beat_time_s": r["mean_beat_time_s"][j].astype(np.float64)}))
    df = pd.DataFrame(rows)
    order = {s: i for i, s in enumerate(strategies)}
    df = df.sort_values(["strategy", "v_conveyor_mm_s"], key=lambda c: c.map(order) if c.name == "strategy"
                        else c, kind="stable").reset_index(drop=True)
    ctx.write_csv("table4.csv", df)
    ctx.write_csv("table4_runs.csv", pd.concat(runs, ignore_index=True))
    return {"strategies": list(strategies), "seeds": seeds, "beats": beats, "speeds_mm_s": list(speeds),
            "seed": seed,
            "success_rate": {f"{r['strategy']}@{r['v_conveyor_mm_s']:g}": r["success_rate"] for r in rows}}
