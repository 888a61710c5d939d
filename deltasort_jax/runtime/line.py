"""Running a line of robots (``docs/line.md``): the validated configuration, batched runs
through :func:`deltasort_jax.runtime.parallel.batch_apply`, summaries, the event log and the
line's matching speed.

The physics and the decisions are :mod:`deltasort_jax.engine.line`'s; this module turns a
:class:`LineConfig` and a batch of streams into its inputs (the window scope's x-sorted
items, the rule's owners, the static buffer sizes) and its outputs into numbers.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import tomllib

from ..engine.events import _STEP_STATUS, EVENT_COLUMNS, events_frame, sensed_events_frame
from ..engine.frontend import CAUSES
from ..engine.line import (
    MAX_ROBOTS,
    SCOPES,
    SHARING_RULES,
    LineParams,
    LineSpec,
    buffer_ladder,
    default_pick_cycle_s,
    item_owners,
    simulate_line_beats,
    simulate_line_window,
    track_owners,
    vision_line_run,
    window_items_needed,
)
from ..engine.policies import check_policy, standalone_policies
from ..engine.simulate import EMPTY
from ..engine.vision import vision_params, vision_sizes
from ..model.scene import Scene, check_order, make_params
from .frontend import camera_keys
from .parallel import batch_apply

LINE_COLUMNS = (*EVENT_COLUMNS[:2], "robot", *EVENT_COLUMNS[2:])


@dataclasses.dataclass(frozen=True)
class LineConfig:
    """A line of K robots (host side, validated by :func:`make_line`).

    Fields:
        robots: K >= 1.
        base_x_mm: (K,) robot r's shift along the belt (robot 0 most upstream: decreasing).
        sharing: one of :data:`deltasort_jax.engine.line.SHARING_RULES`.
        fallback: ``every_nth``: an item its owner can no longer take passes downstream.
        quota: ``quota`` shares (K, summing to 1).
        lanes_y_mm: ``lanes`` boundaries (K - 1, increasing, inside the item band).
        scope: ``beat`` or ``window``.
        policies, orders: per robot.
        box_change_s: time between boxes, s.
        pick_cycle_s: ``let_pass``'s cycle estimate (None: the scene's default).
        allow_overlap: windows may overlap (a taken item is gone for the others).
        deciders: ``(planner name, hook)`` for robots whose policy is a look-ahead planner
            (window scope; :func:`deltasort_jax.planners.lookahead.line_decider`).
        lookahead_mm: how far upstream of its window a planner robot sees, mm.
    """

    robots: int = 1
    base_x_mm: tuple[float, ...] = (0.0,)
    sharing: str = "free"
    fallback: bool = False
    quota: tuple[float, ...] | None = None
    lanes_y_mm: tuple[float, ...] | None = None
    scope: str = "beat"
    policies: tuple[str, ...] = ("greedy",)
    orders: tuple[str, ...] = ("bottom_to_top",)
    box_change_s: float = 0.0
    pick_cycle_s: float | None = None
    allow_overlap: bool = False
    deciders: tuple = ()
    lookahead_mm: float = 0.0

    @property
    def sharing_applies(self) -> bool:
        """Sharing rules act in the window scope only (a beat belongs to one box)."""
        return self.scope == "window"

    def label(self) -> str:
        rule = self.sharing + ("+fallback" if self.fallback and self.sharing == "every_nth" else "")
        return f"K={self.robots} {self.scope}" + (f" {rule}" if self.sharing_applies else "")


def _floats(name: str, values, n: int | None = None) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a list of numbers, got {values!r}") from exc
    if n is not None and len(out) != n:
        raise ValueError(f"{name} must have {n} entries (one per robot{' boundary' if 'lanes' in name else ''}), "
                         f"got {len(out)}")
    if not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name} must be finite numbers, got {values!r}")
    return out


def make_line(scene: Scene, robots: int = 1, *, spacing_mm: float | None = None, base_x_mm=None,
              sharing: str = "free", fallback: bool = False, quota=None, lanes_y_mm=None,
              scope: str | None = None, policy: str = "greedy", order: str = "bottom_to_top",
              policies=None, orders=None, box_change_s: float = 0.0, pick_cycle_s: float | None = None,
              allow_overlap: bool = False, stream_kind: str = "paper", deciders=(),
              lookahead_mm: float | None = None) -> LineConfig:
    """A validated :class:`LineConfig` (every error names the flag and the allowed range).

    Robot r sits at ``base_x_mm[r]``, or at ``-r * spacing_mm`` (default spacing: the
    workspace length ``x_max - x_min``). ``scope`` defaults to ``beat`` for the paper
    stream and ``window`` for the others.
    """
    if isinstance(robots, bool) or not isinstance(robots, (int, np.integer)) or not 1 <= robots <= MAX_ROBOTS:
        raise ValueError(f"--robots must be an integer in [1, {MAX_ROBOTS}], got {robots!r}")
    robots = int(robots)
    length = scene.x_max_mm - scene.x_min_mm
    if base_x_mm is None:
        d = length if spacing_mm is None else float(spacing_mm)
        if not math.isfinite(d) or d <= 0:
            raise ValueError(f"--spacing-mm must be a positive number, got {spacing_mm!r}")
        base = tuple(-r * d for r in range(robots))
    else:
        base = _floats("base_x_mm", base_x_mm, robots)
    gaps = [base[r] - base[r + 1] for r in range(robots - 1)]
    if any(g <= 0 for g in gaps):
        raise ValueError(f"base_x_mm must decrease from robot 0 (most upstream) downstream, got {list(base)}")
    if not allow_overlap and any(g < length - 1e-9 for g in gaps):
        raise ValueError(f"--spacing-mm (robot spacing {min(gaps):g} mm) must be >= the workspace length "
                         f"{length:g} mm (x_max_mm - x_min_mm) unless the scene's [line] allow_overlap = true")
    if sharing not in SHARING_RULES:
        raise ValueError(f"--sharing must be one of {', '.join(SHARING_RULES)}, got {sharing!r}")
    for name, flag in (("fallback", fallback), ("allow_overlap", allow_overlap)):
        if not isinstance(flag, (bool, np.bool_)):
            raise ValueError(f"{name} must be true or false, got {flag!r}")
    if fallback and sharing != "every_nth":
        raise ValueError(f"--fallback applies to --sharing every_nth only, got --sharing {sharing}")
    passes_on = sharing in ("quota", "let_pass") or (sharing == "every_nth" and fallback)
    if allow_overlap and passes_on and robots > 1:
        raise ValueError(f"allow_overlap = true does not work with --sharing {sharing}"
                         f"{' --fallback' if fallback else ''}: these rules pass an item downstream once it has "
                         "left its robot's window, which overlapping windows do not mean")
    if scope is None:
        scope = "beat" if stream_kind == "paper" else "window"
    if scope not in SCOPES:
        raise ValueError(f"--scope must be one of {', '.join(SCOPES)}, got {scope!r}")
    q = None
    if sharing == "quota":
        if quota is None:
            raise ValueError(f"--sharing quota needs --quota with {robots} shares summing to 1")
        q = _floats("--quota", quota, robots)
        if any(v < 0 for v in q):
            raise ValueError(f"--quota shares must be >= 0, got {list(q)}")
        if abs(sum(q) - 1.0) > 1e-6:
            raise ValueError(f"--quota shares must sum to 1 (within 1e-6), got {sum(q):.9g}")
    elif quota is not None:
        raise ValueError(f"--quota applies to --sharing quota only, got --sharing {sharing}")
    lanes = None
    if sharing == "lanes":
        if lanes_y_mm is None:
            raise ValueError(f"--sharing lanes needs --lanes-y-mm with {robots - 1} increasing boundaries")
        lanes = _floats("--lanes-y-mm", lanes_y_mm, robots - 1)
        if any(b >= a_next for b, a_next in zip(lanes, lanes[1:], strict=False)):
            raise ValueError(f"--lanes-y-mm must be strictly increasing (lanes may not overlap), got {list(lanes)}")
        lo, hi = scene.belt_y_min_mm, scene.belt_y_max_mm
        if lanes and (lanes[0] <= lo or lanes[-1] >= hi):
            raise ValueError(f"--lanes-y-mm must lie inside the item band ({lo:g}, {hi:g}) mm, or a lane would be "
                             f"empty and part of the band uncovered, got {list(lanes)}")
    elif lanes_y_mm is not None:
        raise ValueError(f"--lanes-y-mm applies to --sharing lanes only, got --sharing {sharing}")
    pols = tuple(policies) if policies is not None else (policy,) * robots
    ords = tuple(orders) if orders is not None else (order,) * robots
    if len(pols) != robots or len(ords) != robots:
        raise ValueError(f"[[robots]] must have {robots} entries (one per robot), got {len(pols)}")
    planners = dict(deciders)
    for p in pols:
        if p in planners:
            if scope != "window":
                raise ValueError(f"--policy {p} (a look-ahead planner) runs in the window scope: add --scope window")
        else:
            check_policy(p, line_policies() + tuple(planners))
    for o in ords:
        check_order(o)
    if not math.isfinite(box_change_s) or box_change_s < 0:
        raise ValueError(f"--box-change-s (box_change_s) must be a number >= 0 s, got {box_change_s!r}")
    if pick_cycle_s is not None and (not math.isfinite(pick_cycle_s) or pick_cycle_s <= 0):
        raise ValueError(f"pick_cycle_s ([line] table) must be a number > 0 s, got {pick_cycle_s!r}")
    return LineConfig(robots=robots, base_x_mm=base, sharing=sharing, fallback=bool(fallback), quota=q,
                      lanes_y_mm=lanes, scope=scope, policies=pols, orders=ords, box_change_s=float(box_change_s),
                      pick_cycle_s=pick_cycle_s, allow_overlap=bool(allow_overlap), deciders=tuple(deciders),
                      lookahead_mm=float(scene.lookahead_mm if lookahead_mm is None else lookahead_mm))


def line_policies() -> tuple[str, ...]:
    """Policies a robot of a line may use: the registered step policies that need no plan."""
    return standalone_policies()


def line_tables(path: str | Path | None) -> dict[str, Any]:
    """The ``[[robots]]`` and ``[line]`` tables of a scene TOML file as :func:`make_line`
    keywords (empty for a preset or no file)."""
    if path is None or not Path(path).is_file():
        return {}
    with open(path, "rb") as fh:
        data = tomllib.load(fh)
    out: dict[str, Any] = {}
    line = data.get("line", {})
    if not isinstance(line, dict):
        raise ValueError(f"scene file {path}: [line] must be a table")
    known = {"sharing", "fallback", "quota", "lanes_y_mm", "scope", "box_change_s", "pick_cycle_s",
             "allow_overlap", "spacing_mm"}
    for key, value in line.items():
        if key not in known:
            raise ValueError(f"scene file {path}: unknown [line] key {key!r} (allowed: {', '.join(sorted(known))})")
        out[key] = value
    robots = data.get("robots")
    if robots is not None:
        if not isinstance(robots, list) or not robots or not all(isinstance(r, dict) for r in robots):
            raise ValueError(f"scene file {path}: [[robots]] must be an array of tables")
        for r in robots:
            bad = set(r) - {"base_x_mm", "order", "policy"}
            if bad:
                raise ValueError(f"scene file {path}: unknown [[robots]] key {sorted(bad)[0]!r} "
                                 "(allowed: base_x_mm, order, policy)")
        out["robots"] = len(robots)
        if all("base_x_mm" in r for r in robots):
            out["base_x_mm"] = [r["base_x_mm"] for r in robots]
        elif any("base_x_mm" in r for r in robots):
            raise ValueError(f"scene file {path}: give base_x_mm for every robot of [[robots]] or for none")
        out["policies_default"] = [r.get("policy") for r in robots]
        out["orders_default"] = [r.get("order") for r in robots]
    return out


# ---------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------
def _slots(scene: Scene, cfg: LineConfig, dtype) -> np.ndarray:
    return np.stack([np.asarray(make_params(scene, o, dtype=np.float64).slots_mm, dtype) for o in cfg.orders])


def line_params(scene: Scene, cfg: LineConfig, owner=None, dtype=np.float32) -> LineParams:
    """Traced :class:`LineParams` of a configuration (``owner`` (T,) or (B, T) for the window scope)."""
    cycle = default_pick_cycle_s(scene) if cfg.pick_cycle_s is None else cfg.pick_cycle_s
    return LineParams(
        base_x_mm=np.asarray(cfg.base_x_mm, dtype), slots_mm=_slots(scene, cfg, dtype),
        box_change_s=np.asarray(cfg.box_change_s, dtype),
        pick_cycle_s=np.asarray(cycle, dtype), owner=owner, lookahead_mm=np.asarray(cfg.lookahead_mm, dtype))


def sorted_stream(layouts) -> tuple[np.ndarray, np.ndarray]:
    """Flatten (B, nb, N, 2) layouts to x-sorted streams (B, T, 2) and the permutation
    (B, T) from sorted position to the layout's item id ``beat * N + j``."""
    lay = np.asarray(layouts)
    b = lay.shape[0]
    flat = lay.reshape(b, -1, 2)
    perm = np.argsort(flat[..., 0], axis=1, kind="stable")
    return np.take_along_axis(flat, perm[..., None], axis=1), perm.astype(np.int32)


