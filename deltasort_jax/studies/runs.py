"""The sweeps behind the tables: strategies simulated over seeded layouts and speeds.

Sampling conventions (so every number can be replayed with ``deltasort simulate``):

* single beat ``i`` of an experiment with ``--seed S`` is ``random_beats(PRNGKey(S +
  i), scene, 1)`` -- ``deltasort simulate --seed S+i --beats 1``; the paper's
  10-beat protocol is beats ``i = 0 .. 9`` of the same sample;
* continuous run ``i`` (Table 4, matching speed) is the 50-beat stream
  ``random_beats(PRNGKey(S + i), scene, 50, stream=True)`` --
  ``deltasort simulate --mode continuous --seed S+i --beats 50``;
* every strategy and speed sees the same layouts (common random numbers), so gains
  are paired comparisons;
* a planner strategy's beat ``i`` is planned with key ``fold_in(PRNGKey(S), i)``.

Strategies of one engine policy (GRS-NC runs as GRS at lambda 0) share one compiled
program: placement order, belt speed and lambda are batched inputs.
"""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import numpy as np

from ..model.scene import ORDERS, make_params
from ..planners import get_planner, resolve_params, single_beat_kernel
from ..runtime.frontend import PAPER_STREAM, simulate_design_streams
from ..runtime.parallel import batch_apply, chunk_plan, get_devices
from ..runtime.sweeps import Design, beats_for_seeds, run_chunked, run_kernel
from .context import Context
from .strategies import canonical_index, get_strategy


def policy_groups(strategies) -> dict[str, list[str]]:
    """Policy strategies grouped by the engine policy that simulates them (one compiled
    program per group); planner strategies are not in any group."""
    groups: dict[str, list[str]] = {}
    for s in strategies:
        strategy = get_strategy(s)
        if not strategy.is_planner:
            groups.setdefault(strategy.engine_policy, []).append(s)
    return groups


def strategy_lams(strategies, lam: float | None, scene) -> np.ndarray:
    """The lambda each strategy runs with (``lam`` or the scene's, unless fixed by its policy)."""
    base = scene.lambda_ if lam is None else lam
    return np.asarray([get_strategy(s).lam(base) for s in strategies], dtype=np.float64)


