"""Table 2: six strategies at 7 mm/s, the 10-beat protocol and statistics over many beats."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pandas as pd

from ..files import atomic_write_text, json_text
from ..model.motion import accel_phase_time
from ..planners.ga import GAConfig
from ..runtime.sweeps import check_seed, is_writer
from .context import Context, check_count, check_speeds
from .paper import TABLE2_EXTRA, TABLE2_STRATEGIES, paper_table2_stats
from .runs import (
    planner_single_beats,
    planning_time_of_chunks,
    planning_time_per_beat,
    policy_groups,
    single_beats,
)
from .stats import consistent_with_mean_of, mean_ci, paired_sd_ratio, ratio_gain
from .strategies import check_strategies, get_strategy, with_baselines

PAIR_COLUMNS = ["strategy", "other", "n_beats", "gain_pct", "gain_ci95_low_pct", "gain_ci95_high_pct",
                "sd_ratio", "sd_ratio_p", "identical"]


def comparison_pairs(names) -> list[tuple[str, str]]:
    """The paired comparisons the report discusses: every strategy against its FS
    baseline, the two FS orders against each other, GRS against GRS-NC of one order."""
    pairs = []
    for s in names:
        st = get_strategy(s)
        if not st.is_baseline and st.baseline in names:
            pairs.append((s, st.baseline))
        elif st.is_baseline and st.name != "FS1" and "FS1" in names:
            pairs.append((s, "FS1"))
        if st.family == "GRS":
            nc = next((o for o in names if get_strategy(o).family == "GRS-NC" and get_strategy(o).order == st.order),
                      None)
            if nc:
                pairs.append((s, nc))
    return pairs


def paired_comparisons(samples: dict[str, dict[str, np.ndarray]]) -> pd.DataFrame:
    """Gain of ``strategy`` over ``other`` on their common beats (paired delta-method
    interval), the SD ratio SD(strategy) / SD(other) with the Pitman-Morgan p-value,
    and whether their beat times are identical on every beat."""
    rows = []
    for s, o in comparison_pairs(list(samples)):
        b = samples[s]["beat_time_s"].astype(np.float64)
        a = samples[o]["beat_time_s"][: b.size].astype(np.float64)
        g = ratio_gain(a, b)
        pm = paired_sd_ratio(a, b)
        rows.append({"strategy": s, "other": o, "n_beats": b.size, "gain_pct": g["gain"],
                     "gain_ci95_low_pct": g["lo"], "gain_ci95_high_pct": g["hi"], "sd_ratio": pm["ratio"],
                     "sd_ratio_p": pm["p"], "identical": bool(b.size and np.array_equal(a, b))})
    return pd.DataFrame(rows, columns=PAIR_COLUMNS)


def fixed_shares(scene, fs1: dict[str, np.ndarray] | None) -> dict[str, float | None]:
    """The part of every move that no pick order can change (the report's "why").

    Every bow climbs and descends h, so ``2h - (4 - pi) R`` of each path and
    ``(2h - (4 - pi) R) / v_max + T_a`` of each move's duration (plus the dwells) do
    not depend on the item; with FS1's beats, also the mean move length and the
    shares of path and time per item that are fixed.
    """
    fixed_path = 2 * scene.h_mm - (4 - math.pi) * scene.corner_radius_mm
    t_a = float(accel_phase_time(scene.v_max_mm_s, scene.a_max_mm_s2))
    fixed_time = fixed_path / scene.v_max_mm_s + t_a
    dwell = scene.pick_dwell_s + scene.place_dwell_s
    out = {"fixed_path_mm": fixed_path, "accel_time_s": t_a, "fixed_time_s": fixed_time, "dwell_s": dwell,
           "mean_move_mm": None, "time_per_item_s": None, "fixed_path_share": None, "fixed_time_share": None}
    if fs1 is not None and np.isfinite(fs1["strokes_mm"]).all():
        per_move = float(np.mean(fs1["strokes_mm"].astype(np.float64))) / (2 * scene.items_per_beat)
        per_item = float(np.mean(fs1["beat_time_s"].astype(np.float64))) / scene.items_per_beat
        out.update(mean_move_mm=per_move, time_per_item_s=per_item, fixed_path_share=fixed_path / per_move,
                   fixed_time_share=(2 * fixed_time + dwell) / per_item)
    return out


def run_table2(ctx: Context, *, seed: int = 0, beats: int = 1000, protocol_beats: int = 10,
               ges_beats: int = 32, speed: float = 7.0, strategies=TABLE2_STRATEGIES + TABLE2_EXTRA,
               ga_config=None) -> dict:
    """Table 2 at ``speed``: the 10-beat protocol and statistics over ``beats`` beats.

    Writes ``table2_beats.csv`` (the paper's layout, one row per protocol beat, then
    ``mean`` and ``sd``), ``table2_stats.csv`` (one row per strategy),
    ``table2_samples.csv`` (every beat time) and ``table2_pairs.csv`` (the paired
    comparisons of :func:`paired_comparisons`).
    """
    seed = check_seed(seed)
    beats = check_count("beats", beats, 2, 10_000_000)
    protocol_beats = check_count("protocol_beats", protocol_beats, 1, beats)
    ges_beats = check_count("ges_beats", ges_beats, 0, beats)
    (speed,) = check_speeds([speed], ctx.scene, "speed")
    strategies = with_baselines(check_strategies(strategies))
    ges = [s for s in strategies if get_strategy(s).is_planner]
    ga_note = ""
    if ges:
        if ges_beats == 0:
            ga_note = "GES not run (--ges-beats 0)"
        else:
            ga_config = ga_config or GAConfig()
    run_ges = bool(ges) and not ga_note

    samples: dict[str, dict[str, np.ndarray]] = {}
    planning: dict[str, tuple[float, str]] = {}
    for policy, group in policy_groups(strategies).items():
        res = single_beats(ctx, policy, group, seed, beats, [speed])
        for s in group:
            samples[s] = {f: v[0] for f, v in res[s].items()}
            planning[s] = (planning_time_per_beat(ctx, s, seed, speed), "")
    if run_ges:
        ges_res = {s: planner_single_beats(ctx, s, seed, ges_beats,  # other planners: their default config
                                           ga_config if get_strategy(s).runner == "ga" else None, speed) for s in ges}
        planning.update(planning_time_of_chunks(ges_res))
        for s in ges:
            samples[s] = {"beat_time_s": ges_res[s]["beat_time_s"], "misses": ges_res[s]["misses"],
                          "strokes_mm": ges_res[s]["strokes_mm"]}

    paper = paper_table2_stats()
    # ---- the 10-beat protocol, in the paper's column layout
    protocol = pd.DataFrame({"beat": [str(i + 1) for i in range(protocol_beats)]})
    # the paper's columns, then those of strategies the paper does not have (plugins)
    for s in TABLE2_STRATEGIES + tuple(s for s in strategies if not get_strategy(s).in_paper):
        if s not in strategies:
            continue
        base = samples[get_strategy(s).baseline]["beat_time_s"][:protocol_beats].astype(np.float64)
        bt = np.full(protocol_beats, np.nan)
        if s in samples:
            got = samples[s]["beat_time_s"][:protocol_beats].astype(np.float64)
            bt[: got.size] = got
        protocol[f"BT_{s}_s"] = bt
        if not get_strategy(s).is_baseline:
            protocol[f"P_{s}_pct"] = 100.0 * (base - bt) / base
            st = planning.get(s, (math.nan, ""))[0] if s in samples else math.nan
            protocol[f"ST_{s}_s"] = np.where(np.isfinite(bt), st, np.nan)
    protocol["seed"] = seed + np.arange(protocol_beats)
    num = protocol.drop(columns=["beat", "seed"])
    mean_row = num.mean(axis=0, skipna=True)
    sd_row = num.std(axis=0, ddof=1)
    sd_row[[c for c in num.columns if not c.startswith("BT_")]] = np.nan
    extra = pd.DataFrame([{"beat": "mean", **mean_row.to_dict()}, {"beat": "sd", **sd_row.to_dict()}])
    protocol = pd.concat([protocol, extra], ignore_index=True)
    protocol["seed"] = protocol["seed"].astype("Int64")

    # ---- statistics over the whole sample
    rows = []
    for s in strategies:
        base_name = get_strategy(s).baseline
        row: dict[str, Any] = {"strategy": s, "baseline": base_name, "belt_speed_mm_s": speed}
        pv = paper.get(s, {"mean": math.nan, "sd": math.nan, "gain": math.nan, "st": math.nan})
        if s not in samples:
            row.update(n_beats=0, note=ga_note)
            for k in ("mean_beat_time_s", "sd_beat_time_s", "ci95_low_s", "ci95_high_s", "gain_pct",
                      "gain_ci95_low_pct", "gain_ci95_high_pct", "mean_beat_gain_pct",
                      "planning_s_per_beat", "planning_s_per_step", "protocol_mean_beat_time_s",
                      "missed_items"):
                row[k] = math.nan
        else:
            bt = samples[s]["beat_time_s"].astype(np.float64)
            m = mean_ci(bt)
            base = samples[base_name]["beat_time_s"][: bt.size].astype(np.float64)
            g = ratio_gain(base, bt)
            per_beat_gain = 100.0 * (base - bt) / base
            st, st_note = planning[s]
            note = st_note
            if s in ges:
                note = "; ".join(x for x in (f"GES on the first {bt.size} beats (GA: pop "
                                             f"{ga_config.pop_size}, {ga_config.generations} generations)",
                                             st_note) if x)
            row.update(
                n_beats=bt.size, mean_beat_time_s=m["mean"], sd_beat_time_s=m["sd"],
                ci95_low_s=m["lo"], ci95_high_s=m["hi"],
                gain_pct=g["gain"] if s != base_name else 0.0,
                gain_ci95_low_pct=g["lo"] if s != base_name else math.nan,
                gain_ci95_high_pct=g["hi"] if s != base_name else math.nan,
                mean_beat_gain_pct=float(per_beat_gain.mean()) if s != base_name else 0.0,
                planning_s_per_beat=st, planning_s_per_step=st / ctx.scene.items_per_beat,
                protocol_mean_beat_time_s=float(bt[:protocol_beats].mean()),
                missed_items=int(samples[s]["misses"].sum()), note=note,
            )
            ok_mean, z_mean = consistent_with_mean_of(pv["mean"], bt)
            ok_gain, z_gain = (consistent_with_mean_of(pv["gain"], per_beat_gain)
                               if s != base_name else (None, math.nan))
            row.update(paper_mean_consistent=ok_mean, paper_mean_z=z_mean,
                       paper_gain_consistent=ok_gain, paper_gain_z=z_gain)
        row.update(paper_mean_beat_time_s=pv["mean"], paper_sd_s=pv["sd"], paper_gain_pct=pv["gain"],
                   paper_planning_s_per_beat=pv["st"])
        rows.append(row)
    stats_cols = ["strategy", "n_beats", "mean_beat_time_s", "sd_beat_time_s", "ci95_low_s", "ci95_high_s",
                  "gain_pct", "gain_ci95_low_pct", "gain_ci95_high_pct", "planning_s_per_beat",
                  "paper_mean_beat_time_s", "paper_sd_s", "paper_gain_pct",
                  "baseline", "belt_speed_mm_s", "mean_beat_gain_pct", "planning_s_per_step",
                  "paper_planning_s_per_beat", "protocol_mean_beat_time_s", "missed_items",
                  "paper_mean_consistent", "paper_mean_z", "paper_gain_consistent", "paper_gain_z", "note"]
    stats_df = pd.DataFrame(rows).reindex(columns=stats_cols)
    sample_df = pd.concat([
        pd.DataFrame({"strategy": s, "seed": seed + np.arange(v["beat_time_s"].size),
                      "beat_time_s": v["beat_time_s"].astype(np.float64), "missed_items": v["misses"],
                      "path_mm": v["strokes_mm"].astype(np.float64)})
        for s, v in samples.items()], ignore_index=True)
    ctx.write_csv("table2_beats.csv", protocol)
    ctx.write_csv("table2_stats.csv", stats_df)
    ctx.write_csv("table2_samples.csv", sample_df)
    ctx.write_csv("table2_pairs.csv", paired_comparisons(samples))
    if is_writer():
        atomic_write_text(ctx.out_dir / "table2_structure.json",
                          json_text(fixed_shares(ctx.scene, samples.get("FS1"))) + "\n")
    return {"strategies": list(strategies), "beats": beats, "protocol_beats": protocol_beats,
            "ges_beats": ges_beats if run_ges else 0, "speed_mm_s": speed, "seed": seed,
            "ga_note": ga_note,
            "ga_config": dataclasses.asdict(ga_config) if run_ges else None,
            "mean_beat_time_s": {r["strategy"]: r["mean_beat_time_s"] for r in rows},
            "gain_pct": {r["strategy"]: r["gain_pct"] for r in rows}}
