"""The line study (issue 13): how many robots, sharing by which rule, run a belt.

Three parts, on the paper's streams (``PRNGKey(seed + i)``, the paper's beat convention at
the scene's density), every robot GRS (``greedy``, the scene's lambda), robots one workspace
length apart:

1. **Matching speed** of a line of K = 1..4 robots under every rule
   (``line_matching_speed.csv``): the largest belt speed with no lost item over the stream,
   per stream (a bisection, all streams at once); median and 5-95 % per (K, rule), the ratio
   to the single robot's, and the "robots needed against belt speed" table.
2. **Overload** (``line_overload.csv``): every rule at 1.1x the best rule's median matching
   speed for that K: the loss rate by cause and each robot's utilisation.
3. **Which rule wins where** (``line_winners.csv``): the median matching speed of every rule
   for K = 2..4 at three densities, the winner marked.

Rules (:data:`RULES`): ``beat`` is the paper's beat convention stretched over K boxes (beat
k to the k-th box opened; ``docs/line.md``); the others are the window scope's sharing
rules (``quota`` with equal shares, ``lanes`` with equal-width bands, ``every_nth`` with and
without fallback). With K = 1 every window rule is ``free``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.scene import Scene, load_scene
from ..runtime.line import line_matching_speed, make_line, run_line_batch
from ..runtime.parallel import concurrent_map
from ..runtime.progress import progress_bar
from ..runtime.sweeps import beats_for_seeds, check_seed
from .sizes import SIZES, profile_for

SUMMARY = "line_summary.json"
RULES = ("beat", "free", "every_nth", "every_nth_fallback", "quota", "lanes", "let_pass", "even_flow")
OVERLOAD = 1.1
# the window buffer every run of the study uses at least: 257 items is the ladder's 384, what
# the paper density's streams need (up to 300 items in a window of 800 mm), so that the other
# densities share their compiled programs
MIN_WINDOW_ITEMS = 257


def quota_shares(k: int) -> list[float]:
    """The study's ``quota`` shares: ``q_r = (K - r) / (K (K + 1) / 2)`` (robot 0 the most)."""
    total = k * (k + 1) / 2
    return [(k - r) / total for r in range(k)]


def rule_config(sc: Scene, rule: str, k: int):
    """The :class:`LineConfig` of a rule name of :data:`RULES` for K robots."""
    if rule == "beat":
        return make_line(sc, k, scope="beat")
    if k == 1 or rule == "free":
        return make_line(sc, k, scope="window")
    if rule == "every_nth_fallback":
        return make_line(sc, k, scope="window", sharing="every_nth", fallback=True)
    if rule == "quota":  # upstream-heavy shares (equal ones would be every_nth with fallback)
        return make_line(sc, k, scope="window", sharing="quota", quota=quota_shares(k))
    if rule == "lanes":
        lo, hi = sc.belt_y_min_mm, sc.belt_y_max_mm
        return make_line(sc, k, scope="window", sharing="lanes",
                         lanes_y_mm=[lo + (hi - lo) * (r + 1) / k for r in range(k - 1)])
    return make_line(sc, k, scope="window", sharing=rule)


def matching_speeds(sc: Scene, *, seed: int, streams: int, beats: int, robots, rules, iters: int, v1_bracket,
                    chunk: int, bar, out_csv: Path | None = None) -> pd.DataFrame:
    """Part 1 (and part 3's data at another density): one row per (K, rule, stream).

    The single robot's configurations run first (the others' brackets scale with its
    median), then every other configuration; each is independent of the others, so they
    run two at a time (:func:`deltasort_jax.runtime.parallel.concurrent_map`: one
    compiles while the other runs), with the values of a loop over them."""
    layouts = beats_for_seeds(np.arange(seed, seed + streams), sc, beats, True, np.float32)
    if 1 not in robots:
        raise ValueError("the line study needs the single robot (robots must start with 1)")
    if "free" not in rules:
        raise ValueError("the line study needs the single robot under the rule 'free' (its median sets the brackets)")
    rows: list[dict] = []

    def one(job):
        k, rule, lo, hi = job
        # one program per configuration: fixed chunk width, and the buffer of the densest streams
        v = line_matching_speed(sc, rule_config(sc, rule, k), lambda _v: layouts, streams, lo, hi, iters,
                                chunk=chunk, progress=bar.update, min_chunk=chunk,
                                min_items=MIN_WINDOW_ITEMS)["matching_speed_mm_s"]
        # a stream that loses an item already at lo counts as lo (an upper bound), flagged
        return v, [{"robots": k, "rule": rule, "stream": seed + i,
                    "matching_speed_mm_s": float(v[i]) if np.isfinite(v[i]) else lo,
                    "status": "below_bracket" if not np.isfinite(v[i]) else ("above_bracket" if v[i] >= hi else "ok")}
                   for i in range(streams)]

    def keep(_i, result):
        rows.extend(result[1])
        if out_csv is not None:  # finished configurations are kept if the study is interrupted
            atomic_write_csv(out_csv, pd.DataFrame(rows), float_format="%.6g")

    single = [(1, rule, *v1_bracket) for rule in rules if rule in ("beat", "free")]
    done = dict(zip((job[1] for job in single), concurrent_map(one, single, on_result=keep), strict=True))
    v1 = float(np.nanmedian(done["free"][0]))
    concurrent_map(one, [(k, rule, 0.4 * k * v1, 1.3 * k * v1) for k in robots if k != 1 for rule in rules],
                   on_result=keep)
    return pd.DataFrame(rows)


