"""The ``line`` command: several robots on one belt (``docs/line.md``, INTERFACES.md section 11)."""

from __future__ import annotations

import time

import jax
import numpy as np

from ..engine.events import write_events_csv
from ..engine.frontend import check_vision
from ..engine.line import SCOPES, SHARING_RULES
from ..engine.simulate import check_layout, check_run_size
from ..engine.streams import check_stream
from ..files import check_output_file, json_text
from ..model.layouts import random_beats, read_layout_csv
from ..model.scene import load_scene, make_params
from ..planners.lookahead import LINE_PLANNERS, line_decider
from ..runtime.frontend import PAPER_STREAM, stream_layouts_for_seeds
from ..runtime.line import line_matching_speed_auto, line_summary, line_tables, make_line, run_line_events
from ..runtime.sweeps import check_seed
from .args import add_lookahead_args, add_stream_args, add_vision_arg, stream_spec
from .core import add_scene_args, planner_config, warn_lines

DEFAULT_BEATS = 50
MATCH_ITERS = 14


def line_config_from_args(args, scene, stream_kind: str):
    """The :class:`LineConfig` of the command line over the scene file's ``[[robots]]``/``[line]``."""
    tables = line_tables(args.scene)
    pol_default = tables.pop("policies_default", None)
    ord_default = tables.pop("orders_default", None)
    robots = args.robots if args.robots is not None else tables.pop("robots", 1)
    tables.pop("robots", None)
    kw = dict(tables)
    if args.robots is not None and "base_x_mm" in kw and len(kw["base_x_mm"]) != robots:
        kw.pop("base_x_mm")  # --robots overrides the file's robot list
        pol_default = ord_default = None
    for flag, key in (("spacing_mm", "spacing_mm"), ("sharing", "sharing"), ("quota", "quota"),
                      ("lanes_y_mm", "lanes_y_mm"), ("scope", "scope"), ("box_change_s", "box_change_s")):
        value = getattr(args, flag)
        if value is not None:
            kw[key] = value
    if args.spacing_mm is not None:
        kw.pop("base_x_mm", None)
    if args.fallback:
        kw["fallback"] = True
    rule_given = any(getattr(args, f) is not None for f in ("sharing", "quota", "lanes_y_mm")) or args.fallback
    if kw.get("scope") is None and rule_given:
        kw["scope"] = "window"  # a sharing rule acts in the window scope only
    elif kw.get("scope") == "beat" and rule_given:
        raise ValueError("--sharing, --quota, --lanes-y-mm and --fallback act in the window scope; "
                         "drop --scope beat (in the beat scope a beat belongs to one box)")
    # the command line over the scene file's robots over the defaults
    policy, order = args.policy or "greedy", args.order or "bottom_to_top"
    policies = orders = None
    if pol_default and len(pol_default) == robots:
        policies = [args.policy or p or "greedy" for p in pol_default]
        orders = [args.order or o or "bottom_to_top" for o in ord_default]
    deciders = tuple((p, line_decider(p, planner_config(p, args, scene)))
                     for p in dict.fromkeys(policies or [policy]) if p in LINE_PLANNERS)
    return make_line(scene, robots, policy=policy, order=order, policies=policies, orders=orders,
                     stream_kind=stream_kind, deciders=deciders, **kw)


