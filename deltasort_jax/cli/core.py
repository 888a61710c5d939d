"""Core subcommands: ``scene``, ``simulate``, ``bench``."""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import jax
import numpy as np

from ..engine.events import events_frame, read_plan_csv, sensed_events_frame, write_events_csv
from ..engine.frontend import CAUSES, check_vision, vision_run_jit
from ..engine.policies import POLICIES, check_policy
from ..engine.simulate import MODES, check_layout, check_run_size, simulate_run_jit
from ..engine.streams import check_stream
from ..engine.vision import vision_params, vision_sizes
from ..files import check_output_file, json_text
from ..model.layouts import random_beats, read_layout_csv
from ..model.scene import ORDERS, load_scene, make_params
from ..planners import PLANNERS, configure, get_planner, plan_run
from ..planners.lookahead import CONFIGS as LOOKAHEAD_CONFIGS
from ..planners.lookahead import check_config_items as check_lookahead_config
from ..runtime.frontend import PAPER_STREAM, camera_keys, stream_layouts_for_seeds
from ..runtime.sweeps import SEED_LIMIT, check_seed
from ..studies.bench import BENCH_PLANNERS, BENCH_POLICIES, run_bench
from ..studies.bench_line import DEFAULT_STREAMS as LINE_STREAMS
from ..studies.bench_line import bench_line
from ..studies.bench_vision import DEFAULT_STREAMS, bench_vision
from .args import add_lookahead_args, add_stream_args, add_vision_arg, stream_spec

# command-line options that set fields of a planner's config (where the planner has them)
PLANNER_OPTIONS = ("pop_size", "generations", "window", "tail", "tail_horizon", "shifts", "base", "width", "horizon", "beam")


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
def planner_config(name: str, args, scene=None):
    """The config of planner ``name`` with the command-line options it has
    (:data:`PLANNER_OPTIONS`) set where given; with ``scene``, a look-ahead planner also
    takes the scene's ``lookahead_mm`` and its sizes are checked against its items per beat."""
    planner = get_planner(name)
    fields = {f.name for f in dataclasses.fields(planner.config_type)}
    config = configure(planner, **{k: getattr(args, k, None) for k in PLANNER_OPTIONS if k in fields})
    if scene is not None and name in LOOKAHEAD_CONFIGS:
        config = check_lookahead_config(name, dataclasses.replace(config, lookahead_mm=scene.lookahead_mm),
                                        scene.items_per_beat)
    return config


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
    config = planner_config(args.policy, args, scene) if args.policy in PLANNERS else None
    spec = check_stream(stream_spec(args), scene, args.mode, speed)
    if args.layout and spec != PAPER_STREAM:
        raise ValueError("--stream draws random layouts; it cannot be combined with --layout")
    if args.vision:
        if args.policy in PLANNERS or args.policy == "order":
            raise ValueError(f"--vision works with the step policies ({', '.join(p for p in sim_runners() if p not in PLANNERS and p != 'order')}), "
                             f"not --policy {args.policy}")
        warn_lines(check_vision(scene, spec, speed))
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
        if spec == PAPER_STREAM:
            layout = np.asarray(random_beats(jax.random.PRNGKey(args.seed), scene, n_beats,
                                             stream=args.mode == "continuous"))
        else:  # valid by construction (streams.py); a sparse poisson stream may reach far upstream
            layout = stream_layouts_for_seeds([args.seed], scene, n_beats, spec, args.mode == "continuous",
                                              np.float64, [speed])[0]
    if args.layout or spec == PAPER_STREAM:
        layout = check_layout(layout, scene, args.mode)
    check_run_size(layout.shape[0], scene)
    priority = None
    if args.plan:
        priority = read_plan_csv(args.plan, layout.shape[0], scene.items_per_beat)
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    t0 = time.perf_counter()
    if args.vision:
        vres = run_sensed(scene, layout, args.policy, args.order, speed, args.lam, args.mode, args.seed, dtype)
        res = vres.result
    else:
        res = run_simulation(scene, layout, args.policy, args.order, speed, args.lam, args.mode,
                             args.seed, priority, config, dtype)
    wall = time.perf_counter() - t0
    if args.events:
        frame = (sensed_events_frame(vres, args.policy, args.order, args.mode, scene.items_per_beat)
                 if args.vision else events_frame(res, args.policy, args.order))
        write_events_csv(args.events, frame)
    bt = res.beat_time_s.astype(np.float64)
    misses = int(res.misses.sum())
    if args.vision:  # boxes that got no track at all (the spare ones at the end) are not beats
        used = np.any(res.events.item >= 0, axis=1) | (np.arange(bt.size) < layout.shape[0])
        bt = bt[used]
        misses = int(np.sum(vres.cause >= 0))
    summary = {
        "policy": args.policy, "order": args.order, "mode": args.mode, "belt_speed_mm_s": speed,
        "lambda": scene.lambda_ if args.lam is None else args.lam, "beats": int(bt.size),
        "mean_beat_time_s": float(bt.mean()), "sd_beat_time_s": float(bt.std(ddof=1)) if bt.size > 1 else 0.0,
        "total_time_s": float(res.t_end_s.max()), "misses": misses,
        "strokes_mm": float(res.strokes_mm.sum()), "beat_time_s": [round(float(b), 6) for b in bt],
        "wall_s": round(wall, 3),
    }
    if spec != PAPER_STREAM:
        summary["stream"] = spec.label()
    if args.vision:
        status = res.events.status
        summary.update(
            vision=True,
            **{k: (int(v) if np.issubdtype(np.asarray(v).dtype, np.integer) else _finite(v))
               for k, v in vres.metrics.items()},
            picked=int(np.sum(status == 1)), pick_failed=int(np.sum(status == 2)), phantom=int(np.sum(status == 3)),
            misses_by_cause={c: int(np.sum(vres.cause == i)) for i, c in enumerate(CAUSES)},
        )
    if args.json:
        print(json_text(summary))
    else:
        print(f"{args.policy}/{args.order} {args.mode} at {speed} mm/s: {summary['beats']} beats, "
              f"mean beat time {summary['mean_beat_time_s']:.3f} s (sd {summary['sd_beat_time_s']:.3f}), "
              f"total {summary['total_time_s']:.2f} s, misses {summary['misses']}"
              + (f"; events -> {args.events}" if args.events else ""))
    return 0