def overload(sc: Scene, ms: pd.DataFrame, *, seed: int, streams: int, beats: int, chunk: int, bar) -> pd.DataFrame:
    """Part 2: every rule at 1.1x the best rule's median matching speed, per K."""
    layouts = beats_for_seeds(np.arange(seed, seed + streams), sc, beats, True, np.float32)
    med = ms.groupby(["robots", "rule"])["matching_speed_mm_s"].median()
    jobs = [(int(k), rule, OVERLOAD * float(med.loc[k].max())) for k in sorted(ms.robots.unique())
            for rule in med.loc[k].index]

    def one(job):
        k, rule, speed = job
        res = run_line_batch(sc, rule_config(sc, rule, k), layouts, speed, chunk=chunk, min_chunk=chunk,
                             min_items=MIN_WINDOW_ITEMS)
        bar.update(1)
        items = float(res["items"].sum())
        util = np.nanmean(res["utilisation"], axis=0)
        picked = res["picked_per_robot"].sum(axis=0)
        row = {"robots": k, "rule": rule, "speed_mm_s": speed, "items": int(items),
               "loss_rate": float(res["missed"].sum() / items), "lost_passed": int(res["missed"].sum())}
        for r in range(k):
            row[f"utilisation_r{r}"] = float(util[r])
            row[f"share_r{r}"] = float(picked[r] / max(picked.sum(), 1))
        return row

    return pd.DataFrame(concurrent_map(one, jobs))


def robots_needed(ms: pd.DataFrame, speeds) -> pd.DataFrame:
    """For each belt speed, the fewest robots whose 5th-percentile matching speed (over
    streams) reaches it, with the best rule for that K, and that rule."""
    p5 = ms.groupby(["robots", "rule"])["matching_speed_mm_s"].quantile(0.05)
    rows = []
    for v in speeds:
        best = None
        for k in sorted(ms.robots.unique()):
            ok = p5.loc[k][p5.loc[k] >= v]
            if len(ok):
                best = (int(k), str(ok.idxmax()))
                break
        rows.append({"belt_speed_mm_s": float(v), "robots_needed": best[0] if best else None,
                     "rule": best[1] if best else None})
    return pd.DataFrame(rows)


def _stats(ms: pd.DataFrame) -> dict:
    out = {}
    v1 = ms[(ms.robots == 1) & (ms.rule == "free")]["matching_speed_mm_s"].median()
    v1_beat = ms[(ms.robots == 1) & (ms.rule == "beat")]["matching_speed_mm_s"].median()
    for (k, rule), g in ms.groupby(["robots", "rule"]):
        v = g["matching_speed_mm_s"].to_numpy(np.float64)
        base = v1_beat if rule == "beat" else v1
        med = float(np.nanmedian(v))
        out[f"{k}:{rule}"] = {"robots": int(k), "rule": rule, "median": med, "p5": float(np.nanpercentile(v, 5)),
                              "out_of_bracket": int((g["status"] != "ok").sum()),
                              "p95": float(np.nanpercentile(v, 95)), "n": int(np.isfinite(v).sum()),
                              "ratio_to_one": med / float(base), "of_k_times_one": med / (float(base) * k),
                              "ratio_to_best_one": med / float(max(v1, v1_beat))}
    return out


