"""Core subcommands: ``scene``, ``simulate``, ``bench``."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import numpy as np

from ..engine.events import events_frame, read_plan_csv, write_events_csv
from ..engine.policies import POLICIES, check_policy
from ..engine.simulate import MODES, check_layout, check_run_size, simulate_run_jit
from ..files import check_output_file, json_text
from ..model.layouts import random_beats, read_layout_csv
from ..model.scene import ORDERS, load_scene, make_params
from ..planners import PLANNERS, configure, get_planner, plan_run
from ..runtime.sweeps import SEED_LIMIT, check_seed
from ..studies.bench import BENCH_PLANNERS, BENCH_POLICIES, run_bench

# command-line options that set fields of a planner's config (where the planner has them)
PLANNER_OPTIONS = ("pop_size", "generations")


def sim_runners() -> tuple[str, ...]:
    """What ``simulate --policy`` accepts: every registered policy and planner."""
    return tuple(POLICIES) + tuple(PLANNERS)


def add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=None, help="TOML scene file or preset name (default: paper)")


def add_run_args(p: argparse.ArgumentParser, policies=None, lam: bool = True) -> None:
    """--scene, --policy, --order, --speed, --seed and (``lam``) --lambda."""
    add_scene_args(p)
    policies = sim_runners() if policies is None else policies
    p.add_argument("--policy", default="greedy", help=f"one of {', '.join(policies)}")
    p.add_argument("--order", default="bottom_to_top", help=f"placement order: {', '.join(ORDERS)}")
    p.add_argument("--speed", type=float, default=None, help="belt speed, mm/s (default: scene's)")
    if lam:
        p.add_argument("--lambda", dest="lam", type=float, default=None, help="cost weight (default: scene's)")
    p.add_argument("--seed", type=int, default=0,
                   help=f"seed of random layouts and of the GA, in [0, {SEED_LIMIT})")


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
def planner_config(name: str, args):
    """The config of planner ``name`` with the command-line options it has
    (:data:`PLANNER_OPTIONS`) set where given."""
    planner = get_planner(name)
    fields = {f.name for f in dataclasses.fields(planner.config_type)}
    return configure(planner, **{k: getattr(args, k, None) for k in PLANNER_OPTIONS if k in fields})


def run_simulation(scene, layout, policy, order, speed, lam, mode, seed=0, priority=None,
                   planner_config=None, dtype=np.float64):
    """Simulate one layout (K, N, 2) with a policy or planner; returns the numpy BeatResult.

    A planner (``ga``) plans every beat first (key ``PRNGKey(seed)``) and the plans are
    replayed with the ``order`` policy (the planner's reported beat times equal the
    replay's).
    """
    params = make_params(scene, order, speed, lam, dtype=dtype)
    if policy in PLANNERS:
        res = plan_run(policy, jax.random.PRNGKey(seed), layout, params, planner_config, mode=mode)
        priority = np.asarray(res.priority)
        policy = "order"
    if policy == "order" and priority is None:
        raise ValueError("policy 'order' needs a plan (--plan FILE with columns beat, item)")
    out = simulate_run_jit(layout, params, priority, policy=policy, mode=mode)
    return jax.tree_util.tree_map(np.asarray, out)


def cmd_simulate(args) -> int:
    if args.x64:
        jax.config.update("jax_enable_x64", True)
    scene = load_scene(args.scene)
    check_policy(args.policy, sim_runners())
    if args.mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {args.mode!r}")
    check_seed(args.seed)
    if args.beats is not None and args.beats < 1:
        raise ValueError(f"beats must be >= 1, got {args.beats}")
    if args.beats is not None:
        check_run_size(args.beats, scene)
    speed = scene.belt_speed_mm_s if args.speed is None else args.speed
    make_params(scene, args.order, speed, args.lam)  # validate before any compilation
    config = planner_config(args.policy, args) if args.policy in PLANNERS else None
    check_output_file(args.events, "--events",
                      inputs=(("--scene", args.scene), ("--layout", args.layout), ("--plan", args.plan)))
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
    check_run_size(layout.shape[0], scene)
    priority = None
    if args.plan:
        priority = read_plan_csv(args.plan, layout.shape[0], scene.items_per_beat)
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    t0 = time.perf_counter()
    res = run_simulation(scene, layout, args.policy, args.order, speed, args.lam, args.mode,
                         args.seed, priority, config, dtype)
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
        print(json_text(summary))
    else:
        print(f"{args.policy}/{args.order} {args.mode} at {speed} mm/s: {summary['beats']} beats, "
              f"mean beat time {summary['mean_beat_time_s']:.3f} s (sd {summary['sd_beat_time_s']:.3f}), "
              f"total {summary['total_time_s']:.2f} s, misses {summary['misses']}"
              + (f"; events -> {args.events}" if args.events else ""))
    return 0


# ---------------------------------------------------------------------------------
def cmd_bench(args) -> int:
    scene = load_scene(args.scene)
    config = configure(args.policy, pop_size=args.pop_size, generations=args.generations) \
        if args.policy in PLANNERS else None
    out = run_bench(scene, args.policy, args.batch, order=args.order, speed=args.speed, seed=args.seed,
                    repeats=args.repeats, numpy_batch=args.numpy_batch, numpy_beats=args.numpy_beats,
                    ga_config=config)
    if args.json:
        print(json_text(out))
    else:
        for key, value in out.items():
            print(f"{key:28s} {value}")
    sys.stdout.flush()
    return 0


# ---------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("scene", help="print the resolved scene")
    add_scene_args(p)
    p.add_argument("--json", action="store_true", help="print JSON (docs/formats.md#resolved-scene)")
    p.set_defaults(func=cmd_scene)

    p = sub.add_parser("simulate", help="simulate beats of a layout with one policy")
    add_run_args(p)
    p.add_argument("--layout", default=None, help="layout CSV (item,x_mm,y_mm); default: random from --seed")
    p.add_argument("--beats", type=int, default=None,
                   help="beats to simulate (default: all of --layout, else 10 single / 50 continuous)")
    p.add_argument("--mode", default="single", help="single (Tables 2-3) or continuous (Table 4)")
    p.add_argument("--events", default=None, help="write the event log CSV (docs/formats.md#event-log)")
    p.add_argument("--plan", default=None, help="pick plan CSV (beat,item; e.g. an event log) for --policy order")
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100)")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default 300)")
    p.add_argument("--x64", action="store_true", help="simulate in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="benchmark a policy on a batch of single beats (JSON)")
    add_run_args(p, BENCH_POLICIES + BENCH_PLANNERS, lam=False)  # a benchmark times, at the scene's lambda
    p.add_argument("--batch", type=int, default=4096, help="beats in the batch")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best is reported)")
    p.add_argument("--numpy-batch", type=int, default=None,
                   help="beats for the NumPy baseline (default: the whole batch)")
    p.add_argument("--numpy-beats", type=int, default=2, help="beats for the NumPy GA baseline")
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100)")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default 300)")
    p.add_argument("--json", action="store_true", help="print JSON (docs/formats.md#bench-json)")
    p.set_defaults(func=cmd_bench)