def single_beats(ctx: Context, policy: str, strategies, seed: int, n: int, speeds,
                 lam: float | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Single beats ``seed .. seed + n - 1`` at each speed, for strategies of one policy.

    Returns:
        ``{strategy: {"beat_time_s": (n_speeds, n), "misses": (n_speeds, n),
        "strokes_mm": (n_speeds, n)}}``.
    """
    # a canonical order of the strategies, so that Table 2 and the matching speed's BT
    # (same seeds and speed) have the same design and share the cached chunks
    strategies = sorted(strategies, key=canonical_index)
    orders = [get_strategy(s).order for s in strategies]
    speeds = np.asarray(speeds, dtype=np.float64)
    o_idx = np.array([ORDERS.index(o) for o in orders])
    lams = strategy_lams(strategies, lam, ctx.scene)
    k = np.arange(len(strategies))
    grid_k, grid_v, grid_s = np.meshgrid(k, speeds, seed + np.arange(n), indexing="ij")
    design = Design(grid_s.ravel(), grid_v.ravel(), o_idx[grid_k.ravel()], lams[grid_k.ravel()])
    res = simulate_design_streams(f"single-{policy}", ctx.scene, policy, "single", 1, design,
                                  spec=ctx.stream or PAPER_STREAM, vision=ctx.vision,
                                  chunk_size=ctx.chunk_single, dtype=ctx.dtype, cache_dir=ctx.cache_dir,
                                  progress=ctx.progress, devices=ctx.devices)
    shape = (len(orders), speeds.size, n)
    return {s: {f: v[:, 0].reshape(shape)[i] for f, v in res.items()} for i, s in enumerate(strategies)}


def continuous_runs(ctx: Context, policy: str, strategies, seeds, speeds, n_beats: int,
                    lam: float | None = None, name: str | None = None, progress: bool | None = None):
    """Continuous ``n_beats`` runs of the streams ``seeds`` (B,) at ``speeds``.

    ``speeds`` is (n_speeds,) -- every seed at every speed -- or (n_strategies, B) --
    one speed per strategy and seed (bisection steps).

    Returns:
        ``{strategy: {field: (n_speeds, B) or (B,)}}`` with the fields of
        :func:`deltasort_jax.runtime.sweeps.run_kernel` (continuous).
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    speeds = np.asarray(speeds, dtype=np.float64)
    o_idx = np.array([ORDERS.index(get_strategy(s).order) for s in strategies])
    lams = strategy_lams(strategies, lam, ctx.scene)
    k = np.arange(len(strategies))
    if speeds.ndim == 1:
        grid_k, grid_v, grid_s = np.meshgrid(k, speeds, seeds, indexing="ij")
        shape = (len(strategies), speeds.size, seeds.size)
    else:
        if speeds.shape != (len(strategies), seeds.size):
            raise ValueError(f"per-run speeds must have shape {(len(strategies), seeds.size)}")
        grid_k = np.broadcast_to(k[:, None], speeds.shape)
        grid_v = speeds
        grid_s = np.broadcast_to(seeds[None, :], speeds.shape)
        shape = speeds.shape
    design = Design(grid_s.ravel(), grid_v.ravel(), o_idx[grid_k.ravel()], lams[grid_k.ravel()])
    res = simulate_design_streams(name or f"continuous-{policy}-{n_beats}", ctx.scene, policy, "continuous",
                                  n_beats, design, spec=ctx.stream or PAPER_STREAM, vision=ctx.vision,
                                  chunk_size=ctx.chunk_continuous, dtype=ctx.dtype, cache_dir=ctx.cache_dir,
                                  progress=ctx.progress if progress is None else progress, devices=ctx.devices)
    return {s: {f: v.reshape(shape)[i] for f, v in res.items()} for i, s in enumerate(strategies)}


def planning_time_per_beat(ctx: Context, strategy: str, seed: int, speed: float, repeats: int = 3) -> float:
    """Wall time per beat of one compiled chunk of single beats (batch wall / beats).

    The program is the sweep's (same function, chunk shape and devices); it is run
    once untimed (compilation, if needed), then ``repeats`` times; the best is kept.
    """
    width = chunk_plan(ctx.chunk_single, ctx.chunk_single, len(get_devices(ctx.devices)))
    scene = ctx.scene
    policy, order = get_strategy(strategy).engine_policy, get_strategy(strategy).order
    (lam,) = strategy_lams([strategy], None, scene)
    params = make_params(scene, order, speed, dtype=ctx.dtype)
    layouts = beats_for_seeds(seed + np.arange(width), scene, 1, False, ctx.dtype)
    batched = (layouts, np.full(width, speed, ctx.dtype), np.broadcast_to(params.slots_mm, (width,) + params.slots_mm.shape),
               np.full(width, lam, ctx.dtype))
    fn = run_kernel(policy, "single")
    call = lambda: batch_apply(fn, batched, (params,), chunk_size=width, devices=ctx.devices)
    call()
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best / width


_WARM: set = set()  # (planner, static config, width, devices, dtype) of programs already compiled


def planner_single_beats(ctx: Context, strategy: str, seed: int, n: int, config, speed: float):
    """Beats ``seed .. seed + n - 1`` (the first n of the single-beat sample) planned by
    the strategy's planner and replayed by the engine (:func:`deltasort_jax.planners.plan_and_replay`).

    Returns ``{"beat_time_s", "misses", "fitness", "strokes_mm", "plan_wall_s_per_beat",
    "includes_compile"}``, each (n,). ``plan_wall_s_per_beat`` is the wall time of the
    beat's chunk divided by the beats planned in it (padding included);
    ``includes_compile`` marks chunks whose call compiled the program.
    """
    scene = ctx.scene
    strat = get_strategy(strategy)
    planner = get_planner(strat.runner)
    config = config if config is not None else planner.default_config
    params = make_params(scene, strat.order, speed, dtype=ctx.dtype)
    planner_params = resolve_params(planner, config, ctx.dtype)
    n_dev = len(get_devices(ctx.devices))
    width = chunk_plan(min(ctx.chunk_ga, n), min(ctx.chunk_ga, n), n_dev)
    fn = single_beat_kernel(planner, config)
    base = jax.random.PRNGKey(seed)
    fields = ("beat_time_s", "misses", "fitness", "strokes_mm")

    def compute(lo, hi):
        idx = np.arange(lo, lo + width).clip(max=hi - 1)
        items = beats_for_seeds(seed + idx, scene, 1, False, ctx.dtype)[:, 0]
        keys = np.asarray(jax.vmap(lambda i: jax.random.fold_in(base, i))(idx))
        warm_key = (planner.name, planner.static_of(config), width, n_dev, np.dtype(ctx.dtype).name)
        t0 = time.perf_counter()
        out = batch_apply(fn, (keys, items), (params, planner_params), chunk_size=width, devices=ctx.devices)
        wall = time.perf_counter() - t0
        compiled = warm_key not in _WARM
        _WARM.add(warm_key)
        out = {f: np.asarray(getattr(out, f))[: hi - lo] for f in fields}
        out["plan_wall_s_per_beat"] = np.full(hi - lo, wall / width)
        out["includes_compile"] = np.full(hi - lo, compiled)
        return out

    cfg = {"scene": scene.to_dict(), "order": strat.order, "speed": speed, "seed": seed, "width": width,
           "planner": planner.name, "config": dataclasses.asdict(config), "dtype": np.dtype(ctx.dtype).name}
    return run_chunked(f"plan-{strategy}", n, width, compute, config=cfg, cache_dir=ctx.cache_dir,
                       progress=ctx.progress, unit="beat", extra_modules=tuple(planner.modules))


def planning_time_of_chunks(results: dict[str, dict]) -> dict[str, tuple[float, str]]:
    """Planning time per beat of each planner strategy from chunks that did not compile.

    A strategy whose chunks all compiled (one chunk) borrows the median of the other
    planner strategies' clean chunks (same program); the note says so.
    """
    clean = {s: r["plan_wall_s_per_beat"][~r["includes_compile"].astype(bool)] for s, r in results.items()}
    pooled = np.concatenate([v for v in clean.values()]) if clean else np.array([])
    out = {}
    for s, v in clean.items():
        if v.size:
            out[s] = (float(np.median(v)), "")
        elif pooled.size:
            out[s] = (float(np.median(pooled)), "planning time from the other GES strategy's chunks")
        else:
            out[s] = (math.nan, "no chunk ran without compilation (raise --ges-beats)")
    return out
