"""Look-ahead study 3: the planners in the paper's scene (single beats, Table 2's setting).

The scene's random single beats (60 items, every one inside the workspace at t = 0) at
``speed`` (7 mm/s), both placement orders: FS, GRS-NC, GRS and the look-ahead planners
``dp`` (W = 9, 12), ``rollout`` (base FS, 4 candidates, to the end of the beat) and ``beam``
(4 x 3, width 4) plan the same beats; the gain is ``100 (mean(BT_FS) - mean(BT_X)) /
mean(BT_FS)`` % with the paired 95 % interval (:func:`deltasort_jax.studies.stats.ratio_gain`),
beside the planning wall time per beat (batched, compilation excluded). The GA's (GES)
gains and the static optimum are in the ``table2`` and ``bounds`` studies (same scene).
Writes ``planners_paper.csv`` and ``planners_paper_summary.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..engine.simulate import simulate_run_jit
from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_beats
from ..model.scene import ORDERS, Scene, make_params
from ..planners import configure
from ..runtime.parallel import concurrent_map
from ..runtime.sweeps import check_seed
from .context import check_count, check_speeds
from .han_oneshot import compile_batch, plan_batch
from .sizes import SIZES, profile_for
from .stats import ratio_gain

SUMMARY = "planners_paper_summary.json"
POLICIES = {"FS": "fs", "GRS-NC": "greedy_nc", "GRS": "greedy"}


METHODS = {"dp W=9": ("dp", {"window": 9}), "dp W=12": ("dp", {"window": 12}), "rollout": ("rollout", {}),
           "beam": ("beam", {})}


def methods(labels) -> dict[str, tuple[str, object]]:
    """Label -> (planner, config) of :data:`METHODS`."""
    for label in labels:
        if label not in METHODS:
            raise ValueError(f"methods must be among {tuple(METHODS)}, got {label!r}")
    return {label: (METHODS[label][0], configure(METHODS[label][0], **METHODS[label][1])) for label in labels}


def run(out_dir, *, quick: bool = False, seed: int = 0, progress: bool = False, scene: Scene | None = None,
        beats=None, speed=None, orders=None, planners=None, policies=None) -> dict:
    """Study 3 (module docstring).

    Args:
        out_dir: where the files go.
        quick: the quick profile (fewer beats, no beam).
        seed: beats from ``PRNGKey(seed)``.
        progress: unused.
        scene: the scene (default: the paper's).
        beats: single beats per order.
        speed: belt speed, mm/s.
        orders: placement orders.
        planners: labels of :data:`METHODS` to run.
        policies: labels of :data:`POLICIES` to run besides FS (the baseline).
    """
    sizes = SIZES[profile_for(quick)]["planners_paper"]
    scene = Scene() if scene is None else scene
    beats = check_count("beats", sizes["beats"] if beats is None else beats, 2, 1_000_000)
    (speed,) = check_speeds([sizes["speed"] if speed is None else speed], scene, "speed")
    orders = tuple(sizes["orders"] if orders is None else orders)
    runs = methods(sizes["planners"] if planners is None else planners)
    policies = ("FS",) + tuple(p for p in (sizes.get("policies", tuple(POLICIES)) if policies is None else policies)
                               if p != "FS")
    for label in policies:
        if label not in POLICIES:
            raise ValueError(f"policies must be among {tuple(POLICIES)}, got {label!r}")
    for o in orders:
        if o not in ORDERS:
            raise ValueError(f"orders must be among {ORDERS}, got {o!r}")
    seed = check_seed(seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    layout = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, beats, dtype=np.float32))
    rows = []
    # the planners' programs (one each, for every order) compiled two at a time before the timed runs
    params0 = make_params(scene, orders[0], speed, dtype=np.float32)
    concurrent_map(lambda item: compile_batch(*item[1], layout, params0, jax.random.PRNGKey(seed)), runs.items())
    for order in orders:
        params = make_params(scene, order, speed, dtype=np.float32)
        res = {}
        for label in policies:
            r = simulate_run_jit(layout, params, policy=POLICIES[label])
            res[label] = (np.asarray(r.beat_time_s, np.float64), np.asarray(r.misses), float("nan"))
        for label, (name, cfg) in runs.items():
            t, m, wall = plan_batch(name, cfg, layout, params, jax.random.PRNGKey(seed), compiled=True)
            res[label] = (t, m, wall / beats)
        fs = res["FS"][0]
        for label, (t, m, wall) in res.items():
            g = ratio_gain(fs, t)
            rows.append({"order": order, "method": label, "beats": beats, "belt_speed_mm_s": speed,
                         "mean_beat_time_s": float(t.mean()), "misses": int(m.sum()),
                         "gain_over_fs_pct": g["gain"], "ci95_low_pct": g["lo"], "ci95_high_pct": g["hi"],
                         "wall_s_per_beat": wall})
    df = pd.DataFrame(rows)
    atomic_write_csv(out_dir / "planners_paper.csv", df)
    summary = {"scene": scene.name, "beats": beats, "belt_speed_mm_s": speed, "seed": seed, "orders": list(orders),
               "rows": json.loads(df.to_json(orient="records"))}
    atomic_write_text(out_dir / SUMMARY, json_text(summary) + "\n")
    return {"gain_over_fs_pct": {f"{r['method']}/{r['order']}": round(r["gain_over_fs_pct"], 3) for r in rows}}