def line_spec(scene: Scene, cfg: LineConfig, items_sorted=None, window_items: int | None = None) -> LineSpec:
    """The static :class:`LineSpec`. ``window_items`` None: the most items any window of the
    streams (B, T, 2) can hold (exact, :func:`window_items_needed`); buffer sizes are on a
    short ladder so that streams of a similar density share one program."""
    w = wa = 32
    if cfg.scope == "window" and items_sorted is not None:
        # a planner robot also sees lookahead_mm upstream of its window
        length = scene.x_max_mm - scene.x_min_mm + (cfg.lookahead_mm if cfg.deciders else 0.0)
        xs = np.asarray(items_sorted)[..., 0]
        need = buffer_ladder(max(window_items_needed(x, length) for x in xs) + 1)
        w = need if window_items is None else min(window_items, need)
        if cfg.sharing == "let_pass" and cfg.robots > 1:
            span = max(cfg.base_x_mm[r] - cfg.base_x_mm[r + 1] for r in range(cfg.robots - 1)) + length
            wa = buffer_ladder(max(window_items_needed(x, span) for x in xs) + 1)
    return LineSpec(robots=cfg.robots, scope=cfg.scope, sharing=cfg.sharing, fallback=cfg.fallback,
                    policies=cfg.policies, window_items=w, ahead_items=wa, deciders=cfg.deciders)


