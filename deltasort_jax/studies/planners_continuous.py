"""Look-ahead study 3, continuous part: the planners' matching speed in the paper's scene.

The paper's continuous setting (Table 4, the matching speed) has the robot fill one box per beat
from that beat's items only (the beat scope). A look-ahead planner "may look across the beat
boundary at items already known": here one robot may take any item of its window (the line's
window scope with K = 1, ``docs/line.md``), deciding pick by pick with FS, GRS, ``rollout``
(base FS, 4 candidates, 6 picks deep) or ``dp`` (W = 9, base FS), beside FS in the paper's own
beat scope. For every stream (the paper's streams, ``PRNGKey(seed + i)``) the matching speed is
the largest belt speed with no lost item (bisection, all streams at once); the summary gives the
median and mean with 95 % intervals, and each method's paired difference to FS (beat scope),
per stream, with its 95 % interval: a method beats FS when the whole interval is above 0.
Writes ``planners_continuous.csv`` and ``planners_continuous_summary.json``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.scene import Scene, load_scene
from ..planners.lookahead import DPConfig, RolloutConfig, line_decider
from ..runtime.line import line_matching_speed, make_line
from ..runtime.parallel import concurrent_map
from ..runtime.progress import progress_bar
from ..runtime.sweeps import beats_for_seeds, check_seed
from . import stats
from .sizes import SIZES, profile_for

SUMMARY = "planners_continuous_summary.json"
REFERENCE = "FS (beat scope)"
WINDOW_FS = "FS (window)"  # the same rule in the window scope: what looking across beats alone gives


def methods() -> dict[str, tuple[str, str, tuple]]:
    """Display name -> (scope, policy, deciders)."""
    return {
        REFERENCE: ("beat", "fs", ()),
        WINDOW_FS: ("window", "fs", ()),
        "GRS (window)": ("window", "greedy", ()),
        "rollout (window)": ("window", "rollout", (("rollout", line_decider(
            "rollout", RolloutConfig(base="fs", width=4, horizon=6))),)),
        "dp W=9 (window)": ("window", "dp", (("dp", line_decider("dp", DPConfig(window=9, base="fs"))),)),
    }


def run(out_dir, *, quick: bool, seed: int = 0, progress: bool = True, scene=None, sizes: dict | None = None) -> dict:
    """The study into ``out_dir`` (module docstring)."""
    t0 = time.perf_counter()
    seed = check_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    size = {**SIZES[profile_for(quick)]["planners_continuous"], **(sizes or {})}
    names = tuple(size["methods"])
    table = methods()
    lay = beats_for_seeds(np.arange(seed, seed + size["streams"]), sc, size["beats"], True, np.float32)
    lo, hi = size["bracket"]
    rows = []
    speeds = {}
    with progress_bar(len(names) * (size["iters"] + 2), "planners continuous", progress) as bar:
        def one(name):  # one program per method; two methods at a time (one compiles while one runs)
            scope, policy, deciders = table[name]
            cfg = make_line(sc, 1, scope=scope, policy=policy, deciders=deciders)
            return line_matching_speed(sc, cfg, lambda _v: lay, lay.shape[0], float(lo), float(hi), size["iters"],
                                       chunk=size["chunk"], progress=bar.update,
                                       min_chunk=size["chunk"])["matching_speed_mm_s"]

        def keep(i, v):  # the finished methods are kept if the study is interrupted
            speeds[names[i]] = v
            rows.extend({"method": names[i], "stream": seed + j, "matching_speed_mm_s": float(v[j])}
                        for j in range(v.size))
            atomic_write_csv(out / "planners_continuous.csv", pd.DataFrame(rows), float_format="%.6g")

        concurrent_map(one, names, on_result=keep)
    res = {}
    ref = speeds.get(REFERENCE)
    for name, v in speeds.items():
        ci = stats.mean_ci(v[np.isfinite(v)])
        entry = {"median": float(np.nanmedian(v)), "mean": ci["mean"], "lo": ci["lo"], "hi": ci["hi"],
                 "n": int(np.isfinite(v).sum())}
        for key, other in (("fs", ref), ("fs_window", speeds.get(WINDOW_FS))):
            if other is None or other is v:
                continue
            ok = np.isfinite(v) & np.isfinite(other)
            d = stats.mean_ci(v[ok] - other[ok])
            entry[f"diff_to_{key}"] = {"mean": d["mean"], "lo": d["lo"], "hi": d["hi"]}
            entry[f"beats_{key}"] = bool(np.isfinite(d["lo"]) and d["lo"] > 0)
        res[name] = entry
    summary = {"seed": seed, "sizes": {k: (list(v) if isinstance(v, tuple) else v) for k, v in size.items()},
               "methods": res, "resolution_mm_s": (hi - lo) / 2 ** size["iters"],
               "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_text(out / SUMMARY, json_text(summary, indent=1))
    return {"methods": {k: v["median"] for k, v in res.items()}, "wall_s": summary["wall_s"]}
