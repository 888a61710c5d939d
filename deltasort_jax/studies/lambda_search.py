"""Tuning lambda of the cost function (eqs. 11-12): an exact grid and a gradient tuner.

The paper gives lambda no value. In a single beat every item starts upstream of
``x = 0`` and the belt moves only ~200 mm during the beat, so ``f(x) = 0`` for almost
every decision and lambda has no effect; it matters only in continuous runs near the
matching speed, when a backlog pushes items past ``x = 0``. So both tuners score
continuous runs of K beats (Table 4's setting).

* **Grid** (:func:`lambda_grid`): lambda x belt speed x placement order x stream seed,
  all traced :class:`~deltasort_jax.model.scene.Params` fields or batched inputs of ONE
  compiled program (the exact simulator, policy ``greedy``, mode ``continuous``:
  :func:`deltasort_jax.runtime.evaluate.continuous_runs`). lambda = 0 is GRS-NC. Scored
  by the matching speed (largest grid speed below the first speed with a miss) and
  the total time of the run.
* **Gradient tuner** (:func:`tune_lambda`): the same runs through the engine's soft
  step (:mod:`deltasort_jax.engine.soft`: the selection relaxed to a capped softmin of
  eq. 11, losses to a logistic of the reachability margin; the engine's policy cost
  and physics). ``log(lambda)`` is optimised with ``optax.adam`` on the expected beat
  time plus a penalty per lost item, with an annealed temperature; the result is
  then scored with the exact grid program.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_layouts
from ..model.scene import ORDERS, Scene, load_scene, make_params
from ..runtime.evaluate import continuous_runs, stack_params, surrogate_value_and_grad
from ..runtime.progress import progress_bar
from .paper import PAPER_MATCHING_SPEED
from .sizes import SIZES, profile_for
from .strategies import ORDER_TAG

TUNED_STRATEGIES = ("GRS1NC", "GRS1", "GRS2NC", "GRS2")  # whose paper matching speeds the summary quotes
SUMMARY = "lambda_summary.json"  # written by run, rendered by deltasort_jax.report.lambda_search


def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


# ---------------------------------------------------------------------------------
# the exact grid: one compiled program
# ---------------------------------------------------------------------------------
def grid_params(scene: Scene, orders, lambdas, speeds, n_seeds: int, dtype=None):
    """Flat batch over order x lambda x speed x seed.

    Returns:
        params (batched :class:`Params`), and a dict of the (B,) index columns
        ``order``, ``lambda``, ``belt_speed_mm_s``, ``seed``.
    """
    dtype = dtype or _dtype()
    base = {o: make_params(scene, o, dtype=dtype) for o in orders}
    o_i, l_i, v_i, s_i = np.meshgrid(np.arange(len(orders)), np.arange(len(lambdas)),
                                     np.arange(len(speeds)), np.arange(n_seeds), indexing="ij")
    o_i, l_i, v_i, s_i = (a.ravel() for a in (o_i, l_i, v_i, s_i))
    lam = np.asarray(lambdas, np.float64)[l_i]
    spd = np.asarray(speeds, np.float64)[v_i]
    make_params(scene, orders[0], float(spd.max()), float(lam.max()))  # validate the ranges
    stacked = {o: stack_params([base[o]]) for o in orders}
    fields = {}
    for name in base[orders[0]]._fields:
        per_order = np.stack([np.asarray(getattr(stacked[o], name))[0] for o in orders])
        fields[name] = per_order[o_i]
    fields["lam"] = lam.astype(dtype)
    fields["belt_speed_mm_s"] = spd.astype(dtype)
    params = type(base[orders[0]])(**fields)
    cols = {"order": np.asarray(orders)[o_i], "lambda": lam, "belt_speed_mm_s": spd, "seed": s_i}
    return params, cols


def stream_layouts(scene: Scene, seed: int, n_seeds: int, n_beats: int, dtype=None):
    """(S, K, N, 2): one continuous stream per ``fold_in(PRNGKey(seed), s)``."""
    return np.asarray(random_layouts(jax.random.PRNGKey(seed), scene, n_seeds, n_beats, stream=True,
                                     dtype=dtype or _dtype()))


def lambda_grid(scene: Scene, lambdas, speeds, n_beats: int, n_seeds: int, seed: int,
                orders=ORDERS, progress: bool = False):
    """Exact continuous greedy runs over the grid; one row per run (pandas)."""
    streams = stream_layouts(scene, seed, n_seeds, n_beats)
    params, cols = grid_params(scene, tuple(orders), lambdas, speeds, n_seeds)
    bar = progress_bar(len(cols["seed"]), "lambda grid", progress)
    res = continuous_runs(streams, cols["seed"], params, "greedy", progress=bar.update)
    bar.close()
    df = pd.DataFrame(cols)
    df["strategy"] = ["GRS" + ORDER_TAG[o] for o in df["order"]]
    df["misses"] = res.misses
    df["total_time_s"] = res.total_time_s
    df["mean_beat_time_s"] = res.mean_beat_time_s
    return df


def matching_speeds(runs):
    """Matching speed per (strategy, lambda, seed): the largest grid speed below the
    first grid speed with a miss (the largest speed if none misses; NaN if the slowest
    misses)."""
    rows = []
    for (strat, lam, seed), g in runs.groupby(["strategy", "lambda", "seed"], sort=True):
        g = g.sort_values("belt_speed_mm_s")
        v = g["belt_speed_mm_s"].to_numpy()
        ok = g["misses"].to_numpy() == 0
        first_fail = np.argmin(ok) if not ok.all() else len(ok)
        ms = v[first_fail - 1] if first_fail > 0 else np.nan
        rows.append({"strategy": strat, "lambda": lam, "seed": seed, "matching_speed_mm_s": ms})
    return pd.DataFrame(rows)


def grid_table(runs):
    """lambda_grid.csv: one row per (strategy, lambda, speed), with the matching speed."""
    agg = runs.groupby(["strategy", "order", "lambda", "belt_speed_mm_s"], sort=True).agg(
        success_rate=("misses", lambda m: float(np.mean(np.asarray(m) == 0))),
        mean_total_time_s=("total_time_s", "mean"),
        mean_beat_time_s=("mean_beat_time_s", "mean"),
        mean_misses=("misses", "mean"),
        runs=("misses", "size"),
    ).reset_index()
    ms = matching_speeds(runs).groupby(["strategy", "lambda"])["matching_speed_mm_s"]
    stats = ms.agg(["mean", "min", "max"]).reset_index().rename(columns={
        "mean": "matching_speed_mean_mm_s", "min": "matching_speed_min_mm_s", "max": "matching_speed_max_mm_s"})
    return agg.merge(stats, on=["strategy", "lambda"])


def best_lambda(table, strategy: str):
    """Grid optimum: largest mean matching speed; ties -> smallest mean total time at the
    fastest speed every tied lambda survives on every seed; then the smaller lambda."""
    t = table[table["strategy"] == strategy]
    per = t.groupby("lambda")["matching_speed_mean_mm_s"].first()
    top = per[per >= per.max() - 1e-9].index.to_numpy()
    if len(top) == 1:
        return float(top[0])
    sub = t[t["lambda"].isin(top)]
    ok = sub.groupby("belt_speed_mm_s")["success_rate"].min()
    ok = ok[ok >= 1.0]
    if ok.empty:
        return float(np.min(top))
    v_ref = ok.index.max()
    at = sub[sub["belt_speed_mm_s"] == v_ref].sort_values(["mean_total_time_s", "lambda"])
    return float(at["lambda"].iloc[0])


# ---------------------------------------------------------------------------------
# the gradient tuner (the engine's soft step)
# ---------------------------------------------------------------------------------
def tune_lambda(scene: Scene, streams, speeds_per_order, lam0: float, steps: int, seed_count: int,
                lr: float = 0.15, temp_start_mm: float = 20.0, temp_end_mm: float = 0.5,
                reach_start_mm: float = 5.0, reach_end_mm: float = 0.5, miss_penalty_s: float = 2.0,
                progress: bool = False):
    """Adam on log(lambda) per order with the surrogate, temperature annealed
    geometrically from ``temp_start_mm`` to ``temp_end_mm`` (and the margin scale alike).

    Args:
        streams: (S, K, N, 2) stream layouts (S >= seed_count).
        speeds_per_order: dict order -> belt speeds (mm/s) at which the runs are scored.
        lam0: initial lambda (> 0) for both orders.
    Returns:
        (final lambda per order dict, trajectory rows list of dicts).
    """
    if lam0 <= 0:
        raise ValueError(f"lam0 must be > 0 (the tuner works on log lambda), got {lam0}")
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    dtype = _dtype()
    orders = list(ORDERS)
    plist, oidx, sidx = [], [], []
    for o_i, o in enumerate(orders):
        for v in speeds_per_order[o]:
            for s in range(seed_count):
                plist.append(make_params(scene, o, float(v), lam0, dtype=dtype))
                oidx.append(o_i)
                sidx.append(s)
    params = stack_params(plist)
    st = jnp.asarray(np.asarray(streams)[np.asarray(sidx)], dtype)
    oidx = np.asarray(oidx)
    theta = jnp.full(len(orders), math.log(lam0), dtype)
    opt = optax.adam(lr)
    state = opt.init(theta)
    traj = []
    bar = progress_bar(steps, "tune lambda", progress)
    for k in range(steps):
        frac = k / max(steps - 1, 1)
        temp = temp_start_mm * (temp_end_mm / temp_start_mm) ** frac
        reach = reach_start_mm * (reach_end_mm / reach_start_mm) ** frac
        val, g = surrogate_value_and_grad(theta, oidx, st, params, jnp.asarray(temp, dtype),
                                          jnp.asarray(reach, dtype), jnp.asarray(miss_penalty_s, dtype),
                                          n_orders=len(orders))
        g = np.where(np.isfinite(g), g, 0.0)
        for o_i, o in enumerate(orders):
            traj.append({"step": k, "strategy": "GRS" + ORDER_TAG[o], "order": o,
                         "log_lambda": float(theta[o_i]), "lambda": float(np.exp(theta[o_i])),
                         "temperature_mm": temp, "reach_scale_mm": reach,
                         "objective_s": float(val[o_i]), "grad_log_lambda": float(g[o_i])})
        updates, state = opt.update(jnp.asarray(g, dtype), state, theta)
        theta = optax.apply_updates(theta, updates)
        bar.update(1)
    bar.close()
    return {o: float(np.exp(theta[i])) for i, o in enumerate(orders)}, traj


# ---------------------------------------------------------------------------------
# the experiment
# ---------------------------------------------------------------------------------


def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, beats: int | None = None,
        seeds: int | None = None, speeds=None, lambdas=None, steps: int | None = None) -> dict:
    """Lambda experiment: ``lambda_grid.csv``, ``lambda_runs.csv``, ``lambda_tuning.csv``,
    ``lambda_summary.json`` in ``out_dir``.

    Args:
        quick: the sizes of :data:`deltasort_jax.studies.sizes.SIZES` ``["quick"]``: 12-beat
            runs, 2 streams, 4 lambdas, 6 speeds 7.0-8.5 mm/s, 4 tuner steps (else
            ``["full"]``: 50 beats, 3 streams, 9 lambdas, 33 speeds 6.8-8.4 mm/s, 30 steps). The
            tuner scores GRS-NC's matching speed and the next grid speed (where items are
            missed and lambda matters) on the first two streams.
        seed: stream seeds ``fold_in(PRNGKey(seed), s)``.
        scene: scene file or preset name (default ``paper``).
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    size = SIZES[profile_for(quick)]["lambda_search"]
    n_beats = beats if beats is not None else size["beats"]
    n_seeds = seeds if seeds is not None else size["seeds"]
    lams = tuple(float(x) for x in (lambdas if lambdas is not None else size["lambdas"]))
    spd = np.round(np.asarray(speeds if speeds is not None else np.arange(*size["speeds"]), float), 4)
    n_steps = steps if steps is not None else size["steps"]
    for name, val, lo in (("beats", n_beats, 2), ("seeds", n_seeds, 1), ("steps", n_steps, 1)):
        if val < lo:
            raise ValueError(f"{name} must be >= {lo}, got {val}")
    if len(np.unique(spd)) < 2:
        raise ValueError(
            f"speeds must list at least 2 distinct belt speeds (a matching speed is the largest speed of "
            f"the grid without a miss: one speed cannot place it), got {spd.tolist()}"
        )
    if 0.0 not in lams:
        lams = (0.0, *lams)
    out.mkdir(parents=True, exist_ok=True)
    runs = lambda_grid(sc, lams, spd, n_beats, n_seeds, seed, progress=progress)
    atomic_write_csv(out / "lambda_runs.csv", runs, float_format="%.6f")
    table = grid_table(runs)
    atomic_write_csv(out / "lambda_grid.csv", table, float_format="%.6f")
    t_grid = time.perf_counter() - t_start

    # gradient tuner at the speeds where lambda can matter: around GRS-NC's matching speed
    streams = stream_layouts(sc, seed, n_seeds, n_beats)
    tune_speeds, grid_best = {}, {}
    for o in ORDERS:
        strat = "GRS" + ORDER_TAG[o]
        ms0 = table[(table["strategy"] == strat) & (table["lambda"] == 0.0)]["matching_speed_mean_mm_s"].iloc[0]
        ms0 = float(spd[0]) if not np.isfinite(ms0) else float(ms0)
        i0 = int(np.argmin(np.abs(spd - ms0)))
        tune_speeds[o] = [float(spd[i]) for i in sorted({i0, min(i0 + 1, len(spd) - 1)})]
        grid_best[o] = best_lambda(table, strat)
    lam0 = sc.lambda_ if sc.lambda_ > 0 else 100.0
    lam_opt, traj = tune_lambda(sc, streams, tune_speeds, lam0, n_steps, min(n_seeds, 2), progress=progress)
    atomic_write_csv(out / "lambda_tuning.csv", pd.DataFrame(traj), float_format="%.6g")
    t_tune = time.perf_counter() - t_start - t_grid

    # exact score of the tuned lambda (same compiled program as the grid)
    exact = {}
    for o in ORDERS:
        strat = "GRS" + ORDER_TAG[o]
        r = lambda_grid(sc, (lam_opt[o],), spd, n_beats, n_seeds, seed, orders=(o,))
        tab = grid_table(r)
        g = table[table["strategy"] == strat]
        best = g[g["lambda"] == grid_best[o]]
        nc = g[g["lambda"] == 0.0]
        v_ref = float(min(best["matching_speed_min_mm_s"].iloc[0], tab["matching_speed_min_mm_s"].iloc[0]))
        # where every lambda has failed on some stream: how many items does each lose?
        v_top = float(g["matching_speed_max_mm_s"].max())
        above = spd[spd > v_top + 1e-9]
        v_above = float(above[0]) if len(above) else math.nan

        def at_ref(t, v=v_ref, col="mean_total_time_s"):
            row = t[np.isclose(t["belt_speed_mm_s"], v)]
            return float(row[col].iloc[0]) if len(row) else math.nan

        over = g[np.isclose(g["belt_speed_mm_s"], v_above)]
        fewest = float(over.sort_values(["mean_misses", "lambda"])["lambda"].iloc[0]) if len(over) else math.nan
        exact[strat] = {
            "order": o, "lambda_grid_best": grid_best[o], "lambda_optax": lam_opt[o],
            "matching_speed_grid_best_mm_s": float(best["matching_speed_mean_mm_s"].iloc[0]),
            "matching_speed_optax_mm_s": float(tab["matching_speed_mean_mm_s"].iloc[0]),
            "matching_speed_lambda0_mm_s": float(nc["matching_speed_mean_mm_s"].iloc[0]),
            "reference_speed_mm_s": v_ref,
            "total_time_at_reference_grid_best_s": at_ref(best),
            "total_time_at_reference_optax_s": at_ref(tab),
            "total_time_at_reference_lambda0_s": at_ref(nc),
            "speed_above_reference_mm_s": v_above,
            "misses_above_reference_grid_best": at_ref(best, v_above, "mean_misses"),
            "misses_above_reference_optax": at_ref(tab, v_above, "mean_misses"),
            "misses_above_reference_lambda0": at_ref(nc, v_above, "mean_misses"),
            "lambda_fewest_misses_above_reference": fewest,
            "misses_above_reference_fewest": at_ref(g[g["lambda"] == fewest], v_above, "mean_misses"),
            "tuning_speeds_mm_s": tune_speeds[o],
        }
    spread = {}
    for strat, g in table.groupby("strategy"):
        per = g.groupby("lambda")["matching_speed_mean_mm_s"].first()
        spread[strat] = {"min_mm_s": float(per.min()), "max_mm_s": float(per.max())}
    summary = {
        "scene": sc.name, "seed": seed, "quick": quick, "beats_per_run": n_beats, "streams": n_seeds,
        "lambdas": list(lams), "speeds_mm_s": [float(v) for v in spd], "tuner_steps": n_steps,
        "results": exact, "matching_speed_range_over_lambda": spread,
        "paper_matching_speed_mm_s": {s: PAPER_MATCHING_SPEED[s] for s in TUNED_STRATEGIES},
        "wall_s": {"grid": round(t_grid, 2), "tuner": round(t_tune, 2),
                   "total": round(time.perf_counter() - t_start, 2)},
    }
    atomic_write_text(out / SUMMARY, json_text(summary))
    return summary