def cmd_line(args) -> int:
    scene = load_scene(args.scene)
    check_seed(args.seed)
    speed = scene.belt_speed_mm_s if args.speed is None else args.speed
    make_params(scene, args.order or "bottom_to_top", speed, args.lam)  # validate before any compilation
    spec = check_stream(stream_spec(args), scene, "continuous", speed)
    if args.layout and spec != PAPER_STREAM:
        raise ValueError("--stream draws random layouts; it cannot be combined with --layout")
    cfg = line_config_from_args(args, scene, spec.kind)
    if args.vision:
        if args.matching_speed:
            raise ValueError("--matching-speed takes the true positions; run it without --vision")
        warn_lines(check_vision(scene, spec, speed))
    if args.beats is not None and args.beats < 1:
        raise ValueError(f"--beats must be >= 1, got {args.beats}")
    check_output_file(args.events, "--events", inputs=(("--scene", args.scene), ("--layout", args.layout)))
    n_beats = args.beats or DEFAULT_BEATS
    check_run_size(n_beats, scene)

    def layouts_at(speeds):
        speeds = np.atleast_1d(np.asarray(speeds, np.float64))
        if args.layout:
            return np.repeat(layout[None], speeds.size, axis=0)
        if spec == PAPER_STREAM:
            one = np.asarray(random_beats(jax.random.PRNGKey(args.seed), scene, n_beats, stream=True))
            return np.repeat(one[None], speeds.size, axis=0)
        return stream_layouts_for_seeds(np.full(speeds.size, args.seed), scene, n_beats, spec, True,
                                        np.float32, speeds)

    layout = None
    if args.layout:
        layout = read_layout_csv(args.layout, scene)
        if args.beats is not None:
            layout = layout[: args.beats]
        layout = check_layout(layout, scene, "continuous")
    else:
        layout = layouts_at([speed])[0]
    t0 = time.perf_counter()
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    df = run_line_events(scene, cfg, layout, speed, lam=args.lam, dtype=dtype, vision=args.vision, seed=args.seed)
    wall = time.perf_counter() - t0
    if args.events:
        write_events_csv(args.events, df)
    summary = line_summary(scene, cfg, df)
    summary.update(belt_speed_mm_s=speed, stream=spec.label(), wall_s=round(wall, 3))
    if args.vision:
        summary.update(vision=True, pick_failed=int((df["status"] == "pick_failed").sum()),
                       phantom=int((df["status"] == "phantom").sum()))
    if args.matching_speed:
        res = line_matching_speed_auto(scene, cfg, layouts_at, 1, lam=args.lam, iters=MATCH_ITERS)
        v = res["matching_speed_mm_s"][0]
        summary["matching_speed_mm_s"] = None if not np.isfinite(v) else round(float(v), 4)
        summary["matching_speed_status"] = str(res["status"][0])
    if args.json:
        print(json_text(summary))
    else:
        per = ", ".join(f"r{r}: {n}" for r, n in enumerate(summary["picked_per_robot"]))
        print(f"line {cfg.label()} at {speed} mm/s: {summary['items']} items, picked {summary['picked']} ({per}), "
              f"missed {summary['missed']}, total {summary['total_time_s']:.2f} s, "
              f"{summary['throughput_items_per_min']:.1f} items/min"
              + (f", matching speed {summary['matching_speed_mm_s']} mm/s" if args.matching_speed else "")
              + (f"; events -> {args.events}" if args.events else ""))
    return 0


def register(sub) -> None:
    p = sub.add_parser("line", help="several robots on one belt, sharing the items by a rule (docs/line.md)")
    add_scene_args(p)
    p.add_argument("--robots", type=int, default=None, help="K robots (default: the scene's [[robots]] or 1)")
    p.add_argument("--spacing-mm", type=float, default=None,
                   help="robot r at base_x = -r D (default: the workspace length x_max - x_min)")
    p.add_argument("--sharing", default=None, help=f"work-sharing rule: {', '.join(SHARING_RULES)} (default free)")
    p.add_argument("--fallback", action="store_true", help="every_nth: an item its robot cannot take passes downstream")
    p.add_argument("--quota", type=float, nargs="+", default=None, help="quota: K shares summing to 1")
    p.add_argument("--lanes-y-mm", type=float, nargs="+", default=None, help="lanes: K - 1 increasing y boundaries")
    p.add_argument("--scope", default=None,
                   help=f"{' or '.join(SCOPES)}: which items a box may take (default beat for the paper stream, "
                        "window for the others)")
    p.add_argument("--box-change-s", type=float, default=None, help="time between a robot's boxes, s (default 0)")
    p.add_argument("--policy", default=None,
                   help="every robot's policy (default: the scene's [[robots]] or greedy), or a look-ahead planner (dp, rollout, beam; window scope)")
    add_lookahead_args(p, unit="box")
    p.add_argument("--order", default=None,
                   help="every robot's placement order (default: the scene's [[robots]] or bottom_to_top)")
    p.add_argument("--speed", type=float, default=None, help="belt speed, mm/s (default: scene's)")
    p.add_argument("--lambda", dest="lam", type=float, default=None, help="cost weight (default: scene's)")
    p.add_argument("--beats", type=int, default=None, help=f"beats of the stream (default {DEFAULT_BEATS})")
    p.add_argument("--seed", type=int, default=0, help="random stream seed (default 0)")
    add_stream_args(p)
    add_vision_arg(p)
    p.add_argument("--layout", default=None, help="run a given stream (layout CSV, global frame)")
    p.add_argument("--events", default=None, help="write the event log CSV (with a robot column)")
    p.add_argument("--matching-speed", action="store_true",
                   help="also find the largest belt speed with no lost item (bisection)")
    p.add_argument("--json", action="store_true", help="print JSON (INTERFACES.md section 11)")
    p.set_defaults(func=cmd_line)