# ---------------------------------------------------------------------------------
# batched runs: summaries
# ---------------------------------------------------------------------------------
@functools.cache
def _summary_kernel(spec: LineSpec) -> Callable:
    k = spec.robots

    def beats_fn(layout, v, params, lp):
        res = simulate_line_beats(layout, params._replace(belt_speed_mm_s=v), lp, spec)
        r = res.result
        filled = (r.events.item >= 0).sum(axis=1)
        busy = jnp.nansum(r.events.t_place + params.place_dwell_s - r.events.t_start, axis=1)
        onehot = res.robot[:, None] == jnp.arange(k)
        lost = jnp.where(jnp.isfinite(r.lost_t), r.lost_t, 0.0)
        return {"picked_per_robot": (onehot * filled[:, None]).sum(0), "busy_s": (onehot * busy[:, None]).sum(0),
                "missed": r.misses.sum(), "total_time_s": jnp.maximum(r.t_end_s.max(), lost.max()),
                "overflow": jnp.zeros((), bool), "capped": jnp.zeros((), bool)}

    def window_fn(items, owner, v, params, lp):
        res = simulate_line_window(items, params._replace(belt_speed_mm_s=v), lp._replace(owner=owner), spec)
        onehot = res.robot[:, None] == jnp.arange(k)
        lost = jnp.isfinite(res.lost_t)
        return {"picked_per_robot": onehot.sum(0), "busy_s": res.busy_s, "missed": lost.sum(),
                "total_time_s": jnp.maximum(res.t_free.max(), jnp.where(lost, res.lost_t, 0.0).max()),
                "overflow": res.overflow, "capped": res.capped}

    return beats_fn if spec.scope == "beat" else window_fn


