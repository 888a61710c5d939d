"""Benchmarks: beats per second of the engine's policies and of the GA planner, beside
their NumPy baselines on the same beats (the JSON of ``deltasort bench``,
``docs/formats.md#bench-json``).

* :func:`bench_policy` -- one policy on a batch of random single beats, sharded over
  one and over all devices, against :mod:`deltasort_jax.baselines.numpy_batch`
  (float32 both), plus the latency of one beat and of one step.
* :func:`bench_ga` -- the GA planner (:mod:`deltasort_jax.planners.ga`) against the
  NumPy GA of :mod:`deltasort_jax.baselines.ga_reference`.
* :func:`run_bench` -- validates the arguments and dispatches (the CLI's entry).
* :func:`static_gap` -- the GA's gap to the exact optimum on a static belt.
"""

from __future__ import annotations

import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..baselines import ga_reference
from ..baselines.numpy_batch import simulate_single_beats_numpy
from ..engine.policies import check_policy
from ..engine.simulate import beat_step, beat_tables, initial_carry, simulate_beat, simulate_run_jit
from ..model.layouts import random_beats
from ..model.scene import make_params
from ..planners import get_planner, plan_run, resolve_params
from ..planners.assignment import static_optimum
from ..planners.ga import GAConfig, check_config
from ..runtime.parallel import batch_apply, get_devices
from ..runtime.sweeps import check_seed
from .context import check_count
from .paper import CYCLE_BUDGET_S, PAPER_ST_TEXT

BENCH_POLICIES = ("fs", "greedy_nc", "greedy")  # the policies with a NumPy batch twin
BENCH_PLANNERS = ("ga",)  # the planners with a NumPy twin


def run_bench(scene, policy: str, batch: int, *, order: str = "bottom_to_top", speed: float | None = None,
              seed: int = 0, repeats: int = 3, numpy_batch: int | None = None, numpy_beats: int = 2,
              ga_config: GAConfig | None = None) -> dict:
    """Validate the arguments (before anything compiles), then :func:`bench_ga` for
    ``policy="ga"``, else :func:`bench_policy`.

    Args:
        scene: the scene.
        policy: one of :data:`BENCH_POLICIES` or :data:`BENCH_PLANNERS`.
        batch: random single beats benchmarked (>= 1).
        order: placement order.
        speed: belt speed, mm/s (default: the scene's).
        seed: seed of the random beats (and of the GA).
        repeats: timed repeats of a policy, in [1, 1000] (the best is reported).
        numpy_batch: beats of the NumPy policy baseline, >= 1, at most the batch (default: the
            whole batch).
        numpy_beats: beats of the NumPy GA baseline, in [0, batch].
        ga_config: the GA's :class:`GAConfig` (default: the paper's sizes).
    Returns:
        the bench dict (``docs/formats.md#bench-json``).
    """
    check_policy(policy, BENCH_POLICIES + BENCH_PLANNERS)
    check_count("batch", batch, 1, 10_000_000)
    check_seed(seed)
    check_count("repeats", repeats, 1, 1000)
    if numpy_batch is not None:
        check_count("numpy-batch", numpy_batch, 1, 10_000_000)
    speed = scene.belt_speed_mm_s if speed is None else speed
    make_params(scene, order, speed)
    if policy == "ga":
        return bench_ga(scene, batch, ga_config, seed=seed, order=order, speed=speed, numpy_beats=numpy_beats)
    return bench_policy(scene, policy, batch, order, speed, seed, repeats=repeats, numpy_batch=numpy_batch)


# ---------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------
@functools.cache
def single_beat_fn(policy: str):
    """Per-beat function (items (N,2), params) -> beat time, for batch_apply."""

    def fn(items_xy, params):
        return simulate_beat(items_xy, params, policy).beat_time_s

    return fn


