"""Core subcommands: ``scene``, ``simulate``, ``bench``."""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time

import numpy as np

from ..engine.policies import check_policy
from ..model.scene import ORDERS, load_scene, make_params

SIM_POLICIES = ("fs", "greedy_nc", "greedy", "order", "ga")


def add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=None, help="TOML scene file or preset name (default: paper)")


def add_run_args(p: argparse.ArgumentParser, policies=SIM_POLICIES) -> None:
    add_scene_args(p)
    p.add_argument("--policy", default="greedy", help=f"one of {', '.join(policies)}")
    p.add_argument("--order", default="bottom_to_top", help=f"placement order: {', '.join(ORDERS)}")
    p.add_argument("--speed", type=float, default=None, help="belt speed, mm/s (default: scene's)")
    p.add_argument("--lambda", dest="lam", type=float, default=None, help="cost weight (default: scene's)")
    p.add_argument("--seed", type=int, default=0, help="seed of random layouts and of the GA")


# ---------------------------------------------------------------------------------
def cmd_scene(args) -> int:
    scene = load_scene(args.scene)
    if args.json:
        print(scene.to_json())
    else:
        for key, value in scene.to_dict().items():
            if key != "slots_mm":
                print(f"{key:24s} {value}")
        print("slots_mm                 (see --json)")
    return 0


# ---------------------------------------------------------------------------------
def _ga_config(args):
    from ..planners.ga import GAConfig

    kw = {}
    if getattr(args, "pop_size", None) is not None:
        kw["pop_size"] = args.pop_size
    if getattr(args, "generations", None) is not None:
        kw["generations"] = args.generations
    return GAConfig(**kw)


def run_simulation(scene, layout, policy, order, speed, lam, mode, seed=0, priority=None,
                   ga_config=None, dtype=np.float64):
    """Simulate one layout (K, N, 2) with a policy; returns the numpy BeatResult.

    ``policy="ga"`` plans every beat with the GA first and replays the plans with the
    ``order`` policy (the GA's reported beat times equal the replay's).
    """
    import jax

    from ..engine.simulate import simulate_run_jit

    params = make_params(scene, order, speed, lam, dtype=dtype)
    if policy == "ga":
        from ..planners.ga import plan_run

        res = plan_run(jax.random.PRNGKey(seed), layout, params, ga_config, mode=mode)
        priority = np.asarray(res.priority)
        policy = "order"
    if policy == "order" and priority is None:
        raise ValueError("policy 'order' needs a plan (--plan FILE with columns beat, item)")
    out = simulate_run_jit(layout, params, priority, policy=policy, mode=mode)
    return jax.tree_util.tree_map(np.asarray, out)