def run(out_dir, *, quick: bool, seed: int = 0, progress: bool = True, scene=None, sizes: dict | None = None) -> dict:
    """The line study into ``out_dir``: ``line_matching_speed.csv``, ``line_overload.csv``,
    ``line_winners.csv``, ``line_robots_needed.csv`` and ``line_summary.json``.

    Args:
        quick: the ``quick`` sizes of :data:`deltasort_jax.studies.sizes.SIZES` (else ``full``).
        seed: first stream seed.
        scene: a :class:`Scene`, a scene file or a preset name (default ``paper``).
        sizes: overrides of the sample sizes (keys of ``SIZES[...]["line"]``).
    """
    t0 = time.perf_counter()
    seed = check_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    size = {**SIZES[profile_for(quick)]["line"], **(sizes or {})}
    robots, rules = tuple(size["robots"]), tuple(size["rules"])
    n_cfg = sum(1 for k in robots for r in rules if k > 1 or r in ("beat", "free"))
    d_robots = tuple(k for k in robots if k <= size.get("density_max_robots", max(robots)))
    n_win = sum(1 for k in d_robots for r in rules if k > 1 or r in ("beat", "free")) * len(size["densities"])
    steps = (n_cfg + n_win) * (size["iters"] + 2) + n_cfg
    with progress_bar(steps, "line", progress) as bar:
        ms = matching_speeds(sc, seed=seed, streams=size["streams"], beats=size["beats"], robots=robots, rules=rules,
                             iters=size["iters"], v1_bracket=tuple(size["v1_bracket"]), chunk=size["chunk"], bar=bar,
                             out_csv=out / "line_matching_speed.csv")
        atomic_write_csv(out / "line_matching_speed.csv", ms, float_format="%.6g")
        ov = overload(sc, ms, seed=seed, streams=size["streams"], beats=size["beats"], chunk=size["chunk"], bar=bar)
        atomic_write_csv(out / "line_overload.csv", ov, float_format="%.6g")
        win_rows = []
        for d in (sc.item_density_per_m, *size["densities"]):
            if d == sc.item_density_per_m:
                dm = ms  # part 1's streams
            else:
                sd = dataclasses.replace(sc, item_density_per_m=float(d)).validate()
                f = sc.item_density_per_m / float(d)  # the matching speed scales about as 1 / density
                lo, hi = size["v1_bracket"]
                dm = matching_speeds(sd, seed=seed, streams=size["density_streams"], beats=size["density_beats"],
                                     robots=d_robots, rules=rules, iters=size["iters"], v1_bracket=(lo * f, hi * f),
                                     chunk=size["chunk"], bar=bar)
            med = dm.groupby(["robots", "rule"])["matching_speed_mm_s"].median().reset_index()
            for k, g in med[med.robots > 1].groupby("robots"):
                best = g.loc[g["matching_speed_mm_s"].idxmax(), "rule"]
                for _, row in g.iterrows():
                    win_rows.append({"density_per_m": float(d), "robots": int(k), "rule": row["rule"],
                                     "median_matching_speed_mm_s": float(row["matching_speed_mm_s"]),
                                     "winner": row["rule"] == best})
        winners = pd.DataFrame(win_rows)
        atomic_write_csv(out / "line_winners.csv", winners, float_format="%.6g")
    st = _stats(ms)
    v1 = st["1:free"]["median"]
    need = robots_needed(ms, np.round(np.arange(1, 5) * v1 * 0.9, 2).tolist() + [round(v1 * 4.5, 2)])
    atomic_write_csv(out / "line_robots_needed.csv", need, float_format="%.6g")
    best = {}
    for k in robots:
        cands = {key: d for key, d in st.items() if d["robots"] == k}
        top = max(cands.values(), key=lambda d: d["median"])
        best[str(k)] = {"rule": top["rule"], "median": top["median"], "ratio_to_one": top["ratio_to_best_one"]}
    summary = {
        "seed": seed, "sizes": {k: (list(v) if isinstance(v, tuple) else v) for k, v in size.items()},
        "single_robot_mm_s": {"window": v1, "beat": st["1:beat"]["median"]},
        "spacing_mm": sc.x_max_mm - sc.x_min_mm, "policy": rule_config(sc, "free", 1).policies[0],
        "overload_factor": OVERLOAD, "quota_shares": {str(k): quota_shares(k) for k in robots if k > 1},
        # the bisection's final bracket width per K (K = 1: the study's v1 bracket; K > 1: 0.4 .. 1.3 K v1)
        "resolution_mm_s": {str(k): ((size["v1_bracket"][1] - size["v1_bracket"][0]) if k == 1 else 0.9 * k * v1)
                            / 2 ** size["iters"] for k in robots},
        "matching_speed": st, "best_rule": best,  # ratio_to_one: against the better single robot
        "goals": {"k2_at_least_1.8x": best.get("2", {}).get("ratio_to_one", 0) >= 1.8 if "2" in best else None,
                  "k3_at_least_2.7x": best.get("3", {}).get("ratio_to_one", 0) >= 2.7 if "3" in best else None},
        "overload": ov.to_dict(orient="records"), "winners": winners.to_dict(orient="records"),
        "robots_needed": need.to_dict(orient="records"),
        "wall_s": round(time.perf_counter() - t0, 2),
    }
    atomic_write_text(out / SUMMARY, json_text(summary, indent=1))
    return {"best_rule": best, "wall_s": summary["wall_s"]}