def _time_it(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def bench_policy(scene, policy, batch, order="bottom_to_top", speed=7.0, seed=0, repeats=3,
                 chunk_size=8192, numpy_batch=None):
    """Benchmark one policy on ``batch`` random single beats (float32).

    Returns:
        dict: ``policy``, ``order``, ``belt_speed_mm_s``, ``batch``, ``devices``,
        ``platform``, ``dtype``; ``compile_s``, ``beats_per_s``, ``seconds_per_beat``
        (all devices) and the same with suffix ``_1device``; ``mean_beat_time_s``;
        ``numpy_batch``, ``numpy_beats_per_s``, ``numpy_mean_beat_time_s``, ``ratio``
        (= beats_per_s / numpy_beats_per_s), ``ratio_1device``; ``single_beat_latency_s``,
        ``single_step_latency_s`` (batch 1, after compilation), and the paper's
        ``paper_step_latency_s`` and ``cycle_budget_s`` beside them.
    """
    params = make_params(scene, order, speed, dtype=np.float32)
    layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, batch, dtype=jnp.float32))
    fn = single_beat_fn(policy)
    n_all = len(get_devices())
    out = {"policy": policy, "order": order, "belt_speed_mm_s": speed, "batch": batch,
           "devices": n_all, "platform": jax.devices()[0].platform, "dtype": "float32"}
    for label, ndev in (("1device", 1), ("all", n_all)):
        t0 = time.perf_counter()
        res = batch_apply(fn, (layouts,), (params,), chunk_size=chunk_size, devices=ndev)
        compile_s = time.perf_counter() - t0
        wall = _time_it(lambda nd=ndev: batch_apply(fn, (layouts,), (params,), chunk_size=chunk_size,
                                                    devices=nd), repeats)
        suffix = "" if label == "all" else "_1device"
        out[f"compile_s{suffix}"] = round(compile_s - wall, 4)
        out[f"beats_per_s{suffix}"] = batch / wall
        out[f"seconds_per_beat{suffix}"] = wall / batch
    out["mean_beat_time_s"] = float(np.mean(res))
    # NumPy batch-vectorized implementation of the same policy, same layouts and dtype
    nb = batch if numpy_batch is None else min(batch, numpy_batch)
    np_params = make_params(scene, order, speed, dtype=np.float32)
    t_np = _time_it(lambda: simulate_single_beats_numpy(layouts[:nb], np_params, policy), 1)
    ref = simulate_single_beats_numpy(layouts[:nb], np_params, policy)
    out["numpy_batch"] = nb
    out["numpy_beats_per_s"] = nb / t_np
    out["numpy_mean_beat_time_s"] = float(np.mean(ref["beat_time_s"]))
    out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
    out["ratio_1device"] = out["beats_per_s_1device"] / out["numpy_beats_per_s"]
    # latency of planning one step / one beat (batch 1), after compilation
    one = jax.jit(lambda xy, p: simulate_beat(xy, p, policy).beat_time_s)
    one(layouts[0], params).block_until_ready()
    beat_lat = _time_it(lambda: one(layouts[0], params).block_until_ready(), 20)
    n = scene.items_per_beat
    robot = jnp.asarray(params.start_xy_mm)
    carry = initial_carry(n, n, 0.0, robot)
    x0, y0 = jnp.asarray(layouts[0, :, 0]), jnp.asarray(layouts[0, :, 1])
    tables = beat_tables(x0, y0, params, robot, tabulate=False)  # one plan, as simulate_beat does
    step = jax.jit(lambda c, s, p: beat_step(c, (s, None), x0=x0, y0=y0, priority=jnp.arange(n),
                                             params=p, policy=policy, tables=tables)[1].t_place)
    step(carry, params.slots_mm[0], params).block_until_ready()
    step_lat = _time_it(lambda: step(carry, params.slots_mm[0], params).block_until_ready(), 50)
    out["single_beat_latency_s"] = beat_lat
    out["single_step_latency_s"] = step_lat
    out["paper_step_latency_s"] = PAPER_ST_TEXT["GRS1_per_step"]
    out["cycle_budget_s"] = CYCLE_BUDGET_S
    return out


# ---------------------------------------------------------------------------------
# the GA planner
# ---------------------------------------------------------------------------------
@functools.cache
def _one_beat_fn(planner, static):
    """The planner's jitted ``plan_beat`` of one single beat (for latency measurements)."""
    return jax.jit(lambda key, items_xy, params, pp: planner.plan_beat(key, items_xy, params, static, pp,
                                                                       t0=0.0, robot_xy=None, wait=False))


