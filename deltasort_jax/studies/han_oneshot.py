"""Look-ahead study 1: one-shot instances with one drop-off point (Han, Feng & Yu 2020's setting).

``n`` items spread over the reachable window of the ``fixed_dropoff`` preset (all inside
at t = 0, lost when they pass ``x_min``), one robot, one drop-off point, belt speed
``speed``. Every method plans / picks the same instances; the engine's replay gives
the reported time (last place dwell's end) and the items lost:

* the step policies FIFO (``fs``: the most downstream first), nearest (``greedy_nc``)
  and GRS (``greedy``);
* the planners ``rollout`` (base FIFO, 4 candidates, to the end), ``beam`` (4 x 3,
  width 4), ``dp`` with windows W (at most n), the GA (the paper's GES) on the first
  ``ga_instances`` instances, and ``exact`` (the optimum: most items, then least time).

For each method: the time over ``exact``'s, ``100 (mean(T_x) - mean(T_exact)) /
mean(T_exact)`` % with its paired 95 % interval, the extra items lost per instance
(mean and 95 % interval), and how often it finds the optimum. Han et al.'s anchors:
greedy needs 10-20 % more time than the optimum; the windowed DP (W = 9) is within
0.05 % of it. Writes ``han_oneshot.csv`` (one row per n and method),
``han_oneshot_instances.csv`` (per instance) and ``han_oneshot_summary.json``.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..engine.simulate import simulate_run_jit
from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_beats
from ..model.scene import Scene, load_scene, make_params
from ..planners import configure, get_planner, lookahead, resolve_params, single_beat_kernel
from ..planners.ga import GAConfig
from ..runtime.parallel import batch_apply, concurrent_map
from ..runtime.sweeps import check_seed
from .context import check_count, check_speeds
from .sizes import SIZES, profile_for
from .stats import mean_ci, ratio_gain

SUMMARY = "han_oneshot_summary.json"
PRESET = "fixed_dropoff"
DROPOFF_XY_MM = (0.0, 150.0)
SPREAD_MM = 760.0  # the items lie in the upstream 760 mm of the 800 mm window
POLICIES = {"FIFO": "fs", "nearest": "greedy_nc", "GRS": "greedy"}
HAN_GREEDY_OVER_OPT_PCT = (10.0, 20.0)
HAN_DP_WITHIN_PCT = 0.05


def dropoff_scene(n: int, base: Scene | None = None) -> Scene:
    """The ``fixed_dropoff`` preset with ``n`` items per beat: n slots at the drop-off
    point (0.001 mm apart, the scene's slots must be distinct), items over the upstream
    760 mm of the window."""
    base = load_scene(PRESET) if base is None else base
    slots = tuple((DROPOFF_XY_MM[0] + 0.001 * i, DROPOFF_XY_MM[1]) for i in range(n))
    return base.replace(items_per_beat=n, item_density_per_m=n / (SPREAD_MM / 1000.0),
                        slots_override_mm=(("bottom_to_top", slots), ("top_to_bottom", slots)))


def planner_methods(n: int, windows, others=("rollout", "beam")) -> dict[str, tuple[str, object]]:
    """Method name -> (planner, config) of the study at n items: ``dp`` with each window
    (at most n) and the ``others`` planners with their default configs."""
    out = {name: (name, configure(name)) for name in others}
    for w in windows:
        if w <= n:
            out[f"dp W={w}"] = ("dp", configure("dp", window=w))
    return out


def _batch_runner(name: str, config, layout, params, key, devices=None):
    """``(run, chunk)``: ``run(k)`` plans and replays the first k beats of ``layout``."""
    planner = get_planner(name)
    config = planner.resolve(config)
    dtype = np.asarray(params.belt_speed_mm_s).dtype
    pp = resolve_params(planner, config, dtype)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(np.arange(layout.shape[0]))
    chunk = planner.static_of(config).beat_batch
    fn, layout = single_beat_kernel(planner, config), np.asarray(layout, dtype)
    run = lambda k: batch_apply(fn, (keys[:k], layout[:k]), (params, pp), chunk_size=chunk,  # noqa: E731
                                fast_compile=True, devices=devices)
    return run, chunk


def compile_batch(name: str, config, layout, params, key, devices=None) -> None:
    """Compile :func:`plan_batch`'s program and run its first chunk (what ``plan_batch``
    does before its timing unless told ``compiled=True``)."""
    run, chunk = _batch_runner(name, config, layout, params, key, devices)
    jax.block_until_ready(run(min(chunk, layout.shape[0])))


def plan_batch(name: str, config, layout, params, key, devices=None, compiled: bool = False):
    """Plan and replay single beats (K, N, 2) with a planner: (beat_time_s (K,), misses (K,),
    wall s of the K beats, compilation excluded: one chunk is planned first, unless
    ``compiled`` says :func:`compile_batch` has run). Fast-compile programs (XLA:CPU's
    expensive LLVM passes off; same values)."""
    run, chunk = _batch_runner(name, config, layout, params, key, devices)
    if not compiled:
        jax.block_until_ready(run(min(chunk, layout.shape[0])))
    t0 = time.perf_counter()
    out = run(layout.shape[0])
    return np.asarray(out.beat_time_s, np.float64), np.asarray(out.misses), time.perf_counter() - t0


def _policy_batch(policy: str, layout, params):
    res = simulate_run_jit(layout, params, policy=policy)  # single mode: K independent beats
    return np.asarray(res.beat_time_s, np.float64), np.asarray(res.misses)


def _dp_config() -> dict:
    """The dp settings the study ran with: base, tail, tail horizon, and the windows per
    decision where not one (the summaries before ``shifts`` existed have no such key)."""
    cfg = configure("dp")
    out = {f: getattr(cfg, f) for f in ("base", "tail", "tail_horizon")}
    return out | ({"shifts": cfg.shifts} if cfg.shifts != 1 else {})


def run(out_dir, *, quick: bool = False, seed: int = 0, progress: bool = False, scene: Scene | None = None,
        ns=None, instances=None, ga_instances=None, ga_ns=None, speed=None, windows=None, planners=None,
        policies=None, ga_config=None) -> dict:
    """Study 1 (module docstring). Sizes default to :data:`deltasort_jax.studies.sizes.SIZES`.

    Args:
        out_dir: where the files go.
        quick: the quick profile's sizes.
        seed: layouts of n items from ``PRNGKey(seed + n)``.
        progress: unused (the study prints nothing).
        scene: ignored (the study's scene is the ``fixed_dropoff`` preset).
        ns: item counts (each in [1, 20]).
        instances: one-shot instances per n (a dict n -> count, or one count).
        ga_instances: instances (the first ones) the GA plans too (0: no GA).
        ga_ns: the item counts at which the GA runs (default: all of ``ns``).
        speed: belt speed, mm/s.
        windows: dp windows.
        planners: the other planners run with their defaults (``rollout``, ``beam``).
        policies: labels of :data:`POLICIES` to run (default all).
        ga_config: the GA's config (default: the paper's 100 x 300).
    """
    sizes = dict(SIZES[profile_for(quick)]["han_oneshot"])
    ns = tuple(sizes["ns"] if ns is None else ns)
    instances = sizes["instances"] if instances is None else instances
    ga_instances = sizes["ga_instances"] if ga_instances is None else ga_instances
    speed = sizes["speed"] if speed is None else speed
    windows = tuple(sizes["windows"] if windows is None else windows)
    planners = tuple(sizes.get("planners", ("rollout", "beam")) if planners is None else planners)
    for name in planners:
        if name not in ("rollout", "beam"):
            raise ValueError(f"planners must be among ('rollout', 'beam'), got {name!r}")
    seed = check_seed(seed)
    for n in ns:
        check_count("ns", n, 1, lookahead.MAX_EXACT_ITEMS)
    counts = {n: check_count("instances", instances[n] if isinstance(instances, dict) else instances,
                             2, 1_000_000) for n in ns}
    ga_instances = check_count("ga_instances", ga_instances, 0, 1_000_000)
    ga_ns = tuple(sizes.get("ga_ns", ns) if ga_ns is None else ga_ns)
    policies = tuple(sizes.get("policies", tuple(POLICIES)) if policies is None else policies)
    for label in policies:
        if label not in POLICIES:
            raise ValueError(f"policies must be among {tuple(POLICIES)}, got {label!r}")
    for w in windows:
        check_count("windows", w, 1, lookahead.MAX_EXACT_ITEMS)
    ga_config = GAConfig(**sizes.get("ga", {})) if ga_config is None else ga_config
    base = load_scene(PRESET)
    (speed,) = check_speeds([speed], base, "speed")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows, per_instance, walls = [], [], {}
    # every instance set and method first; the programs are then compiled two at a time
    # (concurrent_map: one compiles while another compiles or runs, a few minutes less of
    # the reproduction) and the step policies computed, before the timed runs one by one
    setups, jobs = {}, []
    for n in ns:
        sc = dropoff_scene(n, base)
        params = make_params(sc, "bottom_to_top", speed, dtype=np.float32)
        layout = np.asarray(random_beats(jax.random.PRNGKey(seed + n), sc, counts[n], dtype=np.float32))
        # above 16 items one beat at a time: 2^n tables of several beats at once are slower
        methods = {"exact": ("exact", configure("exact", beat_batch=1 if n > 16 else 4), layout)}
        methods.update({label: (name, cfg, layout) for label, (name, cfg) in planner_methods(n, windows, planners).items()})
        if ga_instances and n in ga_ns:
            methods["GA"] = ("ga", ga_config, layout[:min(ga_instances, counts[n])])
        setups[n] = (params, layout, methods)
        jobs += [(n, label, None) for label in methods] + [(n, label, POLICIES[label]) for label in policies]
    key = jax.random.PRNGKey(seed)

    def prepare(job):
        n, label, policy = job
        params, layout, methods = setups[n]
        if policy is not None:
            return _policy_batch(policy, layout, params)
        name, cfg, lay = methods[label]
        return compile_batch(name, cfg, lay, params, key)

    prepared = dict(zip(jobs, concurrent_map(prepare, jobs), strict=True))
    for n in ns:
        params, layout, methods = setups[n]
        results = {}
        for label, (name, cfg, lay) in methods.items():
            t, m, wall = plan_batch(name, cfg, lay, params, key, compiled=True)
            results[label] = (t, m)
            walls[f"{label} n={n}"] = wall / lay.shape[0]
        t_ex, m_ex = results["exact"]
        for label in policies:
            results[label] = prepared[(n, label, POLICIES[label])]
        results = {label: results[label] for label in ("exact", *policies, *(x for x in methods if x != "exact"))}
        for label, (t, m) in results.items():
            kk = t.shape[0]
            over = -np.asarray([ratio_gain(t_ex[:kk], t)[f] for f in ("gain", "lo", "hi")])
            extra = mean_ci(m.astype(np.float64) - m_ex[:kk])
            opt = (m == m_ex[:kk]) & (t <= t_ex[:kk] * (1 + 1e-6))
            rows.append({
                "n_items": n, "method": label, "instances": kk, "belt_speed_mm_s": speed,
                "mean_time_s": float(t.mean()), "mean_misses": float(m.mean()),
                "time_over_exact_pct": over[0], "ci95_low_pct": over[2], "ci95_high_pct": over[1],
                "extra_misses": extra["mean"], "extra_misses_ci95_low": extra["lo"],
                "extra_misses_ci95_high": extra["hi"], "share_optimal": float(opt.mean()),
                "wall_s_per_instance": walls.get(f"{label} n={n}", math.nan),
            })
            per_instance.append(pd.DataFrame({"n_items": n, "method": label, "instance": np.arange(kk),
                                              "time_s": t, "misses": m}))
    df = pd.DataFrame(rows)
    atomic_write_csv(out_dir / "han_oneshot.csv", df)
    atomic_write_csv(out_dir / "han_oneshot_instances.csv", pd.concat(per_instance, ignore_index=True))
    summary = {
        "scene": PRESET, "dropoff_xy_mm": list(DROPOFF_XY_MM), "belt_speed_mm_s": speed, "seed": seed,
        "ns": list(ns), "instances": {str(n): counts[n] for n in ns}, "ga_instances": ga_instances,
        "ga_ns": [n for n in ns if n in ga_ns], "ga": {"pop_size": ga_config.pop_size, "generations": ga_config.generations},
        "windows": list(windows), "dp": _dp_config(),
        "han_greedy_over_opt_pct": list(HAN_GREEDY_OVER_OPT_PCT),
        "han_dp_within_pct": HAN_DP_WITHIN_PCT, "wall_s_per_instance": walls,
        "rows": json.loads(df.to_json(orient="records")),
    }
    atomic_write_text(out_dir / SUMMARY, json_text(summary) + "\n")
    return {"ns": list(ns), "instances": summary["instances"],
            "dp9_over_exact_pct": {str(r["n_items"]): r["time_over_exact_pct"] for r in rows
                                   if r["method"] == "dp W=9"}}