def _finite(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def warn_lines(lines) -> None:
    for line in lines:
        print(f"deltasort: warning: {line}", file=sys.stderr)


def run_sensed(scene, layout, policy, order, speed, lam, mode, seed=0, dtype=np.float64):
    """One sensed run of a layout (``simulate --vision``): camera key of ``seed``
    (:func:`deltasort_jax.runtime.frontend.camera_keys`); returns the numpy
    :class:`deltasort_jax.engine.frontend.VisionResult`."""
    params = make_params(scene, order, speed, lam, dtype=dtype)
    n = layout.shape[1] * (layout.shape[0] if mode == "continuous" else 1)
    sizes = vision_sizes(scene, n)
    out = vision_run_jit(camera_keys([seed])[0], layout, params, vision_params(scene, dtype), sizes=sizes,
                         policy=policy, mode=mode)
    return jax.tree_util.tree_map(np.asarray, out)


# ---------------------------------------------------------------------------------
def cmd_bench(args) -> int:
    scene = load_scene(args.scene)
    if args.line:
        if args.vision:
            raise ValueError("--line and --vision are separate benchmarks; give one")
        check_policy(args.policy, BENCH_POLICIES)
        if args.speed is not None:
            make_params(scene, args.order, args.speed)  # validates the speed
        out = bench_line(scene, robots=args.robots, streams=args.batch or LINE_STREAMS, boxes=args.beats,
                         policy=args.policy, speed=args.speed, seed=check_seed(args.seed), repeats=args.repeats)
        print(json_text(out) if args.json else "\n".join(f"{k:28s} {v}" for k, v in out.items()))
        return 0
    if args.vision:
        speed = scene.belt_speed_mm_s if args.speed is None else args.speed
        make_params(scene, args.order, speed)  # validates the speed
        check_policy(args.policy, BENCH_POLICIES)
        out = bench_vision(scene, streams=args.batch or DEFAULT_STREAMS, beats=args.beats, policy=args.policy,
                           speed=speed, seed=check_seed(args.seed), repeats=args.repeats)
        print(json_text(out) if args.json else "\n".join(f"{k:28s} {v}" for k, v in out.items()))
        return 0
    config = configure(args.policy, pop_size=args.pop_size, generations=args.generations) \
        if args.policy in PLANNERS else None
    out = run_bench(scene, args.policy, args.batch, order=args.order, speed=args.speed, seed=args.seed,
                    repeats=args.repeats, numpy_batch=args.numpy_batch, numpy_beats=args.numpy_beats,
                    ga_config=config, mode=args.mode, beats=args.beats, python_beats=args.python_beats)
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
    add_lookahead_args(p)
    p.add_argument("--x64", action="store_true", help="simulate in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    add_stream_args(p)
    add_vision_arg(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("bench", help="benchmark a policy or the GA against its fastest NumPy baseline (JSON)")
    add_run_args(p, BENCH_POLICIES + BENCH_PLANNERS, lam=False)  # a benchmark times, at the scene's lambda
    p.add_argument("--batch", type=int, default=None,
                   help="beats in the batch (continuous: runs); default on the CPU 4096 (continuous 1024), "
                        "on a GPU enough to fill it: 262144 (continuous 65536, ga 16384 with beat_batch 2048)")
    p.add_argument("--mode", default="single",
                   help="single beats, or continuous runs of --beats beats (Table 4's setting; not ga)")
    p.add_argument("--beats", type=int, default=50, help="beats per continuous run")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats (best is reported)")
    p.add_argument("--numpy-batch", type=int, default=None,
                   help="beats (runs) for the NumPy baseline (default: the whole batch, at most 16384 "
                        "beats / 1024 runs)")
    p.add_argument("--numpy-beats", type=int, default=2, help="beats for the GA baselines (DEAP + NumPy)")
    p.add_argument("--python-beats", type=int, default=0,
                   help="beats for the plain NumPy/Python GA as well (~50 s each; default 0)")
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100)")
    p.add_argument("--generations", type=int, default=None, help="GA generations (default 300)")
    p.add_argument("--line", action="store_true",
                   help="benchmark a line of --robots robots (decisions/s) against the single robot, one run")
    p.add_argument("--robots", type=int, default=3, help="--line: robots on the belt (default 3)")
    p.add_argument("--vision", action="store_true",
                   help="benchmark the front end: --batch streams (default 1000) of --beats beats, filtered and "
                        "run through the camera, against perfect-sensing runs of the same streams")
    p.add_argument("--json", action="store_true", help="print JSON (docs/formats.md#bench-json)")
    p.set_defaults(func=cmd_bench)
