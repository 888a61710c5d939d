"""Experiment subcommands: ``table2``, ``table3``, ``table4``, ``matching-speed``, ``reproduce``.

Every command validates its options before anything is compiled, shows tqdm bars on
stderr (``--no-progress`` turns them off), writes its CSVs into ``--out`` (default
``results/``) and keeps its finished sweep chunks in ``<out>/.cache`` so that a
killed run resumes where it stopped (``--no-cache`` recomputes everything). The XLA
programs are also cached on disk there (``<out>/.cache/jax``; ``--no-jax-cache``).

With ``DELTASORT_DISTRIBUTED=1`` the commands call ``jax.distributed.initialize()``
first (multi-host clusters); the global ``--devices N`` option of ``deltasort`` exposes
N CPU cores as JAX devices.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ..engine.frontend import check_vision
from ..engine.simulate import check_run_size
from ..engine.streams import check_stream
from ..files import atomic_write_text, check_output_dir
from ..model.scene import load_scene
from ..planners.ga import GAConfig
from ..report.render import write_report
from ..runtime.sweeps import SEED_LIMIT, check_seed, maybe_init_distributed
from ..studies import reproduce as reproduce_study
from ..studies.context import Context, check_count, check_speeds
from ..studies.matching_speed import run_matching_speed
from ..studies.paper import (
    MATCHING_STRATEGIES,
    TABLE2_EXTRA,
    TABLE2_STRATEGIES,
    TABLE3_SPEEDS,
    TABLE3_STRATEGIES,
    TABLE4_SPEEDS,
    TABLE4_STRATEGIES,
)
from ..studies.sizes import CHUNKS, GA, SIZES, profile_for
from ..studies.strategies import check_strategies
from ..studies.table2 import run_table2
from ..studies.table3 import run_table3
from ..studies.table4 import run_table4
from .args import add_stream_args, add_vision_arg, stream_spec
from .core import warn_lines

DEFAULT_OUT = "results"


# ---------------------------------------------------------------------------------
# shared options and setup
# ---------------------------------------------------------------------------------
def add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=None, help="TOML scene file or preset name (default: paper)")
    p.add_argument("--seed", type=int, default=0,
                   help=f"base seed in [0, {SEED_LIMIT}): layout i uses PRNGKey(seed + i) (default 0)")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"output folder (default {DEFAULT_OUT}/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars (they go to stderr)")
    p.add_argument("--no-cache", action="store_true",
                   help="do not reuse or keep finished sweep chunks (<out>/.cache)")
    p.add_argument("--no-jax-cache", action="store_true",
                   help="do not cache compiled XLA programs on disk (<out>/.cache/jax)")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="examples per sweep chunk (default: 2048 single beats, 200 continuous runs)")


def add_ga(p: argparse.ArgumentParser) -> None:
    p.add_argument("--pop-size", type=int, default=None, help="GA population (default 100, as the paper)")
    p.add_argument("--generations", type=int, default=None,
                   help="GA generations (default 300, as the paper)")


def _strategies(text: list[str] | None, default):
    if text is None:
        return default
    out = []
    for t in text:
        out.extend(x for x in t.replace(",", " ").split() if x)
    return tuple(out)


def make_context(args, quick: bool = False):
    """Validate the common options and build a :class:`deltasort_jax.studies.context.Context`."""
    scene = load_scene(args.scene)
    check_seed(args.seed)
    out = check_output_dir(args.out, "out")
    kw = dict(CHUNKS[profile_for(quick)])
    if args.chunk_size is not None:
        if args.chunk_size < 1:
            raise ValueError(f"chunk-size must be >= 1, got {args.chunk_size}")
        kw.update(chunk_single=args.chunk_size, chunk_continuous=args.chunk_size)
    ctx = Context(scene=scene, out_dir=out, cache_dir=None if args.no_cache else out / ".cache",
                  progress=not args.no_progress, **kw)
    check_run_size(ctx.chunk_single, scene, "chunk-size")  # a chunk of single beats is held at once
    return ctx


def check_continuous_chunk(ctx, beats: int) -> None:
    """A chunk of continuous runs holds chunk x beats beats at once (:func:`check_run_size`)."""
    check_run_size(ctx.chunk_continuous * beats, ctx.scene,
                   f"chunk-size x beats = {ctx.chunk_continuous} x {beats}")


def start_jax(args) -> None:
    """Distributed init (if asked), the on-disk compilation cache, the output folder."""
    maybe_init_distributed()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.no_jax_cache and not args.no_cache:
        cache = out / ".cache" / "jax"
        cache.mkdir(parents=True, exist_ok=True)
        ignore = out / ".cache" / ".gitignore"
        if not ignore.exists():
            atomic_write_text(ignore, "*\n")
        jax.config.update("jax_compilation_cache_dir", str(cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def ga_config_from(args, quick: bool = False) -> GAConfig:
    kw = dict(GA[profile_for(quick)])
    if getattr(args, "pop_size", None) is not None:
        kw["pop_size"] = args.pop_size
    if getattr(args, "generations", None) is not None:
        kw["generations"] = args.generations
    return GAConfig(**kw)


def _done(name: str, out: Path, files: list[str], t0: float) -> None:
    print(f"{name}: wrote {', '.join(str(out / f) for f in files)} in {time.perf_counter() - t0:.1f} s",
          file=sys.stderr)


# ---------------------------------------------------------------------------------
# the four experiments
# ---------------------------------------------------------------------------------
def validate_table2(args, ctx):
    check_count("beats", args.beats, 2, 10_000_000)
    check_count("protocol-beats", args.protocol_beats, 1, args.beats)
    check_count("ges-beats", args.ges_beats, 0, args.beats)
    check_speeds([args.speed], ctx.scene, "speed")
    check_strategies(_strategies(args.strategies, ()) or ("FS1",))


def cmd_table2(args) -> int:
    t0 = time.perf_counter()
    ctx = make_context(args)
    validate_table2(args, ctx)
    ga = ga_config_from(args)
    start_jax(args)
    run_table2(ctx, seed=args.seed, beats=args.beats, protocol_beats=args.protocol_beats,
               ges_beats=args.ges_beats, speed=args.speed,
               strategies=_strategies(args.strategies, TABLE2_STRATEGIES + TABLE2_EXTRA), ga_config=ga)
    _done("table2", ctx.out_dir, ["table2_beats.csv", "table2_stats.csv", "table2_samples.csv"], t0)
    return 0


def validate_table3(args, ctx):
    check_count("beats", args.beats, 2, 10_000_000)
    check_speeds(args.speeds, ctx.scene)
    check_strategies(_strategies(args.strategies, TABLE3_STRATEGIES), planners=False)


def cmd_table3(args) -> int:
    t0 = time.perf_counter()
    ctx = make_context(args)
    validate_table3(args, ctx)
    start_jax(args)
    run_table3(ctx, seed=args.seed, beats=args.beats, speeds=args.speeds,
               strategies=_strategies(args.strategies, TABLE3_STRATEGIES))
    _done("table3", ctx.out_dir, ["table3.csv", "table3_trend.csv"], t0)
    return 0


def validate_table4(args, ctx):
    check_count("seeds", args.seeds, 1, 10_000_000)
    check_count("beats", args.beats, 1, 100_000)
    check_continuous_chunk(ctx, args.beats)
    check_speeds(args.speeds, ctx.scene)
    check_strategies(_strategies(args.strategies, TABLE4_STRATEGIES), planners=False)


def set_front_end(args, ctx, speeds) -> None:
    """``--stream ...`` and ``--vision`` of a continuous sweep into its context (checked)."""
    ctx.stream = check_stream(stream_spec(args), ctx.scene, "continuous", max(speeds))
    ctx.vision = bool(args.vision)
    if ctx.vision:
        warn_lines(check_vision(ctx.scene, ctx.stream, speeds))


def cmd_table4(args) -> int:
    t0 = time.perf_counter()
    ctx = make_context(args)
    validate_table4(args, ctx)
    set_front_end(args, ctx, args.speeds)
    start_jax(args)
    run_table4(ctx, seed=args.seed, seeds=args.seeds, beats=args.beats, speeds=args.speeds,
               strategies=_strategies(args.strategies, TABLE4_STRATEGIES))
    _done("table4", ctx.out_dir, ["table4.csv", "table4_runs.csv"], t0)
    return 0


def validate_matching(args, ctx):
    check_count("seeds", args.seeds, 1, 10_000_000)
    check_count("beats", args.beats, 1, 100_000)
    check_continuous_chunk(ctx, args.beats)
    check_count("iters", args.iters, 1, 60)
    check_count("grid-seeds", args.grid_seeds, 0, args.seeds)
    check_count("bt-beats", args.bt_beats, 2, 10_000_000)
    lo, hi = check_speeds(args.bracket, ctx.scene, "bracket")
    if not lo < hi:
        raise ValueError(f"bracket must satisfy LO < HI, got {lo} >= {hi}")
    if not (np.isfinite(args.grid_step) and 0 < args.grid_step <= hi - lo):
        raise ValueError(f"grid-step must be in (0, {hi - lo}] mm/s, got {args.grid_step}")
    check_strategies(_strategies(args.strategies, MATCHING_STRATEGIES), planners=False)


def cmd_matching_speed(args) -> int:
    t0 = time.perf_counter()
    ctx = make_context(args)
    validate_matching(args, ctx)
    set_front_end(args, ctx, args.bracket)
    start_jax(args)
    run_matching_speed(ctx, seed=args.seed, seeds=args.seeds, beats=args.beats, bracket=tuple(args.bracket),
                       iters=args.iters, grid_seeds=args.grid_seeds, grid_step=args.grid_step,
                       bt_beats=args.bt_beats, strategies=_strategies(args.strategies, MATCHING_STRATEGIES))
    _done("matching-speed", ctx.out_dir,
          ["matching_speed.csv", "matching_speed_summary.csv", "matching_speed_grid.csv"], t0)
    return 0


# ---------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------
def cmd_reproduce(args) -> int:
    ctx = make_context(args, quick=args.quick)
    steps = reproduce_study.STUDY_NAMES if args.steps is None else tuple(_strategies([args.steps], ()))
    for s in steps:
        if s not in reproduce_study.STUDY_NAMES:
            raise ValueError(f"steps must be among {', '.join(reproduce_study.STUDY_NAMES)}, got {s!r}")
    for study in ("table4", "matching_speed"):
        check_continuous_chunk(ctx, SIZES[profile_for(args.quick)][study]["beats"])
    ga = ga_config_from(args, quick=args.quick)
    start_jax(args)
    t0 = time.perf_counter()
    manifest = reproduce_study.run(ctx, seed=args.seed, profile=profile_for(args.quick), ga_config=ga, steps=steps,
                                   command=reproduce_command(args))
    write_report(ctx.out_dir, ctx.scene)
    print(f"reproduce: wrote {ctx.out_dir / 'REPORT.md'} and {ctx.out_dir / 'manifest.json'} "
          f"({time.perf_counter() - t0:.1f} s)", file=sys.stderr)
    return 0 if manifest["ok"] else 1


def cmd_report(args) -> int:
    out = Path(args.out)
    if not out.is_dir():
        raise ValueError(f"out must be a results folder, got {out} ({'a file' if out.exists() else 'missing'})")
    check_output_dir(out, "out")  # REPORT.md and figures/ are written into it
    path = write_report(out, None if args.scene is None else load_scene(args.scene))
    print(f"report: wrote {path}", file=sys.stderr)
    return 0


def reproduce_command(args) -> str:
    """The canonical command line of a reproduce run (from the parsed options)."""
    parts = ["deltasort", "reproduce"]
    if args.quick:
        parts.append("--quick")
    parts += ["--seed", str(args.seed), "--out", str(args.out)]
    if args.scene:
        parts += ["--scene", str(args.scene)]
    for flag in ("no_cache", "no_jax_cache"):
        if getattr(args, flag):
            parts.append("--" + flag.replace("_", "-"))
    if args.steps:
        parts += ["--steps", args.steps]
    for opt in ("pop_size", "generations", "chunk_size"):
        if getattr(args, opt, None) is not None:
            parts += ["--" + opt.replace("_", "-"), str(getattr(args, opt))]
    return " ".join(parts)


# ---------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("table2", help="Table 2: six strategies at 7 mm/s, 10-beat protocol and statistics",
                       description="Table 2 of the paper at 7 mm/s: the 10-beat protocol (table2_beats.csv, "
                                   "the paper's columns) and statistics over --beats single beats "
                                   "(table2_stats.csv): mean, SD, 95 % t-interval, gain over FS with a "
                                   "paired interval, planning time per beat and per step.")
    add_common(p)
    full = SIZES["full"]
    p.add_argument("--beats", type=int, default=full["table2"]["beats"],
                   help=f"single beats for the statistics (default {full['table2']['beats']})")
    p.add_argument("--protocol-beats", type=int, default=full["table2"]["protocol_beats"],
                   help=f"beats of the paper's protocol (default {full['table2']['protocol_beats']})")
    p.add_argument("--ges-beats", type=int, default=SIZES["full"]["table2"]["ges_beats"],
                   help="beats planned by the GA per GES strategy (the first of the sample; default "
                        f"{SIZES['full']['table2']['ges_beats']}; the GA takes ~0.11 s per beat batched on 2 idle "
                        "CPU cores)")
    p.add_argument("--speed", type=float, default=7.0, help="belt speed, mm/s (default 7)")
    p.add_argument("--strategies", nargs="+", default=None,
                   help=f"strategies (default {' '.join(TABLE2_STRATEGIES + TABLE2_EXTRA)})")
    add_ga(p)
    p.set_defaults(func=cmd_table2)

    p = sub.add_parser("table3", help="Table 3: mean beat time, SD and belt travel at 6-8.5 mm/s",
                       description="Table 3: single-beat mean, SD, 95 % interval and belt travel per beat "
                                   "(speed x beat time) at each speed, one vmapped program over speeds x "
                                   "layouts per policy (table3.csv, table3_trend.csv).")
    add_common(p)
    p.add_argument("--beats", type=int, default=full["table3"]["beats"],
                   help=f"single beats per speed (default {full['table3']['beats']})")
    p.add_argument("--speeds", type=float, nargs="+", default=list(TABLE3_SPEEDS),
                   help="belt speeds, mm/s (default 6 6.5 7 7.5 8 8.5)")
    p.add_argument("--strategies", nargs="+", default=None,
                   help=f"strategies (default {' '.join(TABLE3_STRATEGIES)})")
    p.set_defaults(func=cmd_table3)

    p = sub.add_parser("table4", help="Table 4: 50-beat continuous runs, success rates and total times",
                       description="Table 4: continuous runs of --beats beats over --seeds random streams "
                                   "at each speed: success rate (no missed item; the paper's slashes) and "
                                   "total time over the successful streams (table4.csv, table4_runs.csv).")
    add_common(p)
    p.add_argument("--seeds", type=int, default=full["table4"]["seeds"],
                   help=f"random streams per speed (default {full['table4']['seeds']})")
    p.add_argument("--beats", type=int, default=full["table4"]["beats"],
                   help=f"beats per run (default {full['table4']['beats']})")
    p.add_argument("--speeds", type=float, nargs="+", default=list(TABLE4_SPEEDS),
                   help="belt speeds, mm/s (default 6.5 7 7.14 7.41 7.5 7.72 8 8.5)")
    p.add_argument("--strategies", nargs="+", default=None,
                   help=f"strategies (default {' '.join(TABLE4_STRATEGIES)})")
    add_stream_args(p)
    add_vision_arg(p)
    p.set_defaults(func=cmd_table4)

    p = sub.add_parser("matching-speed", help="largest belt speed with no miss, per stream (bisection)",
                       description="Matching speed: for every stream and strategy the largest belt speed "
                                   "with no miss over --beats beats, by a fixed-step bisection vmapped "
                                   "over all streams; a grid check of monotonicity on --grid-seeds "
                                   "streams; the paper's estimate L_beat / BT beside it.")
    add_common(p)
    ms = full["matching_speed"]
    p.add_argument("--seeds", type=int, default=ms["seeds"], help=f"random streams (default {ms['seeds']})")
    p.add_argument("--beats", type=int, default=ms["beats"], help=f"beats per run (default {ms['beats']})")
    p.add_argument("--bracket", type=float, nargs=2, default=[4.0, 12.0], metavar=("LO", "HI"),
                   help="bisection bracket, mm/s (default 4 12)")
    p.add_argument("--iters", type=int, default=ms["iters"],
                   help="bisection steps (default 10: tolerance (HI - LO) / 2^10 = 0.008 mm/s)")
    p.add_argument("--grid-seeds", type=int, default=ms["grid_seeds"],
                   help=f"streams checked on a speed grid for monotonicity (default {ms['grid_seeds']})")
    p.add_argument("--grid-step", type=float, default=ms["grid_step"],
                   help=f"grid step, mm/s (default {ms['grid_step']:g})")
    p.add_argument("--bt-beats", type=int, default=ms["bt_beats"],
                   help=f"single beats for BT at 7 mm/s in L_beat / BT (default {ms['bt_beats']})")
    p.add_argument("--strategies", nargs="+", default=None,
                   help=f"strategies (default {' '.join(MATCHING_STRATEGIES)})")
    add_stream_args(p)
    add_vision_arg(p)
    p.set_defaults(func=cmd_matching_speed)

    p = sub.add_parser("reproduce", help="every experiment, then REPORT.md and manifest.json",
                       description="Run the studies of studies/reproduce.STUDIES (table2, table3, table4, "
                                   "matching-speed, the lambda search, optimal bounds, calibration search "
                                   "and the figures' data, the front end, the look-ahead planners, the line of "
                                   "robots) into --out, then write REPORT.md (every paper "
                                   "number beside ours), the figures and manifest.json. Full: about 14 min "
                                   "on 2 cores; --quick: small samples, under 90 s.")
    add_common(p)
    p.add_argument("--quick", action="store_true",
                   help="small samples (128 beats, 16 streams, GA pop 20 x 20 generations)")
    p.add_argument("--steps", default=None,
                   help="comma-separated studies to run (default all: "
                        f"{','.join(reproduce_study.STUDY_NAMES)}); the report renders what is in --out")
    add_ga(p)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("report", help="render REPORT.md and the figures from a results folder",
                       description="Render REPORT.md and figures/*.png from the CSV/JSON files that the "
                                   "studies wrote into --out (nothing is recomputed).")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"results folder (default {DEFAULT_OUT}/)")
    p.add_argument("--scene", default=None,
                   help="TOML scene file or preset name (default: the scene in --out/manifest.json)")
    p.set_defaults(func=cmd_report)
