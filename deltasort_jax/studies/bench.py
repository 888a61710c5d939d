"""Benchmarks: beats per second of the engine's policies and of the GA planner, beside
their NumPy baselines on the same beats (the JSON of ``deltasort bench``,
``docs/formats.md#bench-json``).

* :func:`bench_policy` -- one policy on a batch of random single beats, sharded over
  one and over all devices, against :mod:`deltasort_jax.baselines.numpy_batch`
  (float32 both), plus the latency of one beat and of one step.
* :func:`bench_continuous` -- one policy on a batch of continuous runs (Table 4's
  setting), against :mod:`deltasort_jax.baselines.numpy_continuous`.
* :func:`bench_ga` -- the GA planner (:mod:`deltasort_jax.planners.ga`) against the
  DEAP + NumPy GA of :mod:`deltasort_jax.baselines.ga_deap` (the fastest baseline; the
  plain NumPy/Python GA of :mod:`deltasort_jax.baselines.ga_reference` on request).
* :func:`run_bench` -- validates the arguments, picks the default sizes for the
  backend (:func:`default_batch`) and dispatches (the CLI's entry).
* :func:`static_gap` -- the GA's gap to the exact optimum on a static belt.

Every bench dict names its baseline (``baseline``) and the device it ran on
(``platform``, ``device_kind``); ``ratio`` is against the fastest baseline measured.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..baselines import ga_deap, ga_reference
from ..baselines.numpy_batch import simulate_single_beats_numpy
from ..baselines.numpy_continuous import simulate_continuous_runs_numpy
from ..engine.policies import check_policy
from ..engine.simulate import (
    MODES,
    beat_step,
    beat_tables,
    initial_carry,
    simulate_beat,
    simulate_beats,
    simulate_run,
    simulate_run_jit,
)
from ..model.layouts import random_beats, random_layouts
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


# Default batch sizes (``run_bench``'s ``batch=None``): what the 2-core development
# machine measures in seconds, and on a GPU enough independent beats (or runs) per
# kernel to fill it (a step of 262 144 beats is 16.8 M item lanes; a GA chunk of 2048
# beats holds 2048 x 98 plans). The NumPy baselines stay on the host CPU, on at most
# NUMPY_DEFAULT_BATCH beats (runs) of the batch.
DEFAULT_BATCH = {
    "cpu": {"single": 4096, "continuous": 1024, "ga": 4096},
    "gpu": {"single": 262_144, "continuous": 65_536, "ga": 16_384},
}
GPU_GA_BEAT_BATCH = 2048  # the GA's beats per vmapped chunk on a GPU (GAConfig.beat_batch; CPU: 32)
GPU_CHUNK = 1 << 20  # beats per chunk of the policies on a GPU (CPU: 8192)
NUMPY_DEFAULT_BATCH = {"single": 16_384, "continuous": 1024}
CONTINUOUS_BEATS = 50  # beats per continuous run (Table 4)


def device_info() -> dict:
    """``platform`` (``cpu``, ``gpu``, ...) and ``device_kind`` (the first device's
    ``device_kind``: e.g. ``cpu`` or the GPU's name) of JAX's default backend."""
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device_kind": str(getattr(dev, "device_kind", dev.platform))}


def default_batch(policy: str, mode: str = "single", platform: str | None = None) -> int:
    """The default batch of ``run_bench``: beats (single, GA) or runs (continuous) for
    the backend (:data:`DEFAULT_BATCH`; ``platform`` default: JAX's default backend)."""
    platform = jax.devices()[0].platform if platform is None else platform
    table = DEFAULT_BATCH["gpu" if platform in ("gpu", "cuda", "rocm") else "cpu"]
    return table["ga" if policy in BENCH_PLANNERS else mode]


def run_bench(scene, policy: str, batch: int | None = None, *, order: str = "bottom_to_top",
              speed: float | None = None, seed: int = 0, repeats: int = 3, numpy_batch: int | None = None,
              numpy_beats: int = 2, ga_config: GAConfig | None = None, mode: str = "single",
              beats: int = CONTINUOUS_BEATS, python_beats: int = 0) -> dict:
    """Validate the arguments (before anything compiles), then :func:`bench_ga` for
    ``policy="ga"``, :func:`bench_continuous` for ``mode="continuous"``, else
    :func:`bench_policy`.

    Args:
        scene: the scene.
        policy: one of :data:`BENCH_POLICIES` or :data:`BENCH_PLANNERS`.
        batch: random single beats (continuous: runs) benchmarked, >= 1 (default:
            :func:`default_batch` for the backend).
        order: placement order.
        speed: belt speed, mm/s (default: the scene's).
        seed: seed of the random beats (and of the GA).
        repeats: timed repeats of a policy, in [1, 1000] (the best is reported).
        numpy_batch: beats (runs) of the NumPy policy baseline, >= 1, at most the batch
            (default: the whole batch, at most :data:`NUMPY_DEFAULT_BATCH`).
        numpy_beats: beats of the GA baselines, in [0, batch].
        ga_config: the GA's :class:`GAConfig` (default: the paper's sizes; on a GPU a
            default ``beat_batch`` becomes :data:`GPU_GA_BEAT_BATCH`).
        mode: ``single`` or ``continuous`` (policies only).
        beats: beats per continuous run, in [1, 100000].
        python_beats: beats of the plain NumPy/Python GA (``ga_reference``, ~50 s each),
            in [0, batch].
    Returns:
        the bench dict (``docs/formats.md#bench-json``).
    """
    check_policy(policy, BENCH_POLICIES + BENCH_PLANNERS)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "continuous" and policy in BENCH_PLANNERS:
        raise ValueError(f"mode continuous benchmarks the policies {BENCH_POLICIES}, got policy {policy!r}")
    if batch is None:
        batch = default_batch(policy, mode)
    check_count("batch", batch, 1, 10_000_000)
    check_seed(seed)
    check_count("repeats", repeats, 1, 1000)
    check_count("beats", beats, 1, 100_000)
    if numpy_batch is not None:
        check_count("numpy-batch", numpy_batch, 1, 10_000_000)
    speed = scene.belt_speed_mm_s if speed is None else speed
    make_params(scene, order, speed)
    gpu = device_info()["platform"] != "cpu"
    if policy == "ga":
        check_count("numpy_beats", numpy_beats, 0, batch)
        check_count("python_beats", python_beats, 0, batch)
        config = check_config(ga_config)
        if gpu and config.beat_batch == GAConfig().beat_batch:
            config = dataclasses.replace(config, beat_batch=GPU_GA_BEAT_BATCH)
        return bench_ga(scene, batch, config, seed=seed, order=order, speed=speed, numpy_beats=numpy_beats,
                        numpy_vectorized=False, python_beats=python_beats)
    if numpy_batch is None:
        numpy_batch = min(batch, NUMPY_DEFAULT_BATCH[mode])
    chunk = GPU_CHUNK if gpu else (8192 if mode == "single" else 512)
    if mode == "continuous":
        return bench_continuous(scene, policy, batch, beats, order, speed, seed, repeats=repeats,
                                chunk_size=chunk, numpy_batch=numpy_batch)
    return bench_policy(scene, policy, batch, order, speed, seed, repeats=repeats, numpy_batch=numpy_batch,
                        chunk_size=chunk)


# ---------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------
@functools.cache
def single_beat_fn(policy: str):
    """Batched function (layouts (b, N, 2), params) -> beat times (b,), for batch_apply
    (``vectorize="batched"``): the program the studies' single beats run
    (:func:`deltasort_jax.runtime.evaluate.single_beats`: the item-major
    :func:`deltasort_jax.engine.simulate.simulate_beats`)."""

    def fn(layouts, params):
        return simulate_beats(layouts, params, policy).beat_time_s

    return fn


def best_of(fn, repeats: int) -> tuple[float, object]:
    """Call ``fn()`` once (compilation, warm-up), then ``repeats`` timed times (each until its
    output is ready); returns the best wall time (s) and the last output."""
    out = fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    return best, out


def _time_it(fn, repeats):
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def interleaved_best(fns: dict, repeats: int, warm=()) -> tuple[dict, dict]:
    """The best wall time (s) of each of ``fns`` (name -> callable returning host arrays or
    device arrays), timed round-robin ``repeats`` times after one untimed call each (not
    for the names in ``warm``, already called): the engine and its baseline see the same
    machine within every round, so a ratio is not skewed by a load that comes and goes
    between them (the shared CPUs of a cloud machine vary by up to 2x from minute to
    minute). Returns ``(best, last output of each)``."""
    out = {name: jax.block_until_ready(fn()) for name, fn in fns.items() if name not in warm}
    best = {name: float("inf") for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            out[name] = jax.block_until_ready(fn())
            best[name] = min(best[name], time.perf_counter() - t0)
    return best, out


def engine_against_baseline(run_on, n_all: int, baseline, repeats: int):
    """Time the engine on 1 and on ``n_all`` devices (``run_on(devices)``) against its
    ``baseline()`` round-robin (:func:`interleaved_best`). Returns ``(engine output,
    compile_s, best, baseline output)``: ``compile_s`` and ``best`` (s) keyed
    ``"1device"`` / ``"all"`` (``best`` also ``"numpy"``); compile_s is each first call's
    time less its best run."""
    engine = {label: (lambda nd=ndev: run_on(nd)) for label, ndev in (("1device", 1), ("all", n_all))}
    first = {}
    for label, run in engine.items():
        t0 = time.perf_counter()
        res = run()
        first[label] = time.perf_counter() - t0
    best, outs = interleaved_best({**engine, "numpy": baseline}, repeats, warm=tuple(engine))
    compile_s = {label: round(max(first[label] - best[label], 0.0), 4) for label in engine}
    return res, compile_s, best, outs["numpy"]


def bench_policy(scene, policy, batch, order="bottom_to_top", speed=7.0, seed=0, repeats=3,
                 chunk_size=8192, numpy_batch=None):
    """Benchmark one policy on ``batch`` random single beats (float32).

    Returns:
        dict: ``policy``, ``mode`` ("single"), ``order``, ``belt_speed_mm_s``, ``batch``,
        ``devices``, ``platform``, ``device_kind``, ``dtype``, ``baseline``
        ("numpy_batch": :mod:`deltasort_jax.baselines.numpy_batch`); ``compile_s``, ``beats_per_s``, ``seconds_per_beat``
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
    out = {"policy": policy, "mode": "single", "order": order, "belt_speed_mm_s": speed, "batch": batch,
           "devices": n_all, **device_info(), "dtype": "float32", "baseline": "numpy_batch"}
    # NumPy batch-vectorized implementation of the same policy, same layouts and dtype
    nb = batch if numpy_batch is None else min(batch, numpy_batch)
    np_params = make_params(scene, order, speed, dtype=np.float32)
    res, compile_s, best, ref = engine_against_baseline(
        lambda nd: batch_apply(fn, (layouts,), (params,), chunk_size=chunk_size, devices=nd, vectorize="batched"),
        n_all, lambda: simulate_single_beats_numpy(layouts[:nb], np_params, policy), repeats)
    for label, suffix in (("1device", "_1device"), ("all", "")):
        out[f"compile_s{suffix}"] = compile_s[label]
        out[f"beats_per_s{suffix}"] = batch / best[label]
        out[f"seconds_per_beat{suffix}"] = best[label] / batch
    out["mean_beat_time_s"] = float(np.mean(res))
    t_np = best["numpy"]
    out["numpy_batch"] = nb
    out["numpy_beats_per_s"] = nb / t_np
    out["numpy_mean_beat_time_s"] = float(np.mean(ref["beat_time_s"]))
    out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
    out["ratio_1device"] = out["beats_per_s_1device"] / out["numpy_beats_per_s"]
    # latency of planning one step / one beat (batch 1), after compilation
    one = jax.jit(lambda xy, p: simulate_beat(xy, p, policy, wait=False).beat_time_s)
    one(layouts[0], params).block_until_ready()
    beat_lat = _time_it(lambda: one(layouts[0], params).block_until_ready(), 20)
    n = scene.items_per_beat
    robot = jnp.asarray(params.start_xy_mm)
    carry = initial_carry(n, n, 0.0, robot)
    x0, y0 = jnp.asarray(layouts[0, :, 0]), jnp.asarray(layouts[0, :, 1])
    tables = beat_tables(x0, y0, params, robot, tabulate=False)  # one plan, as simulate_beat does
    step = jax.jit(lambda c, s, p: beat_step(c, (s, None), x0=x0, y0=y0, priority=jnp.arange(n),
                                             params=p, policy=policy, tables=tables, wait=False)[1].t_place)
    step(carry, params.slots_mm[0], params).block_until_ready()
    step_lat = _time_it(lambda: step(carry, params.slots_mm[0], params).block_until_ready(), 50)
    out["single_beat_latency_s"] = beat_lat
    out["single_step_latency_s"] = step_lat
    out["paper_step_latency_s"] = PAPER_ST_TEXT["GRS1_per_step"]
    out["cycle_budget_s"] = CYCLE_BUDGET_S
    return out


@functools.cache
def continuous_run_fn(policy: str):
    """Per-run function (layout (K,N,2), params) -> (total time, items lost), for batch_apply."""

    def fn(layout_xy, params):
        res = simulate_run(layout_xy, params, policy, "continuous")
        return res.t_end_s[-1], jnp.sum(res.misses)

    return fn


def bench_continuous(scene, policy, runs, beats=CONTINUOUS_BEATS, order="bottom_to_top", speed=7.0, seed=0,
                     repeats=3, chunk_size=512, numpy_batch=None):
    """Benchmark one policy on ``runs`` random continuous runs of ``beats`` beats (Table
    4's setting, float32), against :mod:`deltasort_jax.baselines.numpy_continuous` on
    the first ``numpy_batch`` runs, in the same call.

    Returns:
        dict: ``policy``, ``mode`` ("continuous"), ``order``, ``belt_speed_mm_s``,
        ``batch`` (runs), ``beats`` (per run), ``devices``, ``platform``,
        ``device_kind``, ``dtype``, ``baseline`` ("numpy_continuous"); ``compile_s``,
        ``runs_per_s``, ``beats_per_s``, ``seconds_per_beat`` (all devices) and the
        same with suffix ``_1device``; ``mean_total_time_s``, ``misses``;
        ``numpy_batch``, ``numpy_runs_per_s``, ``numpy_beats_per_s``,
        ``numpy_mean_total_time_s``, ``numpy_misses``; ``ratio`` (= beats_per_s /
        numpy_beats_per_s) and ``ratio_1device``.
    """
    params = make_params(scene, order, speed, dtype=np.float32)
    layouts = np.asarray(random_layouts(jax.random.PRNGKey(seed), scene, runs, beats, True, dtype=jnp.float32))
    fn = continuous_run_fn(policy)
    n_all = len(get_devices())
    out = {"policy": policy, "mode": "continuous", "order": order, "belt_speed_mm_s": speed, "batch": runs,
           "beats": beats, "devices": n_all, **device_info(), "dtype": "float32", "baseline": "numpy_continuous"}
    nb = runs if numpy_batch is None else min(runs, numpy_batch)
    (total, misses), compile_s, best, ref = engine_against_baseline(
        lambda nd: batch_apply(fn, (layouts,), (params,), chunk_size=chunk_size, devices=nd), n_all,
        lambda: simulate_continuous_runs_numpy(layouts[:nb], params, policy), repeats)
    for label, suffix in (("1device", "_1device"), ("all", "")):
        wall = best[label]
        out[f"compile_s{suffix}"] = compile_s[label]
        out[f"runs_per_s{suffix}"] = runs / wall
        out[f"beats_per_s{suffix}"] = runs * beats / wall
        out[f"seconds_per_beat{suffix}"] = wall / (runs * beats)
    out["mean_total_time_s"] = float(np.mean(total))
    out["misses"] = int(np.sum(misses))
    t_np = best["numpy"]
    out["numpy_batch"] = nb
    out["numpy_runs_per_s"] = nb / t_np
    out["numpy_beats_per_s"] = nb * beats / t_np
    out["numpy_mean_total_time_s"] = float(np.mean(ref["t_end_s"][:, -1]))
    out["numpy_misses"] = int(ref["misses"].sum())
    out["jax_mean_total_time_s_common"] = float(np.mean(np.asarray(total)[:nb]))
    out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
    out["ratio_1device"] = out["beats_per_s_1device"] / out["numpy_beats_per_s"]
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
             speed: float = 7.0, numpy_beats: int = 2, numpy_vectorized: bool = False,
             dtype=np.float32, python_beats: int = 0) -> dict:
    """Beats planned per second by the JAX GA, beside the GA baselines on the same beats.

    Everything runs in this call on the same random single beats (``seed``): the JAX
    GA on ``batch`` beats (after compilation; ``dtype``, float32 by default), the
    latency of planning one beat (compiled separately), and on the first
    ``numpy_beats`` of them, with the same population, generations and operators:
    :mod:`deltasort_jax.baselines.ga_deap` (DEAP operators, each generation's fitness one
    NumPy simulation of its children; float64), with ``numpy_vectorized`` also
    :mod:`deltasort_jax.baselines.ga_reference`'s population-vectorised form, and on the
    first ``python_beats`` its plain form (one NumPy simulation per child, ~50 s per
    beat). The ``numpy_*`` keys and ``ratio`` are those of the fastest baseline run
    (named by ``baseline``); ``baselines`` lists each one's seconds per beat and mean
    beat time.

    Returns:
        dict: ``policy`` "ga", ``batch``, ``devices``, ``platform``, ``device_kind``,
        ``pop_size``, ``generations``, ``compile_s``, ``beats_per_s``,
        ``seconds_per_beat`` (batch wall time / batch), ``single_beat_latency_s``,
        ``mean_beat_time_s`` (JAX GA), ``fs_mean_beat_time_s``,
        ``greedy_mean_beat_time_s``, ``gain_pct`` (P of Table 2: (BT_FS - BT_GA) /
        BT_FS * 100) with ``gain_ci95_pct`` (mean per-beat gain +- 1.96 SE),
        ``sd_beat_time_s``, misses; with ``numpy_beats`` > 0: ``baseline``,
        ``baselines`` ({name: {seconds_per_beat, mean_beat_time_s}}), ``numpy_beats``,
        ``numpy_beats_per_s``, ``numpy_seconds_per_beat``, ``ratio`` (= beats_per_s /
        numpy_beats_per_s), ``numpy_mean_beat_time_s``, ``jax_mean_beat_time_s_common``
        and ``fs_mean_beat_time_s_common`` (on the common beats); with
        ``numpy_vectorized`` also ``numpy_vectorized_seconds_per_beat``,
        ``numpy_vectorized_mean_beat_time_s``, ``ratio_vs_numpy_vectorized``; with
        ``python_beats`` > 0 ``python_ga_seconds_per_beat``, ``ratio_vs_python_ga``.
    """
    config = check_config(config)
    check_count("batch", batch, 1, 10_000_000)
    check_count("numpy_beats", numpy_beats, 0, batch)
    check_count("python_beats", python_beats, 0, batch)
    planner = get_planner("ga")
    params = make_params(scene, order, speed, dtype=dtype)
    layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, batch, dtype=dtype))
    key = jax.random.PRNGKey(seed)
    out: dict[str, Any] = {
        "policy": "ga", "order": order, "belt_speed_mm_s": speed, "batch": batch,
        "devices": len(jax.devices()), **device_info(), "dtype": np.dtype(dtype).name,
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

    if numpy_beats or python_beats:
        common = np.asarray(layouts[:max(numpy_beats, python_beats)], dtype=np.float64)
        runs = {}  # baseline -> (beats, seconds, mean beat time)

        def timed(name, fn, k):
            t0 = time.perf_counter()
            bt = fn(common[:k])
            runs[name] = (k, time.perf_counter() - t0, float(np.mean(bt)))

        if numpy_beats and not ga_deap.DEAP_MISSING:
            timed("deap_numpy", lambda lay: ga_deap.plan_beats(seed, lay, params, config)["beat_time_s"], numpy_beats)
        if numpy_vectorized or (numpy_beats and ga_deap.DEAP_MISSING):
            timed("numpy_vectorized", lambda lay: ga_reference.plan_beats(seed, lay, params, config,
                                                                          vectorized=True)["beat_time_s"],
                  numpy_beats)
        if python_beats:
            timed("python_numpy", lambda lay: ga_reference.plan_beats(seed, lay, params, config)["beat_time_s"],
                  python_beats)
        if ga_deap.DEAP_MISSING:
            out["deap_missing"] = ga_deap.DEAP_MISSING
        out["baselines"] = {name: {"beats": k, "seconds_per_beat": sec / k, "mean_beat_time_s": mbt}
                            for name, (k, sec, mbt) in runs.items()}
        best = min(runs, key=lambda name: runs[name][1] / runs[name][0])
        k, sec, mbt = runs[best]
        out["baseline"] = best
        out["numpy_beats"] = k
        out["numpy_beats_per_s"] = k / sec
        out["numpy_seconds_per_beat"] = sec / k
        out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
        out["numpy_mean_beat_time_s"] = mbt
        out["jax_mean_beat_time_s_common"] = float(np.mean(res.beat_time_s[:k]))
        out["fs_mean_beat_time_s_common"] = float(np.mean(fs[:k]))
        if "numpy_vectorized" in runs:
            k, sec, mbt = runs["numpy_vectorized"]
            out["numpy_vectorized_seconds_per_beat"] = sec / k
            out["numpy_vectorized_mean_beat_time_s"] = mbt
            out["ratio_vs_numpy_vectorized"] = out["beats_per_s"] * sec / k
        if "python_numpy" in runs:
            k, sec, _ = runs["python_numpy"]
            out["python_ga_seconds_per_beat"] = sec / k
            out["ratio_vs_python_ga"] = out["beats_per_s"] * sec / k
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


# ---------------------------------------------------------------------------------
# the README's speed table
# ---------------------------------------------------------------------------------
def speed_table(benches: list[dict]) -> str:
    """The README's speed table (markdown) from bench dicts (``results/bench_*.json``).

    One row per dict: single-beat policies and continuous runs in beats per second
    (runs per second beside them), the GA in beats planned per second and seconds per
    beat; the baseline is the one the dict names (the fastest measured), the ratios are
    from the same run.
    """
    head = ("| benchmark | JAX, 1 device | JAX, all devices | baseline (same run) | baseline rate "
            "| ratio, 1 device | ratio, all devices | compile | mean beat time JAX / baseline (s) |")
    rows = [head, "| " + " | ".join(["---"] * 9) + " |"]

    def rate(x):
        return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"

    for b in benches:
        if b["policy"] == "ga":
            name = f"ga ({b['pop_size']} x {b['generations']}), batch {b['batch']}"
            jax1 = "-"
            jaxn = f"{b['seconds_per_beat'] * 1e3:.1f} ms/beat ({b['beats_per_s']:.1f} beats/s)"
            base = f"{b.get('baseline', '-')} ({b.get('numpy_beats', 0)} beats)"
            brate = f"{b['numpy_seconds_per_beat']:.2f} s/beat" if "numpy_seconds_per_beat" in b else "-"
            r1, rn = "-", f"{b['ratio']:.0f}x" if "ratio" in b else "-"
            mbt = f"{b['jax_mean_beat_time_s_common']:.3f} / {b['numpy_mean_beat_time_s']:.3f}" \
                if "numpy_mean_beat_time_s" in b else f"{b['mean_beat_time_s']:.3f} / -"
        elif b.get("mode") == "continuous":
            name = f"{b['policy']}, continuous {b['beats']}-beat runs, {b['batch']} runs"
            jax1 = f"{rate(b['beats_per_s_1device'])} beats/s"
            jaxn = f"{rate(b['beats_per_s'])} beats/s ({rate(b['runs_per_s'])} runs/s)"
            base = f"{b['baseline']} ({b['numpy_batch']} runs)"
            brate = f"{rate(b['numpy_beats_per_s'])} beats/s ({rate(b['numpy_runs_per_s'])} runs/s)"
            r1, rn = f"{b['ratio_1device']:.1f}x", f"{b['ratio']:.1f}x"
            mbt = f"{b['jax_mean_total_time_s_common'] / b['beats']:.3f} / " \
                  f"{b['numpy_mean_total_time_s'] / b['beats']:.3f}"
        else:
            name = f"{b['policy']}, single beats, batch {b['batch']}"
            jax1 = f"{rate(b['beats_per_s_1device'])} beats/s"
            jaxn = f"{rate(b['beats_per_s'])} beats/s"
            base = f"{b.get('baseline', 'numpy_batch')} ({b['numpy_batch']} beats)"
            brate = f"{rate(b['numpy_beats_per_s'])} beats/s"
            r1, rn = f"{b['ratio_1device']:.1f}x", f"{b['ratio']:.1f}x"
            mbt = f"{b['mean_beat_time_s']:.3f} / {b['numpy_mean_beat_time_s']:.3f}"
        rows.append(f"| {name} | {jax1} | {jaxn} | {base} | {brate} | {r1} | {rn} | {b['compile_s']:.1f} s | {mbt} |")
    return "\n".join(rows)
