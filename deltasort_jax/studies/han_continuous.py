"""Look-ahead planners in continuous runs with one drop-off point (issue 12, study 2).

Han, Feng & Yu (2020)'s continuous setting in this engine's physics: the ``fixed_dropoff``
preset (one drop-off point, the workspace as the reachable window, belt at 150 mm/s),
Poisson arrivals at ``rate`` items/s, one robot that may take any item of its window (the
line's window scope with K = 1, ``docs/line.md``). For every rate and policy: items picked
per minute of the run (throughput) and the loss rate, over ``streams`` streams of
``beats * items_per_beat`` items (``PRNGKey(seed + i)``, the same streams for every policy).

Policies (:data:`POLICIES`): FIFO (``fs``: the most downstream item first), nearest
(``greedy_nc``: the shortest two-move path), GRS (``greedy``), ``rollout`` (base GRS, 4
candidates, 6 picks deep) and ``dp`` (Han's sliding-window DP, W = 9, base FIFO). The
summary names, for each planner, its largest throughput gain over FIFO and over nearest and
the rate where it occurs, and the gains at the highest rate where some policy still loses
under 1 % of the items (Han's anchor: about 10 % over nearest and up to 40 % over FIFO).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..engine.line import window_items_needed
from ..engine.streams import StreamSpec
from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.motion import move_duration
from ..model.scene import Scene, load_scene, make_params
from ..planners.lookahead import DPConfig, RolloutConfig, line_decider
from ..runtime.frontend import stream_layouts_for_seeds
from ..runtime.line import make_line, run_line_batch, sorted_stream
from ..runtime.parallel import concurrent_map
from ..runtime.progress import progress_bar
from ..runtime.sweeps import check_seed
from . import stats
from .sizes import SIZES, profile_for

SUMMARY = "han_continuous_summary.json"
SCENE = "fixed_dropoff"
BASELINES = ("FIFO", "nearest")
LOW_LOSS = 0.01


def policies() -> dict[str, tuple[str, tuple]]:
    """Display name -> (line policy, deciders)."""
    return {
        "FIFO": ("fs", ()),
        "nearest": ("greedy_nc", ()),
        "GRS": ("greedy", ()),
        "rollout": ("rollout", (("rollout", line_decider("rollout", RolloutConfig(base="greedy", width=4,
                                                                                   horizon=6))),)),
        "dp W=9": ("dp", (("dp", line_decider("dp", DPConfig(window=9, base="fs"))),)),
    }


def runs(sc: Scene, *, seed: int, streams: int, beats: int, rates, names, speed: float, chunk: int,
         bar) -> pd.DataFrame:
    """One row per (rate, policy, stream)."""
    table = policies()
    rows = []
    seeds = np.arange(seed, seed + streams)
    layouts = {rate: stream_layouts_for_seeds(seeds, sc, beats, StreamSpec("poisson", rate_per_s=float(rate)), True,
                                              np.float32, np.full(streams, speed)) for rate in rates}
    # one window buffer for every rate (the densest stream's), one chunk width: one program per policy
    length = sc.x_max_mm - sc.x_min_mm + sc.lookahead_mm
    need = max(window_items_needed(x, length) for lay in layouts.values() for x in sorted_stream(lay)[0][..., 0])

    def one(name):  # one program per policy, run at every rate; two policies at a time
        policy, deciders = table[name]
        cfg = make_line(sc, 1, scope="window", policy=policy, deciders=deciders)
        out = {}
        for rate in rates:
            out[rate] = run_line_batch(sc, cfg, layouts[rate], speed, chunk=chunk, min_chunk=chunk,
                                       min_items=need + 1)
            bar.update(1)
        return out

    done = dict(zip(names, concurrent_map(one, names), strict=True))
    for rate in rates:
        for name in names:
            res = done[name][rate]
            picked = res["picked_per_robot"][:, 0]
            for i in range(streams):
                t = float(res["total_time_s"][i])
                rows.append({"rate_per_s": float(rate), "policy": name, "stream": int(seeds[i]),
                             "items": int(res["items"][i]), "picked": int(picked[i]), "missed": int(res["missed"][i]),
                             "total_time_s": t, "throughput_per_min": 60.0 * picked[i] / t if t > 0 else np.nan,
                             "loss_rate": float(res["missed"][i] / res["items"][i])})
    return pd.DataFrame(rows)


def summarize(df: pd.DataFrame, *, seed: int, size: dict, speed: float) -> dict:
    agg = {}
    for (rate, name), g in df.groupby(["rate_per_s", "policy"], sort=False):
        ci = stats.mean_ci(g["throughput_per_min"].to_numpy(np.float64))
        agg.setdefault(name, []).append({"rate_per_s": float(rate), "throughput_per_min": ci["mean"],
                                         "ci": [ci["lo"], ci["hi"]],
                                         "loss_rate": float(g["missed"].sum() / g["items"].sum())})
    mean = df.groupby(["rate_per_s", "policy"])["throughput_per_min"].mean().unstack()
    loss = df.groupby(["rate_per_s", "policy"]).apply(lambda g: g["missed"].sum() / g["items"].sum(),
                                                      include_groups=False).unstack()
    low = loss.index[(loss.min(axis=1) < LOW_LOSS).to_numpy()]
    anchor_rate = float(low.max()) if len(low) else None
    gains = {}
    for name in mean.columns:
        if name in BASELINES:
            continue
        gains[name] = {}
        for base in BASELINES:
            if base not in mean.columns:
                continue
            g = mean[name] / mean[base] - 1.0
            at = float(g.idxmax())
            gains[name][base] = {"largest_gain": float(g.max()), "at_rate_per_s": at,
                                 "gain_at_anchor": float(g.loc[anchor_rate]) if anchor_rate is not None else None}
    fifo_best_low = None
    if "FIFO" in mean.columns:
        lowest = mean.index.min()
        fifo_best_low = bool(mean.loc[lowest].idxmax() == "FIFO")
    highest = mean.index.max()
    return {
        "seed": seed, "scene": SCENE, "belt_speed_mm_s": speed,
        "sizes": {k: (list(v) if isinstance(v, tuple) else v) for k, v in size.items()},
        "policies": agg, "gains": gains, "anchor_rate_per_s": anchor_rate,
        "fifo_best_at_lowest_rate": fifo_best_low,
        "fifo_worst_at_highest_rate": bool(mean.loc[highest].idxmin() == "FIFO") if "FIFO" in mean.columns else None,
        "han": {"over_nearest": 0.10, "over_fifo": 0.40},
    }


def run(out_dir, *, quick: bool, seed: int = 0, progress: bool = True, scene=None, sizes: dict | None = None) -> dict:
    """The continuous fixed-drop-off study into ``out_dir``: ``han_continuous.csv`` and
    ``han_continuous_summary.json``. ``scene``: ignored (the study's scene is the
    ``fixed_dropoff`` preset, as :func:`deltasort_jax.studies.han_oneshot.run`'s)."""
    t0 = time.perf_counter()
    seed = check_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = load_scene(SCENE)
    size = {**SIZES[profile_for(quick)]["han_continuous"], **(sizes or {})}
    speed = float(size.get("speed", sc.belt_speed_mm_s))
    names = tuple(size["policies"])
    with progress_bar(len(size["rates"]) * len(names), "han continuous", progress) as bar:
        df = runs(sc, seed=seed, streams=size["streams"], beats=size["beats"], rates=size["rates"], names=names,
                  speed=speed, chunk=size["chunk"], bar=bar)
    atomic_write_csv(out / "han_continuous.csv", df, float_format="%.6g")
    summary = summarize(df, seed=seed, size=size, speed=speed)
    params = make_params(sc, dtype=np.float64)
    summary["move_s"] = {str(d): float(move_duration(np.float64(d), params)) for d in (100, 200, 400, 600)}
    summary["dwell_s"] = float(sc.pick_dwell_s + sc.place_dwell_s)
    summary["items_per_beat"] = int(sc.items_per_beat)
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_text(out / SUMMARY, json_text(summary, indent=1))
    return {"gains": summary["gains"], "wall_s": summary["wall_s"]}