def bench_ga(scene, batch: int, config: GAConfig | None = None, seed: int = 0, order: str = "bottom_to_top",
             speed: float = 7.0, numpy_beats: int = 2, numpy_vectorized: bool = True,
             dtype=np.float32) -> dict:
    """Beats planned per second by the JAX GA, beside the NumPy GA on the same beats.

    Everything runs in this call on the same random single beats (``seed``): the JAX
    GA on ``batch`` beats (after compilation; float32), the latency of planning one
    beat (compiled separately), and :mod:`deltasort_jax.baselines.ga_reference` with the same
    population, generations and operators on the first ``numpy_beats`` of them
    (float64; the straightforward one-simulation-per-child form, and with
    ``numpy_vectorized`` also the population-vectorised NumPy form). ``dtype`` is the
    JAX side's float type (float32 by default).

    Returns:
        dict: ``policy`` "ga", ``batch``, ``devices``, ``pop_size``, ``generations``,
        ``compile_s``, ``beats_per_s``, ``seconds_per_beat`` (batch wall time / batch),
        ``single_beat_latency_s``, ``numpy_beats_per_s``, ``numpy_seconds_per_beat``,
        ``ratio`` (= beats_per_s / numpy_beats_per_s), ``mean_beat_time_s`` (JAX GA),
        ``numpy_mean_beat_time_s`` and ``jax_mean_beat_time_s_common`` (both on the
        common beats), ``fs_mean_beat_time_s``, ``greedy_mean_beat_time_s``,
        ``gain_pct`` (P of Table 2: (BT_FS - BT_GA) / BT_FS * 100) with ``gain_ci95_pct``
        (mean per-beat gain +- 1.96 SE), ``sd_beat_time_s``, misses, and, with
        ``numpy_vectorized``, ``numpy_vectorized_seconds_per_beat`` and
        ``ratio_vs_numpy_vectorized``.
    """
    config = check_config(config)
    check_count("batch", batch, 1, 10_000_000)
    check_count("numpy_beats", numpy_beats, 0, batch)
    planner = get_planner("ga")
    params = make_params(scene, order, speed, dtype=dtype)
    layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, batch, dtype=dtype))
    key = jax.random.PRNGKey(seed)
    out: dict[str, Any] = {
        "policy": "ga", "order": order, "belt_speed_mm_s": speed, "batch": batch,
        "devices": len(jax.devices()), "platform": jax.devices()[0].platform, "dtype": np.dtype(dtype).name,
        "pop_size": config.pop_size, "generations": config.generations, "crossover": config.crossover,
        "evaluations_per_beat": config.evaluations_per_beat, "beat_batch": config.beat_batch,
    }

    # compile (and run one chunk), then the whole batch with the compiled program
    chunk = min(config.beat_batch, batch)
    t0 = time.perf_counter()
    plan_run(planner, key, layouts[:chunk], params, config)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = plan_run(planner, key, layouts, params, config)
    wall = time.perf_counter() - t0
    out["compile_s"] = max(t_first - wall / -(-batch // chunk), 0.0)
    out["beats_per_s"] = batch / wall
    out["seconds_per_beat"] = wall / batch
    out["mean_beat_time_s"] = float(np.mean(res.beat_time_s))
    out["misses"] = int(np.sum(res.misses))

    # latency of planning one beat (its own compiled program, batch 1)
    one = _one_beat_fn(planner, planner.static_of(config))
    pp = resolve_params(planner, config, dtype)
    jax.block_until_ready(one(key, layouts[0], params, pp))
    lat = []
    for i in range(2):
        t0 = time.perf_counter()
        jax.block_until_ready(one(jax.random.fold_in(key, 1 + i), layouts[0], params, pp))
        lat.append(time.perf_counter() - t0)
    out["single_beat_latency_s"] = min(lat)

    fs = simulate_run_jit(layouts, params, policy="fs").beat_time_s
    greedy = simulate_run_jit(layouts, params, policy="greedy").beat_time_s
    out["fs_mean_beat_time_s"] = float(np.mean(fs))
    out["greedy_mean_beat_time_s"] = float(np.mean(greedy))
    out["gain_pct"] = (out["fs_mean_beat_time_s"] - out["mean_beat_time_s"]) / out["fs_mean_beat_time_s"] * 100
    per_beat = (np.asarray(fs, np.float64) - res.beat_time_s) / np.asarray(fs, np.float64) * 100
    half = 1.96 * per_beat.std(ddof=1) / np.sqrt(batch) if batch > 1 else float("nan")
    out["gain_ci95_pct"] = [float(per_beat.mean() - half), float(per_beat.mean() + half)]
    out["sd_beat_time_s"] = float(np.std(res.beat_time_s, ddof=1)) if batch > 1 else 0.0

    if numpy_beats:
        common = np.asarray(layouts[:numpy_beats], dtype=np.float64)
        t0 = time.perf_counter()
        ref = ga_reference.plan_beats(seed, common, params, config)
        t_np = time.perf_counter() - t0
        out["numpy_beats"] = numpy_beats
        out["numpy_beats_per_s"] = numpy_beats / t_np
        out["numpy_seconds_per_beat"] = t_np / numpy_beats
        out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
        out["numpy_mean_beat_time_s"] = float(np.mean(ref["beat_time_s"]))
        out["jax_mean_beat_time_s_common"] = float(np.mean(res.beat_time_s[:numpy_beats]))
        out["fs_mean_beat_time_s_common"] = float(np.mean(fs[:numpy_beats]))
        if numpy_vectorized:
            t0 = time.perf_counter()
            vec = ga_reference.plan_beats(seed, common, params, config, vectorized=True)
            t_vec = time.perf_counter() - t0
            out["numpy_vectorized_seconds_per_beat"] = t_vec / numpy_beats
            out["numpy_vectorized_mean_beat_time_s"] = float(np.mean(vec["beat_time_s"]))
            out["ratio_vs_numpy_vectorized"] = out["beats_per_s"] * t_vec / numpy_beats
    out["paper_st_ges1_s"] = PAPER_ST_TEXT["GES1_per_beat"]
    return out


def static_gap(scene, n_beats: int = 100, config: GAConfig | None = None, seed: int = 0,
               order: str = "bottom_to_top") -> dict:
    """The GA's gap to the exact optimum on a static belt (speed 0), beside FS and greedy.

    Draws ``n_beats`` random single beats (``seed``), plans them with the GA (float64)
    and compares every planner with
    :func:`deltasort_jax.planners.assignment.static_optimum` (the exact linear assignment).

    Returns:
        dict with the mean beat times (``bound_s``, ``ga_s``, ``fs_s``, ``greedy_nc_s``,
        ``greedy_s``), the GA's mean / max gap to the optimum in % (``ga_gap_pct``,
        ``ga_gap_max_pct``), FS's (``fs_gap_pct``), the share of beats the GA solved
        to 1e-6 s (``ga_optimal_share``), and the smallest slack of any planner over the
        bound (``min_slack_s``, >= 0 up to rounding: nobody beats the optimum).
    """
    config = check_config(config)
    check_count("n_beats", n_beats, 1, 10_000_000)
    with jax.enable_x64(True):
        params = make_params(scene, order, 0.0, dtype=np.float64)
        layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, n_beats, dtype=jnp.float64))
        bound, _ = static_optimum(layouts, params)
        t0 = time.perf_counter()
        res = plan_run("ga", jax.random.PRNGKey(seed), layouts, params, config)
        wall = time.perf_counter() - t0
        bt = {"ga": np.asarray(res.beat_time_s, np.float64)}
        for policy in ("fs", "greedy_nc", "greedy"):
            bt[policy] = np.asarray(simulate_run_jit(layouts, params, policy=policy).beat_time_s)
    gap = (bt["ga"] - bound) / bound * 100
    out = {"n_beats": n_beats, "order": order, "pop_size": config.pop_size,
           "generations": config.generations, "seed_heuristics": config.seed_heuristics,
           "bound_s": float(bound.mean())}
    out.update({f"{k}_s": float(v.mean()) for k, v in bt.items()})
    out["ga_gap_pct"] = float(gap.mean())
    out["ga_gap_max_pct"] = float(gap.max())
    out["fs_gap_pct"] = float(((bt["fs"] - bound) / bound * 100).mean())
    out["greedy_gap_pct"] = float(((bt["greedy"] - bound) / bound * 100).mean())
    out["ga_optimal_share"] = float(np.mean(bt["ga"] - bound < 1e-6))
    out["min_slack_s"] = float(min((v - bound).min() for v in bt.values()))
    out["ga_wall_s"] = wall
    return out