def _check_run(overflow, capped) -> None:
    """A window-scope run must not have overflowed its buffer or run out of decisions (both
    are bugs, never silent)."""
    if np.any(overflow):
        raise RuntimeError("a line window held more items than its buffer (LineSpec.window_items)")
    if np.any(capped):
        raise RuntimeError("a line run reached its bound on decisions before every robot finished")


def run_line_batch(scene: Scene, cfg: LineConfig, layouts, speeds, *, lam: float | None = None,
                   chunk: int = 64, devices: int | None = None, progress=None, dtype=np.float32,
                   min_chunk: int | None = None, min_items: int = 0, fast_compile: bool = False) -> dict:
    """Run B streams (``layouts`` (B, nb, N, 2), global frame) at ``speeds`` (B,) mm/s.

    ``min_chunk`` (as :func:`batch_apply`'s), ``min_items`` (the window buffer holds at least
    this many items; never fewer than the streams need) and ``fast_compile`` let a study
    run streams of different sizes and densities through one compiled program.

    Returns:
        numpy arrays: ``picked_per_robot`` (B, K), ``busy_s`` (B, K), ``missed`` (B,),
        ``total_time_s`` (B,), ``utilisation`` (B, K), ``items`` (B,).
    Raises:
        RuntimeError: a window buffer overflowed (never silent; cannot happen with the
            buffer sized from the streams).
    """
    layouts = np.asarray(layouts, dtype)
    b = layouts.shape[0]
    speeds = np.broadcast_to(np.asarray(speeds, dtype), (b,)).copy()
    params = make_params(scene, cfg.orders[0], float(speeds[0]) if b else None, lam, dtype=dtype)
    if cfg.scope == "beat":
        spec = line_spec(scene, cfg)
        out = batch_apply(_summary_kernel(spec), (layouts, speeds), (params, line_params(scene, cfg, None, dtype)),
                          chunk_size=chunk, devices=devices, progress=progress, min_chunk=min_chunk,
                          fast_compile=fast_compile)
    else:
        items, _ = sorted_stream(layouts)
        owner = item_owners(items[..., 1], cfg.sharing, cfg.robots, cfg.quota, cfg.lanes_y_mm)
        spec = line_spec(scene, cfg, items)
        if min_items > spec.window_items:
            spec = dataclasses.replace(spec, window_items=buffer_ladder(min_items), ahead_items=max(
                spec.ahead_items, buffer_ladder(min_items) if cfg.sharing == "let_pass" else spec.ahead_items))
        out = batch_apply(_summary_kernel(spec), (items, owner, speeds), (params, line_params(scene, cfg, None, dtype)),
                          chunk_size=chunk, devices=devices, progress=progress, min_chunk=min_chunk,
                          fast_compile=fast_compile)
    _check_run(out["overflow"], out["capped"])
    out = {k: np.asarray(v) for k, v in out.items() if k not in ("overflow", "capped")}
    out["items"] = np.full(b, layouts.shape[1] * layouts.shape[2])
    total = np.where(out["total_time_s"] > 0, out["total_time_s"], np.nan)
    out["utilisation"] = np.minimum(out["busy_s"] / total[:, None], 1.0)  # float32 sums can pass 1 by ulps
    return out


