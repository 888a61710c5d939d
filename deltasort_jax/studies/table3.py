"""Table 3: single-beat mean, SD and belt travel per beat at 6 .. 8.5 mm/s."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ..runtime.sweeps import check_seed
from .context import Context, check_count, check_speeds
from .paper import TABLE3_SPEEDS, TABLE3_STRATEGIES, paper_table
from .runs import policy_groups, single_beats
from .stats import consistent_with_mean_of, mean_ci
from .strategies import check_strategies


def run_table3(ctx: Context, *, seed: int = 0, beats: int = 1000, speeds=TABLE3_SPEEDS,
               strategies=TABLE3_STRATEGIES) -> dict:
    """Table 3: single-beat mean, SD and belt travel per beat at each speed.

    One vmapped program over speeds x layouts (x orders) per policy. Writes
    ``table3.csv`` and ``table3_trend.csv`` (slope of beat time over belt speed).
    """
    seed = check_seed(seed)
    beats = check_count("beats", beats, 2, 10_000_000)
    speeds = check_speeds(speeds, ctx.scene)
    strategies = check_strategies(strategies, planners=False)
    paper = paper_table(3)
    paper = {(r.strategy, round(r.v_conveyor_mm_s, 3)): r for r in paper.itertuples()}
    v = np.asarray(speeds)
    rows, trend = [], []
    for policy, group in policy_groups(strategies).items():
        res = single_beats(ctx, policy, group, seed, beats, speeds)
        for s in group:
            bt = res[s]["beat_time_s"].astype(np.float64)  # (n_speeds, n)
            for j, speed in enumerate(speeds):
                m = mean_ci(bt[j])
                p = paper.get((s, round(speed, 3)))
                ok, z = consistent_with_mean_of(p.mean_beat_time_s if p else math.nan, bt[j])
                rows.append({
                    "strategy": s, "v_conveyor_mm_s": speed, "n_beats": m["n"],
                    "mean_beat_time_s": m["mean"], "sd_beat_time_s": m["sd"],
                    "ci95_low_s": m["lo"], "ci95_high_s": m["hi"],
                    "conveyor_distance_mm": speed * m["mean"],
                    "conveyor_distance_ci95_low_mm": speed * m["lo"],
                    "conveyor_distance_ci95_high_mm": speed * m["hi"],
                    "missed_items": int(res[s]["misses"][j].sum()),
                    "paper_mean_beat_time_s": p.mean_beat_time_s if p else math.nan,
                    "paper_sd_s": p.sd_beat_time_s if p else math.nan,
                    "paper_conveyor_distance_mm": p.conveyor_distance_mm if p else math.nan,
                    "paper_mean_consistent": ok, "paper_mean_z": z,
                })
            if v.size >= 2:
                # per-layout least-squares slope of beat time over belt speed (paired)
                vc = v - v.mean()
                slopes = (vc[:, None] * bt).sum(axis=0) / (vc * vc).sum()
                m = mean_ci(slopes)
                pv = [paper[(s, round(x, 3))].mean_beat_time_s for x in speeds if (s, round(x, 3)) in paper]
                pvs = [x for x in speeds if (s, round(x, 3)) in paper]
                p_slope = (float(np.polyfit(pvs, pv, 1)[0]) if len(pvs) >= 2 else math.nan)
                trend.append({"strategy": s, "slope_s_per_mm_s": m["mean"], "slope_ci95_low": m["lo"],
                              "slope_ci95_high": m["hi"], "paper_slope_s_per_mm_s": p_slope,
                              "speeds_mm_s": " ".join(f"{x:g}" for x in speeds), "n_beats": beats})
    df = pd.DataFrame(rows)
    order = {s: i for i, s in enumerate(strategies)}
    df = df.sort_values(["strategy", "v_conveyor_mm_s"], key=lambda c: c.map(order) if c.name == "strategy"
                        else c, kind="stable").reset_index(drop=True)
    ctx.write_csv("table3.csv", df)
    if trend:
        ctx.write_csv("table3_trend.csv", pd.DataFrame(trend))
    return {"strategies": list(strategies), "beats": beats, "speeds_mm_s": list(speeds), "seed": seed}
