"""Kinematics subcommands: ``trajectory``, ``workspace``, ``joint-report``.

* ``deltasort trajectory --events E.csv --out T.csv [--dt 0.001] [--mode single|continuous]
  [--figure F.png --beat 0 --slot 3]`` -- joint-space trajectory of every move of an event
  log (``docs/formats.md#joint-trajectories``), its peak joint speeds/accelerations against the scene's
  limits, and optionally a figure of one slot's two moves.
* ``deltasort workspace [--json] [--grid 41] [--figure F.png]`` -- reachability and
  conditioning of the workspace at the working height and at the bow top.
* ``deltasort joint-report [--events E.csv | --beats 1000 --policy greedy ...] [--json]``
  -- per-move peak joint speed and acceleration over a run or over random single beats,
  flagging every move over the scene's joint limits.
"""

from __future__ import annotations

import time

import jax
import numpy as np

from ..engine.policies import check_policy, standalone_policies
from ..engine.simulate import check_run_size
from ..files import atomic_write_csv, check_figure_file, check_output_file, json_text
from ..model.scene import ORDERS, check_order, load_scene
from ..report.kinematics import slot_figure, workspace_figure
from ..robot.kinematics import workspace_report
from ..robot.trajectory import (
    MODES,
    events_peaks,
    limit_report,
    moves_from_events,
    random_beats_peaks,
    read_events_csv,
    sample_moves,
    write_trajectory_csv,
)
from ..runtime.sweeps import SEED_LIMIT, check_seed
from .core import add_scene_args


def _x64(args) -> None:
    if getattr(args, "x64", False):
        jax.config.update("jax_enable_x64", True)


def _check_mode(mode: str) -> None:
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")


def _check_points(points: int) -> None:
    if not 2 <= points <= 4096:
        raise ValueError(f"points must be in [2, 4096], got {points}")


def _check_top(top: int) -> None:
    if top < 0:
        raise ValueError(f"top must be >= 0, got {top}")


def _print_json(obj) -> None:
    print(json_text(obj, default=_json_default))


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON serialisable: {type(x)}")


def _summary_line(rep: dict) -> str:
    v, a = rep["limits"]["max_joint_speed_rad_s"], rep["limits"]["max_joint_accel_rad_s2"]
    return (f"{rep['moves']} moves: peak joint speed {max(rep['peak_joint_speed_rad_s']):.2f} rad/s "
            f"(limit {v:g}), peak joint acceleration {max(rep['peak_joint_accel_rad_s2']):.1f} rad/s^2 "
            f"(limit {a:g}); over the speed limit: {rep['moves_over_speed_limit']}, over the acceleration "
            f"limit: {rep['moves_over_accel_limit']}, unreachable: {rep['moves_unreachable']}")