def cmd_simulate(args) -> int:
    import jax

    from ..engine.events import events_frame, read_plan_csv, write_events_csv
    from ..engine.simulate import MODES, check_layout
    from ..model.layouts import random_beats, read_layout_csv

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    scene = load_scene(args.scene)
    check_policy(args.policy, SIM_POLICIES)
    if args.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {args.mode!r}")
    if args.beats is not None and args.beats < 1:
        raise ValueError(f"beats must be >= 1, got {args.beats}")
    speed = scene.belt_speed_mm_s if args.speed is None else args.speed
    make_params(scene, args.order, speed, args.lam)  # validate before any compilation
    ga_config = _ga_config(args) if args.policy == "ga" else None
    if args.layout:
        layout = read_layout_csv(args.layout, scene)
        if args.beats is not None:
            if args.beats > layout.shape[0]:
                raise ValueError(f"beats must be <= {layout.shape[0]} (beats in {args.layout})")
            layout = layout[: args.beats]
    else:
        n_beats = args.beats or (50 if args.mode == "continuous" else 10)
        layout = np.asarray(random_beats(jax.random.PRNGKey(args.seed), scene, n_beats,
                                         stream=args.mode == "continuous"))
    layout = check_layout(layout, scene, args.mode)
    priority = None
    if args.plan:
        priority = read_plan_csv(args.plan, layout.shape[0], scene.items_per_beat)
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    t0 = time.perf_counter()
    res = run_simulation(scene, layout, args.policy, args.order, speed, args.lam, args.mode,
                         args.seed, priority, ga_config, dtype)
    wall = time.perf_counter() - t0
    if args.events:
        write_events_csv(args.events, events_frame(res, args.policy, args.order))
    bt = res.beat_time_s.astype(np.float64)
    summary = {
        "policy": args.policy, "order": args.order, "mode": args.mode, "belt_speed_mm_s": speed,
        "lambda": scene.lambda_ if args.lam is None else args.lam, "beats": int(layout.shape[0]),
        "mean_beat_time_s": float(bt.mean()), "sd_beat_time_s": float(bt.std(ddof=1)) if bt.size > 1 else 0.0,
        "total_time_s": float(res.t_end_s.max()), "misses": int(res.misses.sum()),
        "strokes_mm": float(res.strokes_mm.sum()), "beat_time_s": [round(float(b), 6) for b in bt],
        "wall_s": round(wall, 3),
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(f"{args.policy}/{args.order} {args.mode} at {speed} mm/s: {summary['beats']} beats, "
              f"mean beat time {summary['mean_beat_time_s']:.3f} s (sd {summary['sd_beat_time_s']:.3f}), "
              f"total {summary['total_time_s']:.2f} s, misses {summary['misses']}"
              + (f"; events -> {args.events}" if args.events else ""))
    return 0


# ---------------------------------------------------------------------------------
@functools.cache
def single_beat_fn(policy: str):
    """Per-beat function (items (N,2), params) -> beat time, for batch_apply."""
    from ..engine.simulate import simulate_beat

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
    """Benchmark one policy on ``batch`` single beats; returns the bench JSON dict."""
    import jax
    import jax.numpy as jnp

    from ..baselines.numpy_batch import simulate_single_beats_numpy
    from ..engine.simulate import beat_step, simulate_beat
    from ..model.layouts import random_beats
    from ..runtime.parallel import batch_apply, get_devices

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
    from ..engine.simulate import beat_tables, initial_carry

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
    out["paper_step_latency_s"] = 0.1026 / 60
    out["cycle_budget_s"] = 60 / 140
    return out


def cmd_bench(args) -> int:
    scene = load_scene(args.scene)
    check_policy(args.policy, ("fs", "greedy_nc", "greedy", "ga"))
    if args.batch < 1:
        raise ValueError(f"batch must be >= 1, got {args.batch}")
    speed = scene.belt_speed_mm_s if args.speed is None else args.speed
    make_params(scene, args.order, speed)
    if args.policy == "ga":
        from ..planners.ga import bench_ga

        out = bench_ga(scene, args.batch, _ga_config(args), seed=args.seed, order=args.order,
                       speed=speed, numpy_beats=args.numpy_beats)
    else:
        out = bench_policy(scene, args.policy, args.batch, args.order, speed, args.seed,
                           repeats=args.repeats, numpy_batch=args.numpy_batch)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        for key, value in out.items():
            print(f"{key:28s} {value}")
    sys.stdout.flush()
    return 0


# ---------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("scene", help="print the resolved scene")
    add_scene_args(p)
    p.add_argument("--json", action="store_true", help="print JSON (INTERFACES.md section 1)")
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("simulate", help="simulate beats of a layout with one policy")
    add_run_args(p)
    p.add_argument("--layout", default=None, help="layout CSV (item,x_mm,y_mm); default: random from --seed")
    p.add_argument("--beats", type=int, default=None,
                   help="beats to simulate (default: all of --layout, else 10 single / 50 continuous)")
    p.add_argument("--mode", default="single", help="single (Tables 2-3) or continuous (Table 4)")
    p.add_argument("--events", default=None, help="write the event log CSV (INTERFACES.md section 3)")
    p.add_argument("--plan", default=None, help="pick plan CSV (beat,item; e.g. an event log) for --policy order")
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100)")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default 300)")
    p.add_argument("--x64", action="store_true", help="simulate in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="benchmark a policy on a batch of single beats (JSON)")
    add_run_args(p, ("fs", "greedy_nc", "greedy", "ga"))
    p.add_argument("--batch", type=int, default=4096, help="beats in the batch")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best is reported)")
    p.add_argument("--numpy-batch", type=int, default=None,
                   help="beats for the NumPy baseline (default: the whole batch)")
    p.add_argument("--numpy-beats", type=int, default=2, help="beats for the NumPy GA baseline")
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100)")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default 300)")
    p.add_argument("--json", action="store_true", help="print JSON (INTERFACES.md section 5)")
    p.set_defaults(func=cmd_bench)
