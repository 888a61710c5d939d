"""REPORT.md, rendered from a results folder: rendering only, no computation.

:func:`write_report` reads the CSV/JSON files that the studies wrote
(:mod:`deltasort_jax.studies.reproduce`) and ``manifest.json``, and renders every
number of the paper beside ours with our 95 % intervals, and a plain statement of
what reproduced and what did not. Statistics come from the files; the paper's numbers
from :mod:`deltasort_jax.studies.paper`. It can be rebuilt from any results folder:
``deltasort report --out results`` (or ``write_report("results")``).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..files import atomic_write_text, read_csv_columns, read_json
from ..model.scene import Scene, from_mapping
from ..runtime.sweeps import is_writer
from ..studies.paper import (
    PAPER_MATCHING_SPEED,
    PAPER_ST_TEXT,
    PAPER_TEXT_NUMBERS,
    paper_table,
    paper_table2_stats,
)
from ..studies.strategies import PAPER_STRATEGIES, get_strategy
from . import analysis, figures


# ---------------------------------------------------------------------------------
# formatting
# ---------------------------------------------------------------------------------
def _isnan(x) -> bool:
    try:
        return x is None or (isinstance(x, float) and math.isnan(x)) or pd.isna(x)
    except (TypeError, ValueError):
        return False


def f(x, nd: int = 2) -> str:
    """A number with ``nd`` decimals, or an en dash where there is none."""
    if _isnan(x):
        return "–"
    return f"{float(x):.{nd}f}"


def ci(lo, hi, nd: int = 2) -> str:
    if _isnan(lo) or _isnan(hi):
        return ""
    return f" [{float(lo):.{nd}f}, {float(hi):.{nd}f}]"


def md_table(header: list[str], rows: list[list[Any]]) -> str:
    out = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# the key columns of the results files the report reads (a file without them is corrupted)
_KEY_COLUMNS = {"table2_beats.csv": ("beat",), "table2_pairs.csv": ()}


def _read(out_dir: Path, name: str) -> pd.DataFrame | None:
    """``out_dir/name`` (None if absent); a ``ValueError`` naming the file if it is
    unreadable or lacks its key columns (``strategy`` unless :data:`_KEY_COLUMNS` says)."""
    p = Path(out_dir) / name
    return read_csv_columns(p, _KEY_COLUMNS.get(name, ("strategy",))) if p.exists() else None


def _verdict(ok) -> str:
    if ok is None or _isnan(ok):
        return ""
    return "yes" if bool(ok) in (True,) or str(ok) == "True" else "no"


# ---------------------------------------------------------------------------------
# the four tables
# ---------------------------------------------------------------------------------
def _paper_table2_md() -> str:
    t = paper_table(2, as_str=True)
    return md_table(list(t.columns), t.values.tolist())


def table2_md(out_dir: Path, scene=None) -> tuple[str, list[str]]:
    """Markdown of Table 2 and the summary findings it supports."""
    scene = scene or Scene()
    beats = _read(out_dir, "table2_beats.csv")
    stats = _read(out_dir, "table2_stats.csv")
    pairs = _read(out_dir, "table2_pairs.csv")
    if beats is None or stats is None:
        return "## Table 2\n\nNot run (no table2_stats.csv).\n", []
    st = stats.set_index("strategy")
    speed = float(stats.belt_speed_mm_s.iloc[0])
    lines = [f"## Table 2: six strategies at {speed:g} mm/s", ""]
    lines += ["**The paper's Table 2** (10 beats; as printed):", "", _paper_table2_md(), ""]
    cols = [c for c in beats.columns if c != "seed"]
    fmt_rows = []
    for _, r in beats.iterrows():
        row = [r["beat"]]
        for c in cols[1:]:
            row.append(f(r[c], 4 if c.startswith("ST_") else 2))
        fmt_rows.append(row)
    lines += [f"**Ours, the same protocol** (beats 1-{len(beats) - 2}: layouts of seeds "
              f"{int(beats.seed.iloc[0])}..{int(beats.seed.iloc[len(beats) - 3])}; ST = measured batch wall "
              "time per beat, see below):", "", md_table(cols, fmt_rows), ""]
    rows = []
    for s, r in st.iterrows():
        n = int(r.n_beats) if not _isnan(r.n_beats) else 0
        rows.append([
            s, n,
            f(r.mean_beat_time_s) + ci(r.ci95_low_s, r.ci95_high_s), f(r.sd_beat_time_s),
            f(r.paper_mean_beat_time_s), f(r.paper_sd_s),
            (f(r.gain_pct) + ci(r.gain_ci95_low_pct, r.gain_ci95_high_pct)) if not str(s).startswith("FS") else "",
            f(r.paper_gain_pct),
            f(r.planning_s_per_beat, 5) if not _isnan(r.planning_s_per_beat) else "–",
            f(r.paper_planning_s_per_beat, 4),
            _verdict(r.paper_mean_consistent), _verdict(r.paper_gain_consistent),
            r.note if isinstance(r.note, str) else "",
        ])
    lines += ["**Statistics** over the single-beat sample (95 % t-intervals; gain P = (BT_FS - BT_X) / BT_FS "
              "with a paired delta-method interval on the same layouts; 'consistent' = the paper's 10-beat "
              "mean lies within the 95 % range of a 10-beat mean under our distribution):", "",
              md_table(["strategy", "n beats", "mean BT s [95% CI]", "SD s", "paper BT s", "paper SD s",
                        "gain P % [95% CI]", "paper P %", "ST s/beat", "paper ST s",
                        "paper mean consistent", "paper gain consistent", "note"], rows), ""]

    findings: list[str] = []
    g = lambda s, c: st.loc[s, c] if s in st.index else math.nan  # noqa: E731
    paper2_fs1 = paper_table2_stats()["FS1"]["mean"]
    if "FS1" in st.index:
        findings.append(
            f"**Calibration.** FS1's mean beat time at {speed:g} mm/s is {f(g('FS1', 'mean_beat_time_s'))} s "
            f"[{f(g('FS1', 'ci95_low_s'))}, {f(g('FS1', 'ci95_high_s'))}] (paper {f(paper2_fs1)} s). The scene's a_max "
            "was calibrated for 28.0 s on seed 0's 1000 beats, so this agreement holds by construction.")
    paper2 = paper_table2_stats()
    pair = pairs.set_index(["strategy", "other"]) if pairs is not None else None

    def pair_row(s, o):
        return pair.loc[(s, o)] if pair is not None and (s, o) in pair.index else None

    fs12 = pair_row("FS2", "FS1")
    if fs12 is not None:
        lo, hi = fs12.gain_ci95_low_pct, fs12.gain_ci95_high_pct
        findings.append(
            f"**FS1 vs FS2.** The paper finds no significant difference ({f(paper2['FS1']['mean'])} vs "
            f"{f(paper2['FS2']['mean'])} s). Ours: "
            f"{f(g('FS1', 'mean_beat_time_s'))} vs {f(g('FS2', 'mean_beat_time_s'))} s; FS2's gain over FS1 "
            f"{f(fs12.gain_pct)} % [{f(lo)}, {f(hi)}] "
            + ("(no significant difference: reproduced)." if lo <= 0 <= hi
               else "(a significant difference, though small)."))
    for s in [x.name for fam in ("GRS", "GES") for x in PAPER_STRATEGIES if x.family == fam]:
        if s not in st.index:
            continue
        r = st.loc[s]
        if _isnan(r.mean_beat_time_s):
            findings.append(f"**{s}.** Not run: {r.note}. The paper reports a gain of {f(r.paper_gain_pct)} %.")
            continue
        ok = _verdict(r.paper_gain_consistent) == "yes"
        lo, hi = r.gain_ci95_low_pct, r.gain_ci95_high_pct
        sig = "significantly positive" if lo > 0 else "significantly negative" if hi < 0 else "not significant"
        findings.append(
            f"**{s} gain over {get_strategy(s).baseline}: {'reproduced' if ok else 'not reproduced'}.** Ours "
            f"{f(r.gain_pct)} % [{f(lo)}, {f(hi)}] over {int(r.n_beats)} beats ({sig}); the paper reports "
            f"{f(r.paper_gain_pct)} % over 10 beats"
            + ("." if ok else f", outside what 10 beats of our distribution would give (z = {f(r.paper_gain_z)})."))
    for s, base in [(x.name, x.baseline) for x in PAPER_STRATEGIES if x.family == "GRS"]:
        pm = pair_row(s, base)
        if pm is not None and s in st.index and not _isnan(st.loc[s, "sd_beat_time_s"]):
            paper_ratio = st.loc[s, "paper_sd_s"] / st.loc[base, "paper_sd_s"]
            ok = pm.sd_ratio < 1 and pm.sd_ratio_p < 0.05
            findings.append(
                f"**SD of {s} vs {base}: {'reproduced in direction' if ok else 'not reproduced'}.** Paper "
                f"{f(st.loc[s, 'paper_sd_s'])} vs {f(st.loc[base, 'paper_sd_s'])} s (ratio {f(paper_ratio)}: "
                f"greedy much less variable); ours {f(st.loc[s, 'sd_beat_time_s'])} vs "
                f"{f(st.loc[base, 'sd_beat_time_s'])} s (ratio {f(pm.sd_ratio)}, Pitman-Morgan p = "
                f"{f(pm.sd_ratio_p, 3)}).")
    for s, nc in [(x.name, y.name) for x in PAPER_STRATEGIES for y in PAPER_STRATEGIES
                  if x.family == "GRS" and y.family == "GRS-NC" and x.order == y.order]:
        pm = pair_row(s, nc)
        if pm is not None and bool(pm.identical):
            mean_bt = g(s, "mean_beat_time_s")
            findings.append(
                f"**{s} = {nc} in single beats.** Their beat times are identical on all {int(pm.n_beats)} beats: "
                "the cost function's f(x) (eq. 12) is 0 for x >= 0, and in a single beat the items start in "
                f"[x_max - L_beat, x_max] = [{scene.x_max_mm - scene.beat_length_mm:g}, {scene.x_max_mm:g}] mm "
                f"and travel only v x BT = {speed * mean_bt:.0f} mm during the beat, so no candidate ever has "
                "x < 0 and lambda f never acts. The cost function can only matter in continuous runs "
                "(Table 4), where a backlog pushes items downstream.")
    if "GRS1" in st.index and not _isnan(st.loc["GRS1", "planning_s_per_step"]):
        findings.append(
            f"**Planning time.** GRS: {f(st.loc['GRS1', 'planning_s_per_beat'], 5)} s per beat in a batch "
            f"({f(st.loc['GRS1', 'planning_s_per_step'] * 1e6, 2)} µs per step) vs the paper's "
            f"{f(paper2['GRS1']['st'], 4)} s per beat ({PAPER_ST_TEXT['GRS1_per_step']} s per step; the paper's "
            f"text gives ST_GRS2/60 = {PAPER_ST_TEXT['GRS2_per_step']} s, but {f(paper2['GRS2']['st'], 4)}/60 = "
            f"{paper2['GRS2']['st'] / 60:.5f} s), against the 60/140 = 0.4286 s cycle budget. Ours is the "
            "vectorised throughput of a whole beat (selection and motion simulation) on this CPU."
            + (f" GES: {f(st.loc['GES1', 'planning_s_per_beat'], 3)} s per beat (paper "
               f"{PAPER_ST_TEXT['GES1_per_beat']} s per beat; the text says ST_GES2 = {PAPER_ST_TEXT['GES2_per_beat']} "
               f"s where Table 2 has {f(paper2['GES2']['st'])} s)."
               if "GES1" in st.index and not _isnan(st.loc["GES1", "planning_s_per_beat"]) else ""))
    return "\n".join(lines), findings


def table3_md(out_dir: Path, scene=None) -> tuple[str, list[str]]:
    scene = scene or Scene()
    t3 = _read(out_dir, "table3.csv")
    if t3 is None:
        return "## Table 3\n\nNot run (no table3.csv).\n", []
    trend = _read(out_dir, "table3_trend.csv")
    rows = []
    for _, r in t3.iterrows():
        rows.append([r.strategy, f"{r.v_conveyor_mm_s:g}", int(r.n_beats),
                     f(r.mean_beat_time_s) + ci(r.ci95_low_s, r.ci95_high_s), f(r.sd_beat_time_s),
                     f(r.conveyor_distance_mm) + ci(r.conveyor_distance_ci95_low_mm, r.conveyor_distance_ci95_high_mm),
                     f(r.paper_mean_beat_time_s), f(r.paper_sd_s), f(r.paper_conveyor_distance_mm),
                     _verdict(r.paper_mean_consistent)])
    lines = ["## Table 3: beat time and belt travel at 6-8.5 mm/s", "",
             "Belt travel per beat = belt speed x mean beat time. Paper values as printed (Table 3 lists the "
             "same 10 beats as Table 2 at 7 mm/s).", "",
             md_table(["strategy", "v mm/s", "n", "mean BT s [95% CI]", "SD s", "belt travel mm [95% CI]",
                       "paper BT s", "paper SD s", "paper travel mm", "paper mean consistent"], rows), ""]
    findings = []
    if trend is not None:
        trows = []
        for _, r in trend.iterrows():
            trows.append([r.strategy, f(r.slope_s_per_mm_s, 3) + ci(r.slope_ci95_low, r.slope_ci95_high, 3),
                          f(r.paper_slope_s_per_mm_s, 3)])
        lines += ["Trend of the beat time with the belt speed (per-layout least-squares slope, s per mm/s):", "",
                  md_table(["strategy", "ours [95% CI]", "paper"], trows), ""]
        agree = []
        for _, r in trend.iterrows():
            ps = np.sign(r.paper_slope_s_per_mm_s)
            ours = 1 if r.slope_ci95_low > 0 else -1 if r.slope_ci95_high < 0 else 0
            agree.append(f"{r.strategy} {'agrees' if ours == ps else 'differs'} (paper "
                         f"{'+' if ps > 0 else '-'}, ours {'+' if ours > 0 else '-' if ours < 0 else '0 (n.s.)'})")
        text = "**Table 3 trends** (sign of d BT / d v): " + "; ".join(agree) + "."
        if (trend.slope_ci95_high < 0).all():
            text += (" All our beat times fall with the belt speed: the items start upstream of the box "
                     f"(x {scene.x_max_mm - scene.beat_length_mm:g}-{scene.x_max_mm:g} mm, box centred at x = "
                     f"{scene.box_center_xy_mm[0]:g} mm), and a faster belt brings them closer to it during the beat, "
                     "shortening the moves; the paper's rising FS1/GRS1 times suggest a different placement of "
                     "its box (not given in the paper).")
        findings.append(text)
    n_ok = int((t3.paper_mean_consistent.astype(str) == "True").sum())
    n_all = int(t3.paper_mean_consistent.notna().sum())
    findings.append(f"**Table 3 means:** {n_ok} of {n_all} paper means are consistent with ours (10-beat test).")
    return "\n".join(lines), findings


def table4_md(out_dir: Path) -> tuple[str, list[str]]:
    t4 = _read(out_dir, "table4.csv")
    if t4 is None:
        return "## Table 4\n\nNot run (no table4.csv).\n", []
    speeds = sorted(t4.v_conveyor_mm_s.unique())
    strategies = list(dict.fromkeys(t4.strategy))
    n_seeds = int(t4.n_seeds.iloc[0])
    n_beats = int(t4.n_beats.iloc[0])
    paper = paper_table(4, as_str=True)
    pmap = {(r.strategy, float(r.v_conveyor_mm_s)): r.total_time_50_beats_s for r in paper.itertuples()}
    rows_rate, rows_time = [], []
    agree = total = 0
    for s in strategies:
        rr, rt = [s], [s]
        for v in speeds:
            r = t4[(t4.strategy == s) & (t4.v_conveyor_mm_s == v)].iloc[0]
            rr.append(f"{r.success_rate:.2f}" + ci(r.success_ci95_low, r.success_ci95_high))
            p = pmap.get((s, float(v)))
            ptxt = "/" if p == "" else (p if p is not None else "n/a")
            rt.append(f"{f(r.mean_total_time_s, 1)} ± {f(r.sd_total_time_s, 1)} (paper {ptxt})")
            if p is not None:
                total += 1
                agree += int((p != "") == (r.success_rate >= 0.5))
        rows_rate.append(rr)
        rows_time.append(rt)
    hdr = ["strategy"] + [f"{v:g} mm/s" for v in speeds]
    lines = [f"## Table 4: continuous {n_beats}-beat runs", "",
             f"Success rate = share of {n_seeds} random streams with no missed item (95 % Wilson interval); "
             "the paper's slash means its one run missed an item.", "", md_table(hdr, rows_rate), "",
             f"Total time of the {n_beats} beats over the successful streams, mean ± SD, s (paper's total "
             "beside it; '/' = the paper's run failed):", "", md_table(hdr, rows_time), ""]
    edges = []
    for s in strategies:
        sub = t4[t4.strategy == s].sort_values("v_conveyor_mm_s")
        ok = sub[sub.success_rate >= 0.5].v_conveyor_mm_s
        pv = [float(r.v_conveyor_mm_s) for r in paper.itertuples() if r.strategy == s and r.total_time_50_beats_s != ""]
        edges.append(f"{s} {max(ok):g}" if len(ok) else f"{s} none")
        edges[-1] += f" (paper {max(pv):g})" if pv else ""
    findings = [f"**Table 4 success pattern:** in {agree} of {total} cells our majority outcome (success rate "
                ">= 0.5) matches the paper's (number = success, slash = failure). Highest speed with success "
                "rate >= 0.5: " + "; ".join(edges) + "."]
    return "\n".join(lines), findings


def matching_md(out_dir: Path) -> tuple[str, list[str]]:
    sm = _read(out_dir, "matching_speed_summary.csv")
    if sm is None:
        return "## Matching speed\n\nNot run (no matching_speed_summary.csv).\n", []
    per = _read(out_dir, "matching_speed.csv")
    rows = []
    for _, r in sm.iterrows():
        rows.append([r.strategy, int(r.n_ok), f(r.median_mm_s) + f" ({f(r.q05_mm_s)}-{f(r.q95_mm_s)})",
                     f(r.mean_matching_speed_mm_s) + ci(r.ci95_low_mm_s, r.ci95_high_mm_s),
                     f(r.sd_matching_speed_mm_s),
                     f(r.estimate_l_over_bt_mm_s) + ci(r.estimate_l_over_bt_ci95_low_mm_s,
                                                         r.estimate_l_over_bt_ci95_high_mm_s),
                     f(r.paper_matching_speed_mm_s), f(r.paper_l_over_bt_mm_s),
                     f"{f(r.paper_table4_last_success_mm_s)}-{f(r.paper_table4_first_failure_mm_s)}",
                     f(r.get("grid_monotone_fraction", math.nan))])
    tol = float(sm.tolerance_mm_s.iloc[0])
    lines = ["## Matching speed", "",
             f"Per stream, the largest belt speed with no missed item over {int(sm.n_beats.iloc[0])} beats "
             f"(bisection, tolerance {tol:.4f} mm/s, {int(sm.n_seeds.iloc[0])} streams). 'L/BT' is the paper's "
             "estimate L_beat / BT with BT the single-beat mean at 7 mm/s. The paper's Table 4 bracket is its last "
             "successful and first failed speed.", "",
             md_table(["strategy", "n", "median (5-95 %) mm/s", "mean [95% CI] mm/s", "SD", "ours L/BT mm/s",
                       "paper matching mm/s", "paper L/BT mm/s", "paper Table 4 bracket", "grid monotone share"],
                      rows), ""]
    if "grid_mean_first_miss_mm_s" in sm.columns:
        lines += ["Non-monotonicity: 'no miss' need not be monotone in the belt speed. For the first "
                  f"{int(sm.grid_n_seeds.iloc[0])} streams every speed of a {sm.grid_step_mm_s.iloc[0]:g} mm/s "
                  "grid was run; 'grid monotone share' is the share of streams whose no-miss speeds form one "
                  "interval starting at the bracket's low end. The largest gap between the bisection and the "
                  "grid's first miss is "
                  + ", ".join(f"{r.strategy} {f(r.grid_max_abs_diff_bisection_mm_s, 3)}" for _, r in sm.iterrows())
                  + " mm/s.", ""]
    findings = []
    med = {r.strategy: r.median_mm_s for _, r in sm.iterrows()}
    parts = [f"{s} {f(med[s])} (paper {f(PAPER_MATCHING_SPEED.get(s))})" for s in med]
    findings.append("**Matching speeds (median over streams, mm/s):** " + "; ".join(parts) + ".")
    order_paper = sorted(PAPER_MATCHING_SPEED, key=lambda s: PAPER_MATCHING_SPEED[s])
    order_ours = sorted(med, key=lambda s: med[s])
    findings.append(f"**Ranking** (slowest to fastest): paper {' < '.join(order_paper)} (FS1 = FS2); ours "
                    f"{' < '.join(order_ours)}.")
    t4 = _read(out_dir, "table4_runs.csv")
    if t4 is not None and per is not None:
        m = t4.merge(per[["strategy", "seed", "matching_speed_mm_s", "status"]], on=["strategy", "seed"])
        m = m[(m.status == "ok") & (m.n_beats == int(sm.n_beats.iloc[0]))]
        if len(m):
            pred = m.v_conveyor_mm_s <= m.matching_speed_mm_s
            obs = m.missed_items == 0
            agree = int((pred == obs).sum())
            findings.append(f"**Cross-check with Table 4:** for {agree} of {len(m)} Table 4 runs (same streams) "
                            "'no miss' is what the stream's bisected matching speed predicts (speed <= matching "
                            "speed)" + ("." if agree == len(m) else "; the others are streams where 'no miss' is "
                                        "not monotone in the belt speed."))
    return "\n".join(lines), findings


def _why(out_dir: Path) -> str:
    """The structural reason for small gains, from ``table2_structure.json``."""
    path = Path(out_dir) / "table2_structure.json"
    if not path.exists():
        return ""
    s = read_json(path)
    text = [
        "**Why.** With the bow path every move climbs and descends h: S(d) = d + 2h - (4 - pi) R, so "
        f"{s['fixed_path_mm']:.0f} mm of every move's path and {s['fixed_time_s'] * 1000:.0f} ms of its duration "
        f"(S/v_max plus the acceleration-phase time T_a = {s['accel_time_s'] * 1000:.0f} ms), plus the dwells "
        f"({s['dwell_s'] * 1000:.0f} ms per item), do not depend on which item is picked."]
    if s.get("mean_move_mm") is not None:
        text.append(
            f"Measured on FS1's beats: the mean move is {s['mean_move_mm']:.0f} mm long, so "
            f"{100 * s['fixed_path_share']:.0f} % of the path and {100 * s['fixed_time_share']:.0f} % of the time per "
            f"item ({s['time_per_item_s']:.3f} s) are fixed. "
            "With the box beside the belt, the horizontal part of a pick-and-place cycle is close to "
            "separable (item-to-box plus box-to-item), so the order of picking can only shave the "
            "remainder, and gains of the paper's 5-10 % need a geometry in which the choice matters "
            "more; the optimal-bound and calibration sections below (where available) measure that ceiling.")
    return " ".join(text)


def report_md(out_dir: str | Path, scene=None) -> str:
    """REPORT.md from the files in ``out_dir``: the four tables, the analysis sections
    and figures of the studies that ran (``manifest.json`` says which)."""
    out_dir = Path(out_dir)
    mpath = out_dir / "manifest.json"
    manifest = json.loads(mpath.read_text()) if mpath.exists() else None
    if scene is None:  # the scene the studies ran with
        scene = from_mapping(manifest["scene"]) if manifest and "scene" in manifest else Scene()
    parts = [("table2", table2_md), ("table3", table3_md), ("table4", table4_md), ("matching", matching_md)]
    sections, findings = [], []
    for key, fn in parts:
        md, fi = fn(out_dir, scene) if key in ("table2", "table3") else fn(out_dir)
        sections.append(md)
        findings += fi
    head = ["# Reproduction report: Zhang et al. (2018), simultaneous path planning and trajectory optimisation "
            "for high-speed sorting", ""]
    if manifest:
        sizes = manifest.get("sizes", {})
        head += [f"Generated by `{manifest.get('command', 'deltasort reproduce')}` on "
                 f"{manifest.get('created_utc', '')} (git {str(manifest.get('git', {}).get('commit'))[:10]}"
                 f"{', dirty tree' if manifest.get('git', {}).get('dirty') else ''}); scene "
                 f"`{scene.name}`; seed {manifest.get('seed')}; devices: {', '.join(manifest.get('devices', []))}; "
                 f"total wall time {manifest.get('total_wall_s', math.nan):.1f} s. Sample sizes: "
                 + "; ".join(f"{k}: " + ", ".join(f"{a} {b}" for a, b in v.items()) for k, v in sizes.items())
                 + ".", ""]
        if manifest.get("quick"):
            head += ["**Quick run:** small samples and a reduced GA; intervals are wide and the numbers are "
                     "indicative only. Run `deltasort reproduce` for the full report.", ""]
    head += ["All beats are random layouts drawn by the project's fixed convention (docs/model.md): the paper's "
             "own layouts are unknown, so its per-beat numbers cannot be matched one to one; its 10-beat means "
             "are compared with the distribution of ours.", ""]
    summary = ["## What reproduced and what did not", ""] + [f"- {x}" for x in findings]
    why = _why(out_dir)
    summary += (["- " + why] if why else []) + [""]
    text = "\n".join(head + summary + sections)
    steps = {e["step"]: e for e in manifest.get("steps", [])} if manifest else {}
    for name, render in analysis.SECTIONS.items():
        if name not in steps:
            continue
        entry = steps[name]
        sec = render(out_dir) if entry.get("status") == "ok" else f"## {name}\n\nFailed: {entry.get('error')}\n"
        text += "\n" + sec.strip() + "\n"
    text += "\n" + _paper_text_numbers_md() + "\n"
    return text


def _paper_text_numbers_md() -> str:
    rows = [list(r) for r in PAPER_TEXT_NUMBERS]
    return "## Numbers quoted in the paper's text\n\n" + md_table(["what", "paper", "note"], rows) + "\n"


def write_report(out_dir: str | Path, scene=None) -> Path:
    """Render the figures (where their data are) and ``REPORT.md`` into ``out_dir``."""
    out_dir = Path(out_dir)
    path = out_dir / "REPORT.md"
    if is_writer():
        figures.plot_all(out_dir)
        atomic_write_text(path, report_md(out_dir, scene))
    return path