# ---------------------------------------------------------------------------------
def cmd_trajectory(args) -> int:
    _x64(args)
    scene = load_scene(args.scene)
    _check_mode(args.mode)
    _check_points(args.points)
    if not (np.isfinite(args.dt) and 1e-6 <= args.dt <= 1.0):
        raise ValueError(f"dt must be in [1e-6, 1] s, got {args.dt}")
    _check_top(args.top)
    if args.figure and (args.beat is None or args.slot is None):
        raise ValueError("--figure needs --beat and --slot (the slot whose two moves are drawn)")
    inputs = (("--events", args.events), ("--scene", args.scene))
    check_output_file(args.out, "--out", inputs)
    check_figure_file(args.figure, "--figure", (*inputs, ("--out", args.out)))
    t0 = time.perf_counter()
    moves = moves_from_events(read_events_csv(args.events), scene, args.mode)
    if args.figure and not np.any((moves.beat == args.beat) & (moves.slot == args.slot)):
        raise ValueError(f"--beat {args.beat} --slot {args.slot}: no such picked slot in {args.events}")
    df = sample_moves(moves, scene, args.dt)
    write_trajectory_csv(args.out, df)
    peaks = events_peaks(moves, scene, args.points)
    rep, flagged = limit_report(peaks, np.ones(len(moves.kind), bool), moves.beat, moves.slot,
                                moves.kind, scene, top=args.top)
    if args.figure:
        slot_figure(df, scene, args.beat, args.slot, args.figure)
    out = {"events": str(args.events), "out": str(args.out), "mode": args.mode, "dt_s": args.dt,
           "samples": len(df), "points_per_move_for_peaks": 5 * max(2, args.points // 5), **rep,
           "figure": args.figure, "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        _print_json(out)
    else:
        print(f"trajectory: {len(df)} samples of {len(moves.kind)} moves -> {args.out}"
              + (f"; figure -> {args.figure}" if args.figure else ""))
        print(_summary_line(rep))
    return 0


# ---------------------------------------------------------------------------------
def cmd_workspace(args) -> int:
    _x64(args)
    scene = load_scene(args.scene, reachable=False)  # this command shows where the robot does not reach
    if not 2 <= args.grid <= 1001:
        raise ValueError(f"grid must be in [2, 1001], got {args.grid}")
    if not args.cond_singular > 1:
        raise ValueError(f"cond-singular must be > 1, got {args.cond_singular}")
    check_figure_file(args.figure, "--figure", (("--scene", args.scene),))
    rep = workspace_report(scene, args.grid, args.cond_singular)
    if args.figure:
        workspace_figure(scene, args.grid, args.cond_singular, args.figure)
        rep["figure"] = args.figure
    if args.json:
        _print_json(rep)
    else:
        for name in ("work_plane", "band", "bow_top"):
            r = rep[name]
            extra = ""
            if r.get("cond_max") is not None:
                extra = (f", theta in [{np.degrees(r['theta_min_rad']):.1f}, {np.degrees(r['theta_max_rad']):.1f}]"
                         f" deg, condition number in [{r['cond_min']:.2f}, {r['cond_max']:.2f}], speed "
                         f"amplification in [{r['amplification_min']:.2f}, {r['amplification_max']:.2f}]")
            print(f"{name:10s} reachable {100 * r['reachable_fraction']:.1f} % of the "
                  f"{args.grid}x{args.grid} grid, usable {100 * r['usable_fraction']:.1f} %{extra}")
        fz = rep["fully_reachable_work_z"]
        print(f"work_z_mm = {rep['work_z_mm']}, bow top z = {rep['bow_top_z_mm']}; the whole band is "
              f"reachable for work_z in [{fz['z_min_mm']}, {fz['z_max_mm']}] mm, best {fz['best_z_mm']} mm")
    return 0


# ---------------------------------------------------------------------------------
def cmd_joint_report(args) -> int:
    _x64(args)
    scene = load_scene(args.scene)
    _check_points(args.points)
    _check_top(args.top)
    check_seed(args.seed)
    check_output_file(args.flagged, "--flagged", (("--events", args.events), ("--scene", args.scene)))
    t0 = time.perf_counter()
    if args.events:
        _check_mode(args.mode)
        moves = moves_from_events(read_events_csv(args.events), scene, args.mode)
        peaks = events_peaks(moves, scene, args.points)
        rep, flagged = limit_report(peaks, np.ones(len(moves.kind), bool), moves.beat, moves.slot,
                                    moves.kind, scene, top=args.top)
        head = {"source": "events", "events": str(args.events), "mode": args.mode}
    else:
        check_policy(args.policy, standalone_policies())
        check_order(args.order)
        if args.beats < 1:
            raise ValueError(f"beats must be >= 1, got {args.beats}")
        check_run_size(args.beats, scene)
        if args.chunk < 1:
            raise ValueError(f"chunk must be >= 1, got {args.chunk}")
        speed = scene.belt_speed_mm_s if args.speed is None else args.speed
        peaks, valid, meta = random_beats_peaks(scene, args.beats, args.policy, args.order, speed,
                                                args.seed, args.points, chunk_size=args.chunk)
        rep, flagged = limit_report(peaks, valid, meta["beat"], meta["slot"], meta["kind"], scene,
                                    top=args.top)
        head = {"source": "random single beats", "beats": args.beats, "policy": args.policy,
                "order": args.order, "belt_speed_mm_s": speed, "seed": args.seed}
    wall = time.perf_counter() - t0
    if args.flagged:
        atomic_write_csv(args.flagged, flagged, float_format="%.9g")
    out = {**head, "work_z_mm": scene.work_z_mm, "points_per_move": 5 * max(2, args.points // 5),
           **rep, "flagged_csv": args.flagged, "wall_s": round(wall, 3)}
    if args.json:
        _print_json(out)
    else:
        print(_summary_line(rep) + (f"; flagged moves -> {args.flagged}" if args.flagged else ""))
    return 0


# ---------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("trajectory", help="joint-space trajectory of an event log (docs/formats.md#joint-trajectories)")
    add_scene_args(p)
    p.add_argument("--events", required=True, help="event log CSV of `deltasort simulate --events`")
    p.add_argument("--out", required=True, help="trajectory CSV to write")
    p.add_argument("--dt", type=float, default=0.001, help="sampling step, s (default 0.001)")
    p.add_argument("--mode", default="single",
                   help="mode the log was simulated in: single (every beat starts at start_xy_mm) or "
                        "continuous (a beat starts where the previous one ended)")
    p.add_argument("--figure", default=None, help="write a figure (PNG) of one slot's pick and place moves")
    p.add_argument("--beat", type=int, default=None, help="beat of the figure's slot")
    p.add_argument("--slot", type=int, default=None, help="slot of the figure")
    p.add_argument("--points", type=int, default=64, help="samples per move for the peak report (default 64)")
    p.add_argument("--top", type=int, default=10, help="worst moves listed in --json (default 10)")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_trajectory)

    p = sub.add_parser("workspace", help="reachability of the workspace at the working height and bow top")
    add_scene_args(p)
    p.add_argument("--grid", type=int, default=41, help="grid points per side (default 41)")
    p.add_argument("--cond-singular", type=float, default=100.0,
                   help="condition number above which a point counts as near-singular (default 100)")
    p.add_argument("--figure", default=None, help="write a condition-number map (PNG)")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_workspace)

    p = sub.add_parser("joint-report",
                       help="peak joint speed/acceleration per move over a run or random beats; flags moves "
                            "over the joint limits")
    add_scene_args(p)
    p.add_argument("--events", default=None, help="report on this event log (else on random single beats)")
    p.add_argument("--mode", default="single", help="mode of --events: single or continuous")
    p.add_argument("--beats", type=int, default=1000, help="random single beats (default 1000)")
    p.add_argument("--policy", default="greedy", help=f"one of {', '.join(standalone_policies())}")
    p.add_argument("--order", default="bottom_to_top", help=f"placement order: {', '.join(ORDERS)}")
    p.add_argument("--speed", type=float, default=None, help="belt speed, mm/s (default: scene's)")
    p.add_argument("--seed", type=int, default=0, help=f"seed of the random beats, in [0, {SEED_LIMIT})")
    p.add_argument("--points", type=int, default=64, help="samples per move (default 64)")
    p.add_argument("--chunk", type=int, default=32, help="beats per jitted chunk (default 32)")
    p.add_argument("--top", type=int, default=10, help="worst moves listed (default 10)")
    p.add_argument("--flagged", default=None, help="write every flagged move to this CSV")
    p.add_argument("--x64", action="store_true", help="compute in float64 (default float32)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_joint_report)