# ---------------------------------------------------------------------------------
# one run: events and the JSON summary
# ---------------------------------------------------------------------------------
@functools.cache
def _one_beats(spec: LineSpec):
    return jax.jit(lambda layout, params, lp: simulate_line_beats(layout, params, lp, spec))


@functools.cache
def _one_window(spec: LineSpec):
    return jax.jit(lambda items, params, lp: simulate_line_window(items, params, lp, spec))


@functools.cache
def _one_sensed(spec: LineSpec, sizes, rule: tuple = ("free", 1, None, None)):
    # rule: (sharing, robots, quota, lanes_y_mm), the window scope's owners of the tracks
    owner_of = None if spec.scope == "beat" else (lambda y: track_owners(y, *rule))
    return jax.jit(lambda key, layout, params, lp, vp: vision_line_run(key, layout, params, lp, vp, sizes, spec,
                                                                       owner_of))


def sensed_line_spec(scene: Scene, cfg: LineConfig, layout) -> LineSpec:
    """The static :class:`LineSpec` of a sensed run of one stream (``layout`` (nb, N, 2)): in
    the window scope the buffer is sized from the true items with a quarter more room (the
    tracks of a window: its items, plus duplicates); an overflow is still flagged, never
    silent."""
    if cfg.scope == "beat":
        return line_spec(scene, cfg)
    items, _ = sorted_stream(np.asarray(layout)[None])
    spec = line_spec(scene, cfg, items)
    return dataclasses.replace(spec, window_items=buffer_ladder(spec.window_items + max(8, spec.window_items // 4)),
                               ahead_items=buffer_ladder(spec.ahead_items + max(8, spec.ahead_items // 4)))


def run_line_events(scene: Scene, cfg: LineConfig, layout, speed: float, *, lam: float | None = None,
                    dtype=np.float32, vision: bool = False, seed: int = 0) -> pd.DataFrame:
    """The event log of one stream (``layout`` (nb, N, 2)): INTERFACES.md section 3 plus
    ``robot``; ``beat`` is the robot's box number; global frame; rows in time order (beat
    scope: box after box in the order they were opened, as ``simulate --mode continuous``)."""
    layout = np.asarray(layout, dtype)
    params = make_params(scene, cfg.orders[0], speed, lam, dtype=dtype)
    names = {r: (cfg.policies[r], cfg.orders[r]) for r in range(cfg.robots)}
    if vision and cfg.scope == "window":
        spec = sensed_line_spec(scene, cfg, layout)
        n = layout.shape[0] * layout.shape[1]
        rule = (cfg.sharing, cfg.robots, cfg.quota, cfg.lanes_y_mm)
        vres, _ = _one_sensed(spec, vision_sizes(scene, n), rule)(
            camera_keys([seed])[0], layout, params, line_params(scene, cfg, None, dtype), vision_params(scene, dtype))
        vres = jax.tree_util.tree_map(np.asarray, vres)
        _check_run(vres.result.overflow, vres.result.capped)
        df = window_sensed_events_frame(vres, cfg.robots, spec.last_taker())
    elif vision:
        spec = line_spec(scene, cfg)
        n = layout.shape[0] * layout.shape[1]
        sizes = vision_sizes(scene, n)
        vres, robot_of_box = _one_sensed(spec, sizes)(camera_keys([seed])[0], layout, params,
                                                       line_params(scene, cfg, None, dtype), vision_params(scene, dtype))
        vres = jax.tree_util.tree_map(np.asarray, vres)
        df = sensed_events_frame(vres, cfg.policies[0], cfg.orders[0], "continuous", scene.items_per_beat)
        _robot_boxes(df, np.asarray(robot_of_box), cfg.robots)
        if cfg.robots > 1:  # (one robot: simulate's convention, the layout's beat)
            # an item no track named was offered to no box: it is lost at the last robot's window
            tracked = np.zeros(n, bool)
            tracked[vres.track_item[vres.track_item >= 0]] = True
            orphan = (df["status"] == "missed").to_numpy() & ~tracked[df["item"].to_numpy()]
            df["beat"] = df["beat"].astype("Int64")
            df.loc[orphan, "robot"] = cfg.robots - 1
            df.loc[orphan, "beat"] = pd.NA
    elif cfg.scope == "beat":
        spec = line_spec(scene, cfg)
        res = jax.tree_util.tree_map(np.asarray, _one_beats(spec)(layout, params, line_params(scene, cfg, None, dtype)))
        df = events_frame(res.result, cfg.policies[0], cfg.orders[0])
        _robot_boxes(df, np.asarray(res.robot), cfg.robots)
    else:
        items, perm = sorted_stream(layout[None])
        owner = item_owners(items[0, :, 1], cfg.sharing, cfg.robots, cfg.quota, cfg.lanes_y_mm)
        spec = line_spec(scene, cfg, items)
        res = jax.tree_util.tree_map(np.asarray, _one_window(spec)(items[0], params,
                                                                    line_params(scene, cfg, owner, dtype)))
        _check_run(res.overflow, res.capped)
        last = np.full(len(perm[0]), cfg.robots - 1) if spec.last_taker() else np.asarray(res.owner)
        df = window_events_frame(res, perm[0], last)
    df["policy"] = [names[r][0] for r in df["robot"]]
    df["order"] = [names[r][1] for r in df["robot"]]
    return df.reindex(columns=list(LINE_COLUMNS)).reset_index(drop=True)


def _robot_boxes(df: pd.DataFrame, robot_of_beat: np.ndarray, robots: int) -> None:
    """Beat scope: add the ``robot`` column (the robot that filled each row's box) and make
    ``beat`` that robot's box number, in place."""
    mine = robot_of_beat[:, None] == np.arange(robots)[None, :]  # (B, K)
    box_no = (np.cumsum(mine, axis=0) - 1)[np.arange(len(robot_of_beat)), robot_of_beat]  # earlier boxes of its robot
    beat = df["beat"].to_numpy(np.int64)
    df["robot"] = robot_of_beat[beat]
    df["beat"] = box_no[beat]


def _attempt_rows(run, sel, item, status) -> pd.DataFrame:
    """Event rows of the records ``sel`` of a window-scope :class:`LineRun` (numpy): ``item``
    and ``status`` per selected record; ``beat`` and ``slot`` only where ``status`` is
    ``picked``."""
    f64 = lambda a: np.asarray(a, np.float64)[sel]  # noqa: E731
    status = np.asarray(status, dtype=object)
    placed = status == "picked"
    rows = pd.DataFrame({
        "beat": pd.array(np.asarray(run.box)[sel], dtype="Int64"),
        "slot": pd.array(np.asarray(run.slot)[sel], dtype="Int64"),
        "robot": np.asarray(run.robot)[sel], "item": np.asarray(item, np.int64), "status": status,
        "t_start_s": f64(run.t_start), "t_pick_s": f64(run.t_pick),
        "pick_x_mm": f64(run.pick_xy)[:, 0], "pick_y_mm": f64(run.pick_xy)[:, 1],
        "t_place_s": f64(run.t_place), "place_x_mm": f64(run.place_xy)[:, 0],
        "place_y_mm": f64(run.place_xy)[:, 1], "pick_path_mm": f64(run.pick_path),
        "place_path_mm": f64(run.place_path), "_key": f64(run.t_start),
    })
    rows.loc[~placed, ["beat", "slot"]] = pd.NA
    return rows


def _missed_rows(item, robot, lost_t, cause) -> pd.DataFrame:
    """``missed`` event rows (no box or slot), loss time in ``t_pick_s``."""
    nas = pd.array([pd.NA] * len(item), dtype="Int64")
    lost_t = np.asarray(lost_t, np.float64)
    return pd.DataFrame({"beat": nas, "slot": nas.copy(), "robot": robot, "item": np.asarray(item, np.int64),
                         "status": "missed", "t_pick_s": lost_t, "cause": cause, "_key": lost_t})


def _time_ordered(attempts: pd.DataFrame, missed: pd.DataFrame) -> pd.DataFrame:
    """The rows in time order (an attempt's decision time, a miss's loss time; ties by robot)."""
    frames = [f for f in (attempts, missed) if len(f)]
    df = pd.concat(frames, ignore_index=True) if frames else attempts
    for col in ("beat", "slot"):
        df[col] = df[col].astype("Int64")
    return df.sort_values(["_key", "robot", "status"], kind="stable").drop(columns="_key")


def window_events_frame(res, perm, last_robot) -> pd.DataFrame:
    """Event rows of a window-scope run (per item records, :class:`LineRun`), in time order
    (the decision time ``t_start_s`` of picks and the loss time of misses; ties by robot).
    ``perm`` (T,) maps sorted positions to item ids, ``last_robot`` (T,) is the robot whose
    window a lost item left last (the ``robot`` of its missed row)."""
    got = np.asarray(res.robot) >= 0
    lost = ~got
    return _time_ordered(_attempt_rows(res, got, perm[got], ["picked"] * int(got.sum())),
                         _missed_rows(perm[lost], np.asarray(last_robot)[lost], np.asarray(res.lost_t)[lost],
                                      "passed"))


def window_sensed_events_frame(vres, robots: int, last_taker: bool) -> pd.DataFrame:
    """Event rows of a sensed window-scope run (:func:`deltasort_jax.engine.line.vision_line_run`,
    numpy arrays): one row per attempt at a track -- ``picked`` (with its robot's ``beat`` (box)
    and ``slot``), ``pick_failed`` or ``phantom`` (no box, slot or place fields) -- and one
    ``missed`` row per true item never placed, with its ``cause`` (the front end's,
    :data:`deltasort_jax.engine.frontend.CAUSES`); ``item`` is the true item's index in the
    layout. A missed row's ``robot`` is the last robot that could have taken it (the most
    downstream owner of its tracks under a rule that passes nothing on, else the last robot).
    Time order as :func:`window_events_frame`."""
    run = vres.result
    status = np.asarray(run.status)
    track_item = np.asarray(vres.track_item).reshape(-1)
    att = status != EMPTY
    attempts = _attempt_rows(run, att, track_item[att], [_STEP_STATUS[int(c)] for c in status[att]])
    cause = np.asarray(vres.cause)
    (item,) = np.nonzero(cause >= 0)
    last = np.full(cause.shape[0], robots - 1)
    if not last_taker:  # the most downstream owner among the tracks naming it (its loss time is theirs)
        named = track_item >= 0
        last[:] = -1
        np.maximum.at(last, track_item[named], np.asarray(run.owner)[named])
        last[last < 0] = robots - 1
    missed = _missed_rows(item, last[item], np.asarray(vres.lost_t)[item], [CAUSES[int(c)] for c in cause[item]])
    return _time_ordered(attempts, missed)


def line_summary(scene: Scene, cfg: LineConfig, df: pd.DataFrame) -> dict[str, Any]:
    """The ``line --json`` numbers (INTERFACES.md section 11) from one run's event log."""
    k = cfg.robots
    picked = df[df["status"] == "picked"]
    missed = df[df["status"] == "missed"]
    # a sensed run's failed and phantom attempts keep their robot busy to the end of the pick dwell
    wasted = df[df["status"].isin(["pick_failed", "phantom"])]
    t_end = float(np.nanmax(np.concatenate([picked["t_place_s"].to_numpy(np.float64) + scene.place_dwell_s,
                                            wasted["t_pick_s"].to_numpy(np.float64) + scene.pick_dwell_s,
                                            missed["t_pick_s"].to_numpy(np.float64), [0.0]])))
    busy = pd.concat([picked["t_place_s"] + scene.place_dwell_s - picked["t_start_s"],
                      wasted["t_pick_s"] + scene.pick_dwell_s - wasted["t_start_s"]]).groupby(
        pd.concat([picked["robot"], wasted["robot"]])).sum()
    per = picked.groupby("robot").size()
    items = len(picked) + len(missed)
    return {
        "robots": k, "base_x_mm": list(cfg.base_x_mm), "scope": cfg.scope,
        "sharing": cfg.sharing if cfg.sharing_applies else None,
        "policies": list(cfg.policies), "orders": list(cfg.orders),
        "items": items, "picked": len(picked), "missed": len(missed),
        "picked_per_robot": [int(per.get(r, 0)) for r in range(k)],
        "utilisation_per_robot": [round(min(1.0, float(busy.get(r, 0.0)) / t_end), 6) if t_end > 0 else 0.0
                                  for r in range(k)],
        "missed_by_cause": {c: int(n) for c, n in missed["cause"].value_counts().items()} if len(missed) else {},
        "total_time_s": round(t_end, 6),
        "throughput_items_per_min": round(60.0 * len(picked) / t_end, 4) if t_end > 0 else 0.0,
    }


def bisect_speed(ok_at: Callable[[np.ndarray], np.ndarray], n: int, lo: float, hi: float,
                 iters: int) -> dict[str, np.ndarray]:
    """Per stream, the largest belt speed in ``[lo, hi]`` at which ``ok_at(speeds (n,)) -> (n,)
    bool`` holds (no lost item): a bisection with a fixed number of steps, every stream at once
    (one batched run per step), as for one robot
    (:func:`deltasort_jax.studies.matching_speed.bisect_matching_speed`).

    Returns:
        ``matching_speed_mm_s`` (n,) (NaN where ``ok_at(lo)`` fails, ``hi`` where ``ok_at(hi)``
        holds), ``low_mm_s``, ``high_mm_s`` (the final bracket) and ``status``
        (``ok``, ``below_bracket``, ``above_bracket``).
    """
    low = np.full(n, float(lo))
    high = np.full(n, float(hi))
    ok_lo, ok_hi = ok_at(low), ok_at(high)
    for _ in range(iters):
        mid = 0.5 * (low + high)
        ok = ok_at(mid)
        low, high = np.where(ok, mid, low), np.where(ok, high, mid)
    status = np.where(~ok_lo, "below_bracket", np.where(ok_hi, "above_bracket", "ok"))
    speed = np.where(~ok_lo, np.nan, np.where(ok_hi, hi, low))
    return {"matching_speed_mm_s": speed, "low_mm_s": low, "high_mm_s": high, "status": status}


def line_matching_speed(scene: Scene, cfg: LineConfig, layouts_at: Callable[[np.ndarray], np.ndarray],
                        n_streams: int, lo: float, hi: float, iters: int = 12, *, lam: float | None = None,
                        chunk: int = 64, devices: int | None = None, progress=None,
                        **batch_kw) -> dict[str, np.ndarray]:
    """The line's matching speed per stream: the largest belt speed with no lost item
    (:func:`bisect_speed` over :func:`run_line_batch`).

    Args:
        layouts_at: speeds (B,) -> layouts (B, nb, N, 2) (a Poisson stream's gaps depend on
            the speed; the paper's do not).
        progress: called with 1 after every batched run.
        batch_kw: more keywords of :func:`run_line_batch` (``min_chunk``, ``min_items``).
    Returns:
        as :func:`bisect_speed`.
    """
    def ok_at(v):
        res = run_line_batch(scene, cfg, layouts_at(v), v, lam=lam, chunk=chunk, devices=devices, **batch_kw)
        if progress is not None:
            progress(1)
        return res["missed"] == 0

    return bisect_speed(ok_at, n_streams, lo, hi, iters)


MATCH_START_MM_S = 8.0  # the first upper end of the automatic bracket (doubled until a loss)
MATCH_LOW_MM_S = 0.5


def line_matching_speed_auto(scene: Scene, cfg: LineConfig, layouts_at: Callable[[np.ndarray], np.ndarray],
                             n_streams: int, *, iters: int = 14, lam: float | None = None,
                             **kw) -> dict[str, np.ndarray]:
    """:func:`line_matching_speed` with its bracket found first: the upper end starts at
    :data:`MATCH_START_MM_S` and doubles (capped at the scene's ``max_belt_speed_mm_s``) until
    every stream loses an item there; the lower end is :data:`MATCH_LOW_MM_S`."""
    top = float(scene.max_belt_speed_mm_s)
    hi = min(MATCH_START_MM_S, top)
    while hi < top:
        res = run_line_batch(scene, cfg, layouts_at(np.full(n_streams, hi)), np.full(n_streams, hi), lam=lam)
        if np.all(res["missed"] > 0):
            break
        hi = min(2.0 * hi, top)
    return line_matching_speed(scene, cfg, layouts_at, n_streams, MATCH_LOW_MM_S, hi, iters, lam=lam, **kw)
