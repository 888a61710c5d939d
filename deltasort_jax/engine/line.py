"""A sorting line: K robots along one belt, on the one engine (``docs/line.md``).

One robot is the line with K = 1. Robot r sits at ``base_x_mm[r]`` (robot 0 the most
upstream; items move in -x); its physics is the engine's in its own frame
(``x_local = x - base_x``), with the scene's parameters: the reachability test, eq. 9's
interception and the two moves are :mod:`deltasort_jax.model.motion` through
:func:`deltasort_jax.engine.simulate._moves`, the choice is a registered policy's cost
(:mod:`deltasort_jax.engine.policies`).

Two scopes (which items a box may take):

* ``beat`` -- beat k of the paper's stream goes to the k-th box opened on the line, by the
  robot free first (ties: upstream). :func:`simulate_line_beats` is a ``lax.scan`` over the
  beats whose step is :func:`deltasort_jax.engine.simulate.simulate_beat` of the chosen
  robot: with K = 1 it is ``simulate_run(..., mode="continuous")`` (the same code path and
  numbers).
* ``window`` -- any robot takes any item of its window that the sharing rule gives it.
  :func:`simulate_line_window` is a ``lax.while_loop`` over decisions: the robot free first
  decides at its clock over a fixed-size buffer of ``W`` items (the stream sorted by x, the
  buffer starting at the first item not yet past its window: ``W`` must cover a window,
  :func:`window_items_needed`; an overflow is flagged, never silent), picks by its policy or
  waits for the next item to enter.

Everything is pure and written for one stream: ``jax.vmap`` it over streams and speeds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.motion import cross_time, entry_time, move_duration, reachable
from ..model.scene import Params, Scene, make_params
from .frontend import vision_run
from .policies import StepView, get_policy
from .simulate import (
    EMPTY,
    PHANTOM,
    PICK_FAILED,
    PICKED,
    BeatResult,
    Sensing,
    SlotEvents,
    StepCarry,
    _moves,
    first_argmin,
    simulate_beat,
)

SCOPES = ("beat", "window")
SHARING_RULES = ("free", "every_nth", "quota", "lanes", "let_pass", "even_flow")
# rules whose items may pass to any robot downstream (the others: only the owner)
_TO_LAST = {"free": True, "every_nth": None, "quota": True, "lanes": False, "let_pass": True,
            "even_flow": True}
MAX_ROBOTS = 16


@dataclasses.dataclass(frozen=True)
class LineSpec:
    """The static part of a line (part of the jit key).

    Fields:
        robots: K.
        scope: ``beat`` or ``window``.
        sharing: one of :data:`SHARING_RULES` (window scope).
        fallback: ``every_nth``: an item its owner can no longer take passes downstream.
        policies: one registered policy name per robot.
        window_items: W, the window scope's item buffer (static; see :func:`window_items_needed`).
        ahead_items: the ``let_pass`` count buffer (items from robot r + 1's downstream edge to
            robot r's upstream edge).
        deciders: ``(name, hook)`` for the robots whose "policy" is a look-ahead planner
            (window scope): ``hook(carry, x0, y0, entry_t, t, cand, done, params,
            lookahead_mm) -> j`` names the buffer item to pick, with ``carry`` a one-robot
            :class:`deltasort_jax.engine.simulate.StepCarry` over the buffer (built by
            :func:`deltasort_jax.planners.lookahead.line_decider`; the engine cannot import
            the planners, which sit above it).
    """

    robots: int = 1
    scope: str = "beat"
    sharing: str = "free"
    fallback: bool = False
    policies: tuple[str, ...] = ("greedy",)
    window_items: int = 64
    ahead_items: int = 64
    deciders: tuple = ()

    def last_taker(self) -> bool:
        """Whether an item may pass to the last robot (else: only its owner takes it)."""
        to_last = _TO_LAST[self.sharing]
        return self.fallback if to_last is None else to_last


class LineParams(NamedTuple):
    """Traced numbers of a line (any may vary per stream under ``vmap``).

    Fields:
        base_x_mm: (K,) robot r's shift along the belt, mm (decreasing).
        slots_mm: (K, M, 2) each robot's slots in its own frame, fill order.
        box_change_s: () time between boxes.
        pick_cycle_s: () ``let_pass``'s estimate of one pick cycle, s.
        owner: (T,) int32 the rule's owner of each item of the x-sorted stream (-1: any
            robot; :func:`item_owners`, host side, float64); window scope only.
        lookahead_mm: () how far upstream of its window a planner robot sees, mm.
    """

    base_x_mm: Any
    slots_mm: Any
    box_change_s: Any
    pick_cycle_s: Any
    owner: Any = None
    lookahead_mm: Any = 0.0


def default_pick_cycle_s(scene: Scene) -> float:
    """``let_pass``'s cycle estimate: the moves from the box centre to the item band's centre
    line at x = 0 and back, plus both dwells (``docs/line.md``)."""
    params = make_params(scene, dtype=np.float64)
    bx, by = scene.box_center_xy_mm
    yc = 0.5 * (scene.belt_y_min_mm + scene.belt_y_max_mm)
    d = math.hypot(bx, by - yc)
    move = float(move_duration(jnp.asarray(d, jnp.float32), params))
    return 2.0 * move + scene.pick_dwell_s + scene.place_dwell_s


# ---------------------------------------------------------------------------------
# beat scope: a scan over beats, each filled by the robot free first
# ---------------------------------------------------------------------------------
class LineBeats(NamedTuple):
    """A beat-scope run: ``result`` as :func:`simulate_run`'s (leading beat axis, positions
    in the global frame), ``robot`` (B,) the robot that filled each beat, ``t_free`` (K,)
    when each robot ended."""

    result: BeatResult
    robot: Any
    t_free: Any


def simulate_line_beats(layout_xy, params: Params, lp: LineParams, spec: LineSpec) -> LineBeats:
    """The line in beat scope (``docs/line.md#scope-which-items-a-robots-box-may-take``).

    Args:
        layout_xy: (B, N, 2) the paper's beats, global frame, t = 0.
        params: :class:`Params` (its ``slots_mm`` is replaced by robot r's).
        lp: :class:`LineParams`.
        spec: :class:`LineSpec` (``scope`` beat).
    Returns:
        :class:`LineBeats`.
    """
    dtype = params.belt_speed_mm_s.dtype
    layout_xy = jnp.asarray(layout_xy, dtype)
    lp = jax.tree_util.tree_map(jnp.asarray, lp)
    k = spec.robots
    base = jnp.asarray(lp.base_x_mm, dtype)
    policies = spec.policies
    distinct = tuple(dict.fromkeys(policies))
    branch = jnp.asarray([distinct.index(p) for p in policies], jnp.int32)

    def one_beat(carry, xy):
        t, p = carry
        r = first_argmin(t)[0]
        b = base[r]
        local = xy - jnp.stack([b, jnp.zeros((), dtype)])
        pr = params._replace(slots_mm=lp.slots_mm[r])

        def run(policy):
            return lambda: simulate_beat(local, pr, policy, t0=t[r], robot_xy=p[:, r])

        res = (run(distinct[0])() if len(distinct) == 1
               else jax.lax.switch(branch[r], [run(q) for q in distinct]))
        shift = jnp.stack([b, jnp.zeros((), dtype)])
        ev = res.events._replace(pick_xy=res.events.pick_xy + shift, place_xy=res.events.place_xy + shift)
        t = t.at[r].set(res.t_end_s + lp.box_change_s)
        p = p.at[:, r].set(res.robot_xy)
        return (t, p), (res._replace(events=ev, robot_xy=res.robot_xy + shift), r)

    t0 = jnp.zeros((k,), dtype)
    p0 = jnp.broadcast_to(jnp.asarray(params.start_xy_mm, dtype)[:, None], (2, k))
    (t, _), (res, robot) = jax.lax.scan(one_beat, (t0, p0), layout_xy)
    return LineBeats(result=res, robot=robot, t_free=t)


def simulate_line_beats_sensed(tracks_xy, sense: Sensing, n_true: int, params: Params, lp: LineParams,
                               spec: LineSpec) -> LineBeats:
    """The beat scope on the front end's tracks: boxes of tracks (``tracks_xy`` (B, P, 2),
    ``sense`` with (B, P) fields, as :func:`deltasort_jax.engine.simulate.simulate_run_sensed`
    takes them) given to the robot free first, each filled by the one-robot sensed beat in
    that robot's frame, with the true items already taken carried across boxes and robots.
    K = 1 is ``simulate_run_sensed(..., mode="continuous")``."""
    dtype = params.belt_speed_mm_s.dtype
    tracks_xy = jnp.asarray(tracks_xy, dtype)
    lp = jax.tree_util.tree_map(jnp.asarray, lp)
    k = spec.robots
    base = jnp.asarray(lp.base_x_mm, dtype)
    distinct = tuple(dict.fromkeys(spec.policies))
    branch = jnp.asarray([distinct.index(p) for p in spec.policies], jnp.int32)
    p_tracks = tracks_xy.shape[1]

    def one_box(carry, inputs):
        t, p, taken = carry
        xy, avail, item_of, grip, valid = inputs
        r = first_argmin(t)[0]
        b = base[r]
        shift = jnp.stack([b, jnp.zeros((), dtype)])
        local = jnp.where(valid[:, None], xy - shift, xy)  # padding rows stay far away
        se = Sensing(avail, item_of, grip, valid, lp.slots_mm[r])
        pr = params._replace(slots_mm=lp.slots_mm[r])

        def run(policy):
            return lambda: simulate_beat(local, pr, policy, t0=t[r], robot_xy=p[:, r],
                                         priority=jnp.arange(p_tracks), sense=se, taken=taken)

        res = (run(distinct[0])() if len(distinct) == 1
               else jax.lax.switch(branch[r], [run(q) for q in distinct]))
        ev = res.events._replace(pick_xy=res.events.pick_xy + shift, place_xy=res.events.place_xy + shift)
        t = t.at[r].set(res.t_end_s + lp.box_change_s)
        p = p.at[:, r].set(res.robot_xy)
        return (t, p, res.taken), (res._replace(events=ev, robot_xy=res.robot_xy + shift, taken=None), r)

    t0 = jnp.zeros((k,), dtype)
    p0 = jnp.broadcast_to(jnp.asarray(params.start_xy_mm, dtype)[:, None], (2, k))
    taken0 = jnp.zeros((n_true,), bool)
    (t, _, _), (res, robot) = jax.lax.scan(
        one_box, (t0, p0, taken0), (tracks_xy, sense.avail_t, sense.item_of, sense.grip_ok, sense.valid))
    return LineBeats(result=res, robot=robot, t_free=t)


class _TrackSteps(NamedTuple):
    """A window-scope sensed run as the front end's outcome reads a run of boxes
    (:func:`deltasort_jax.engine.frontend.vision_run`): the tracks cut into rows of its box
    width, ``events.item`` the row position of each attempted track (-1 else),
    ``events.status`` the attempt's outcome, ``lost_t`` when a track that placed nothing was given up."""

    events: Any
    lost_t: Any


def track_owners(y_mm, sharing: str, robots: int, quota=None, lanes_y_mm=None):
    """:func:`item_owners` of the front end's x-sorted tracks, traced (their number is static):
    ``every_nth`` and ``quota`` by position in the sorted stream, ``lanes`` by the track's
    estimated y; -1 (any robot) for the other rules. (T,) int32."""
    t = y_mm.shape[0]
    if sharing == "lanes":
        bounds = jnp.asarray(np.asarray(lanes_y_mm if lanes_y_mm is not None else [], np.float64)[: robots - 1],
                             y_mm.dtype)
        return jnp.searchsorted(bounds, y_mm, side="right").astype(jnp.int32)
    return jnp.asarray(item_owners(np.zeros(t), sharing, robots, quota, lanes_y_mm))


def vision_line_run(key, layout_xy, params: Params, lp: LineParams, vp, sizes, spec: LineSpec, owner_of=None):
    """A sensed run of a line (``docs/line.md``): the front end of
    :func:`deltasort_jax.engine.frontend.vision_run` (camera, filter, tracks sorted by their
    estimated x), then

    * beat scope: the tracks in boxes of N, each filled by the robot free first
      (:func:`simulate_line_beats_sensed`);
    * window scope: the tracks as the stream of :func:`simulate_line_window` (with
      :class:`LineSensing`), any robot taking any track of its window that the rule gives it;
      ``owner_of(y (T,)) -> (T,)`` the rule's owner of each track (:func:`track_owners`; None:
      any robot).

    An item without a track is lost when it leaves the last robot's window. Returns
    ``(VisionResult, robot of each box)`` in the beat scope; in the window scope
    ``VisionResult.result`` is the :class:`LineRun` over the tracks (``status`` per track)
    and the second value is None."""
    robots = {}

    def beat_runner(xy, sensing, n_true):
        out = simulate_line_beats_sensed(xy, sensing, n_true, params, lp, spec)
        robots["box"] = out.robot
        return out.result

    def window_runner(xy, sensing, n_true):
        b, p = xy.shape[:2]
        flat = lambda a: a.reshape((b * p,) + a.shape[2:])  # noqa: E731  (x-sorted, padding last)
        valid = flat(sensing.valid)
        # padding rows infinitely far upstream, as the engine's own padding (never enter)
        items = jnp.where(valid[:, None], flat(xy), jnp.stack([jnp.inf, 0.0]).astype(xy.dtype))
        owner = None if owner_of is None else owner_of(items[:, 1])
        sense = LineSensing(flat(sensing.avail_t), flat(sensing.item_of), flat(sensing.grip_ok) & valid,
                            jnp.zeros((n_true,), bool))
        run = simulate_line_window(items, params, lp._replace(owner=owner), spec, sense=sense)
        robots["run"] = run
        step = jnp.where(run.status > EMPTY, jnp.arange(b * p, dtype=jnp.int32) % p, -1).reshape(b, p)
        return _TrackSteps(events=SlotEvents(step, *([None] * 7), status=run.status.reshape(b, p)),
                           lost_t=run.lost_t.reshape(b, p))

    base = jnp.asarray(lp.base_x_mm, params.belt_speed_mm_s.dtype)
    runner = beat_runner if spec.scope == "beat" else window_runner
    res = vision_run(key, layout_xy, params, vp, sizes, spec.policies[0], "continuous", runner=runner,
                     loss_shift_mm=base[-1])
    if spec.scope == "beat":
        return res, robots["box"]
    return res._replace(result=robots["run"]), None


# ---------------------------------------------------------------------------------
# window scope: a loop over decisions
# ---------------------------------------------------------------------------------
class LineRun(NamedTuple):
    """A window-scope run, per item of the x-sorted stream (T,), positions global.

    Fields:
        robot: (T,) int32 robot that took the item, -1 if lost.
        box, slot: (T,) int32 its box number (of that robot) and slot, -1 if lost.
        t_start, t_pick, t_place: (T,) s (NaN if lost).
        pick_xy, place_xy: (T, 2) mm (NaN if lost).
        pick_path, place_path: (T,) mm.
        lost_t: (T,) when the item was lost (inf if taken), s; sensed runs: when the track was
            given up, i.e. crossed the last window that could take it, unless it placed its item.
        t_free: (K,) when each robot finished its last pick (its last place dwell end).
        busy_s: (K,) each robot's busy time (t_start to the end of the place dwell).
        owner: (T,) int32 the rule's owner of each item (-1: none).
        steps: () decisions (picks and waits) taken.
        overflow: () bool, a window held more than ``window_items`` items (the run is
            not exact; raise W).
        capped: () bool, the run reached its bound on decisions before every robot finished.
        status: (T,) int32 per track of a sensed run (:class:`LineSensing`): what the attempt
            at it did (:data:`deltasort_jax.engine.simulate.PICKED`, ``PICK_FAILED``,
            ``PHANTOM``; ``EMPTY``: never attempted); None without sensing. Only a
            ``PICKED`` track has a ``box``, ``slot`` and place fields.
    """

    robot: Any
    box: Any
    slot: Any
    t_start: Any
    t_pick: Any
    t_place: Any
    pick_xy: Any
    place_xy: Any
    pick_path: Any
    place_path: Any
    lost_t: Any
    t_free: Any
    busy_s: Any
    owner: Any
    steps: Any
    overflow: Any
    capped: Any = None
    status: Any = None


class LineSensing(NamedTuple):
    """The front end's tracks as the window scope's items (``docs/line.md``): the stream
    ``items_xy`` of :func:`simulate_line_window` is then the tracks' estimated positions
    (x-sorted), and

    Fields:
        avail_t: (T,) when each track reaches the controller, s (a track is a candidate, and
            a waiting robot wakes for it, no earlier; inf: padding).
        item_of: (T,) int32 the true item a track names (its detections' majority).
        grip_ok: (T,) bool, the true item lies within ``grip_tol_mm`` of the track.
        taken: (n_true,) bool true items already placed at the start (all False).
    """

    avail_t: Any
    item_of: Any
    grip_ok: Any
    taken: Any


class _WCarry(NamedTuple):
    t: Any          # (K,) when each robot decides next (inf: finished)
    p: Any          # (2, K) where it is (its own frame)
    box: Any        # (K,) int32
    fill: Any       # (K,) int32 slots filled in the current box
    busy: Any       # (K,)
    t_end: Any      # (K,) end of its last place dwell
    taker: Any      # (T + pad,) int32 per item: the robot that took it (-1: not taken); its own
                    # array, so a decision's buffer slice of it costs O(W), not a column copy O(T)
    rec_i: Any      # (T + pad, 2) int32 per item: box, slot
    rec_f: Any      # (T + pad, 9) per item: t_start, t_pick, t_place, pick x y, place x y, paths
    steps: Any
    overflow: Any
    taken: Any = None  # sensed runs: (n_true,) bool true items placed


def quota_owners(n: int, quota) -> np.ndarray:
    """Owners of items 0..n-1 by the largest-deficit counter (``docs/line.md``): item i goes
    to ``argmax_r q_r (i + 1) - a_r`` (ties: upstream), in float64. (n,) int32."""
    q = np.asarray(quota, np.float64)
    a = np.zeros(q.shape, np.float64)
    out = np.empty(n, np.int32)
    for i in range(n):  # host side, O(n K), once per stream
        r = int(np.argmax(q * (i + 1) - a))
        a[r] += 1.0
        out[i] = r
    return out


def item_owners(y0, sharing: str, robots: int, quota=None, lanes_y_mm=None) -> np.ndarray:
    """The rule's owner of every item of an x-sorted stream (-1 where any robot may take
    it), host side. ``y0`` (..., T) (leading batch axes allowed). (..., T) int32."""
    y0 = np.asarray(y0, np.float64)
    n = y0.shape[-1]
    if sharing == "every_nth":
        own = np.arange(n, dtype=np.int32) % robots
    elif sharing == "quota":
        own = quota_owners(n, quota)
    elif sharing == "lanes":
        bounds = np.asarray(lanes_y_mm if lanes_y_mm is not None else [], np.float64)[: robots - 1]
        return np.searchsorted(bounds, y0, side="right").astype(np.int32)
    else:
        own = np.full(n, -1, np.int32)
    return np.broadcast_to(own, y0.shape).copy()


def _last_robot(owner, spec: LineSpec):
    """The most downstream robot that may take each item."""
    if spec.last_taker():
        return jnp.full_like(owner, spec.robots - 1)
    return owner


def _gaps(x, inside, lo, hi):
    """Each buffer item's gaps to its previous and next item of ``inside`` in x (the untaken
    items inside the window; x ascending); at the ends, the distance to the window's
    edges ``lo`` and ``hi``."""
    w = x.shape[0]
    pos = jnp.arange(w)
    prev = jax.lax.cummax(jnp.where(inside, pos, -1))
    prev = jnp.concatenate([jnp.full((1,), -1, prev.dtype), prev[:-1]])
    nxt = jax.lax.cummin(jnp.where(inside, pos, w), reverse=True)
    nxt = jnp.concatenate([nxt[1:], jnp.full((1,), w, nxt.dtype)])
    g_prev = jnp.where(prev >= 0, x - x[jnp.maximum(prev, 0)], x - lo)
    g_next = jnp.where(nxt < w, x[jnp.minimum(nxt, w - 1)] - x, hi - x)
    return g_prev, g_next


def simulate_line_window(items_xy, params: Params, lp: LineParams, spec: LineSpec,
                         max_steps: int | None = None, sense: LineSensing | None = None) -> LineRun:
    """The line in window scope (``docs/line.md#the-window-scope-decision-by-decision``).

    Each decision looks at a buffer of W = ``spec.window_items`` items starting at the
    first item not yet past the deciding robot's window (a ``searchsorted`` on the sorted
    stream): every candidate is in it as long as the item after the buffer has not entered
    the window yet, which :func:`window_items_needed` guarantees (W >= the most items any
    window of the stream holds, + 1). Otherwise ``overflow`` is set, never silently.
    (A buffer that starts at the first *untaken* item was tried: in the paper scene the
    robots carry a backlog of up to a whole window of untaken items, so it needed the same
    W and was slower.)

    Args:
        items_xy: (T, 2) the stream, global frame at t = 0, sorted by x ascending.
        params: :class:`Params` (belt speed, motion law, workspace in a robot's own frame).
        lp: :class:`LineParams`.
        spec: :class:`LineSpec` (``scope`` window).
        max_steps: bound on decisions (default (2 K + 2) T + 4 K + 16; reaching it sets ``capped``).
        sense: a sensed run (``--vision``): ``items_xy`` are the location filter's tracks and
            :class:`LineSensing` says when each reaches the controller and which true item it
            names. A robot plans and intercepts with the track's position; the pick grips the
            true item only if it lies within the gripper's tolerance (``grip_ok``) and is still
            on the belt, else the attempt costs the move to the pick point and the pick dwell,
            fills no slot and is recorded ``PICK_FAILED`` or ``PHANTOM`` (the rule of the
            one-robot engine, :func:`deltasort_jax.engine.simulate.beat_step`). A track is
            attempted at most once; a true item is placed at most once.
    Returns:
        :class:`LineRun`.
    """
    dtype = params.belt_speed_mm_s.dtype
    items_xy = jnp.asarray(items_xy, dtype)
    lp = jax.tree_util.tree_map(jnp.asarray, lp)
    n = items_xy.shape[0]
    k = spec.robots
    w = spec.window_items
    wa = spec.ahead_items
    pad = max(w, wa) + 1
    inf = jnp.array(jnp.inf, dtype)
    nan = jnp.array(jnp.nan, dtype)
    # padding items: infinitely far upstream (never enter), never candidates
    x0 = jnp.concatenate([items_xy[:, 0], jnp.full((pad,), inf)])
    y0 = jnp.concatenate([items_xy[:, 1], jnp.zeros((pad,), dtype)])
    v = params.belt_speed_mm_s
    base = jnp.asarray(lp.base_x_mm, dtype)
    owner = (jnp.full((n,), -1, jnp.int32) if lp.owner is None else jnp.asarray(lp.owner, jnp.int32))
    owner_p = jnp.concatenate([owner, jnp.full((pad,), -1, jnp.int32)])
    if sense is not None:
        avail_p = jnp.concatenate([jnp.asarray(sense.avail_t, dtype), jnp.full((pad,), inf)])
        item_of_p = jnp.concatenate([jnp.asarray(sense.item_of, jnp.int32), jnp.zeros((pad,), jnp.int32)])
        grip_p = jnp.concatenate([jnp.asarray(sense.grip_ok, bool), jnp.zeros((pad,), bool)])
    m_slots = lp.slots_mm.shape[1]
    distinct = tuple(dict.fromkeys(spec.policies))
    pol_of = jnp.asarray([distinct.index(p) for p in spec.policies], jnp.int32)
    # every robot may wake once per item that enters its window (let_pass: and once per flip)
    max_steps = (2 * k + 2) * n + 4 * k + 16 if max_steps is None else max_steps
    inv_v = 1.0 / jnp.where(v > 0, v, 1.0)

    def allowed(r, o):
        if spec.sharing in ("free", "let_pass", "even_flow"):
            return jnp.ones(o.shape, bool)
        if spec.sharing == "lanes" or (spec.sharing == "every_nth" and not spec.fallback):
            return o == r
        return o <= r  # every_nth with fallback, quota (missed-part feedback)

    def first_beyond(b, t):
        # first item index not yet past x_min + b at t (the padding is never past)
        return jnp.searchsorted(x0, params.x_min_mm + b + v * t, side="right").astype(jnp.int32)

    def untaken_from(taker, start, width):
        return jax.lax.dynamic_slice_in_dim(taker, start, width) < 0

    def body(c: _WCarry) -> _WCarry:
        r, t = first_argmin(c.t)
        b = base[r]
        lo = first_beyond(b, t)
        start = jnp.minimum(lo, n)
        idx = start + jnp.arange(w, dtype=jnp.int32)
        valid = idx < n
        xg = jax.lax.dynamic_slice_in_dim(x0, start, w)
        xl = xg - b
        y = jax.lax.dynamic_slice_in_dim(y0, start, w)
        untaken = untaken_from(c.taker, start, w) & valid
        entry = entry_time(xl, params)
        if sense is not None:  # a track is seen once the controller has it
            entry = jnp.maximum(entry, jax.lax.dynamic_slice_in_dim(avail_p, start, w))
        entered = t >= entry
        pr = c.p[:, r]
        x_now = xl - v * t
        ok = untaken & allowed(r, jax.lax.dynamic_slice_in_dim(owner_p, start, w))
        reach = reachable(pr, x_now, y, params)
        cand = ok & entered & reach
        # the first item beyond the buffer must not have entered (else W is too small)
        nxt_entry = entry_time(x0[start + w] - b, params)
        overflow = c.overflow | (nxt_entry <= t)

        if spec.sharing == "let_pass" and k > 1:
            rn = jnp.minimum(r + 1, k - 1)
            bn = base[rn]
            lo_n = jnp.minimum(first_beyond(bn, t), n)
            ahead_cum = jnp.cumsum(untaken_from(c.taker, lo_n, wa).astype(jnp.int32))  # untaken in [lo_n, .]
            pos = idx - lo_n  # position of each buffer item in the ahead buffer
            ahead = jnp.where(pos > 0, ahead_cum[jnp.clip(pos - 1, 0, wa - 1)], 0)
            overflow = overflow | jnp.any(cand & (pos > wa))
            leave = (xg - (params.x_min_mm + bn)) * inv_v
            # left iff robot r + 1 can make ahead + 1 picks before the item leaves its window:
            # flip = leave - (ahead + 1) c > max(t, t_{r+1}); a robot that leaves items wakes at
            # the earliest flip, when the first of them would no longer be left
            flip = leave - (ahead.astype(dtype) + 1.0) * lp.pick_cycle_s
            left = (r < k - 1) & (v > 0) & (flip > jnp.maximum(t, c.t[rn])) & cand
            t_flip = jnp.min(jnp.where(left, flip, inf))
            cand = cand & ~left

        slot = lp.slots_mm[r, jnp.minimum(c.fill[r], m_slots - 1)]
        view = StepView(x_mm=x_now, y_mm=y, robot_xy_mm=pr, slot_xy_mm=slot, priority=idx)

        hooks = dict(spec.deciders)
        if spec.sharing == "even_flow" and k > 1:
            inside = untaken & entered & (x_now > params.x_min_mm)
            g_prev, g_next = _gaps(x_now, inside, params.x_min_mm, params.x_max_mm)
            flow = 2.0 * g_prev * g_next
            fmin = jnp.min(jnp.where(cand, flow, inf))
            cand = jnp.where(r < k - 1, cand & (flow == fmin), cand)

        def choice(name):
            if name in hooks:  # a look-ahead planner over the buffer, in robot r's frame
                carry = StepCarry(t=t, robot_xy=pr, done=~ok, lost_t=jnp.full((w,), inf), src=jnp.zeros((), jnp.int32),
                                  step=c.fill[r], filled=c.fill[r])
                return hooks[name](carry, xl, y, entry, t, cand, ~ok, params._replace(slots_mm=lp.slots_mm[r]),
                                   lp.lookahead_mm).astype(jnp.int32)
            pol = get_policy(name)
            cst = pol.cost_fn(view, params)
            cst = cst.astype(dtype) if not pol.indexed else (cst // w).astype(dtype)
            return first_argmin(jnp.where(cand, cst, inf))[0].astype(jnp.int32)

        picks = [choice(q) for q in distinct]
        j = picks[0]
        for i in range(1, len(distinct)):
            j = jnp.where(pol_of[r] == i, picks[i], j)
        has = cand[j]
        item = idx[j]
        pick_xy, t_pick, s1, s2, t_place = _moves(pr, xl[j], y[j], t, slot, params)
        t_done = t_place + params.place_dwell_s
        # no candidate: wait for the next item (not taken, rule permitting) to enter
        later = ok & (entry > t)
        t_next = jnp.minimum(jnp.min(jnp.where(later, entry, inf)), nxt_entry)
        if spec.sharing == "let_pass" and k > 1:
            t_next = jnp.minimum(t_next, t_flip)
        full = c.fill[r] + 1 >= m_slots
        at = jnp.where(has, item, n + pad)  # out of range: dropped
        taken = c.taken
        if sense is None:
            placed, t_att = has, t_done
            row_i = jnp.stack([c.box[r], c.fill[r]]).astype(jnp.int32)
        else:  # the attempt grips the true item only if in tolerance and still on the belt
            it = item_of_p[item]
            gone = c.taken[it]
            placed = has & grip_p[item] & ~gone
            t_att = jnp.where(placed, t_done, t_pick + params.pick_dwell_s)
            status = jnp.where(placed, PICKED, jnp.where(gone, PHANTOM, PICK_FAILED))
            row_i = jnp.stack([jnp.where(placed, c.box[r], -1), jnp.where(placed, c.fill[r], -1),
                               status]).astype(jnp.int32)
            taken = c.taken.at[jnp.where(has, it, c.taken.shape[0])].set(gone | placed, mode="drop")
        t_new = jnp.where(has, t_att + jnp.where(placed & full, lp.box_change_s, 0.0), t_next)
        def place(a):  # the place fields of an attempt that placed nothing: NaN
            return a if sense is None else jnp.where(placed, a, jnp.nan)

        row_f = jnp.stack([t, t_pick, place(t_place), pick_xy[0] + b, pick_xy[1], place(slot[0] + b),
                           place(slot[1]), s1, place(s2)])
        return _WCarry(
            t=c.t.at[r].set(t_new),
            p=c.p.at[:, r].set(jnp.where(placed, slot, jnp.where(has, pick_xy, pr))),
            box=c.box.at[r].add(jnp.where(placed & full, 1, 0)),
            fill=c.fill.at[r].set(jnp.where(placed, jnp.where(full, 0, c.fill[r] + 1), c.fill[r])),
            busy=c.busy.at[r].add(jnp.where(has, t_att - t, 0.0)),
            t_end=c.t_end.at[r].set(jnp.where(has, t_att, c.t_end[r])),
            taker=c.taker.at[at].set(r.astype(jnp.int32), mode="drop"),
            rec_i=c.rec_i.at[at].set(row_i, mode="drop"),
            rec_f=c.rec_f.at[at].set(row_f.astype(dtype), mode="drop"),
            steps=c.steps + 1,
            overflow=overflow,
            taken=taken,
        )

    def cond(c: _WCarry):
        return jnp.isfinite(jnp.min(c.t)) & (c.steps < max_steps)

    c0 = _WCarry(
        t=jnp.zeros((k,), dtype),
        p=jnp.broadcast_to(jnp.asarray(params.start_xy_mm, dtype)[:, None], (2, k)),
        box=jnp.zeros((k,), jnp.int32), fill=jnp.zeros((k,), jnp.int32), busy=jnp.zeros((k,), dtype),
        t_end=jnp.zeros((k,), dtype),
        taker=jnp.full((n + pad,), -1, jnp.int32),
        rec_i=jnp.full((n + pad, 2 if sense is None else 3), -1, jnp.int32),
        rec_f=jnp.full((n + pad, 9), nan),
        steps=jnp.zeros((), jnp.int32), overflow=jnp.zeros((), bool),
        taken=None if sense is None else jnp.asarray(sense.taken, bool),
    )
    c = jax.lax.while_loop(cond, body, c0)
    last = _last_robot(owner, spec)
    taker, ri, rf = c.taker[:n], c.rec_i[:n], c.rec_f[:n]
    lost = taker < 0
    cross = cross_time(items_xy[:, 0] - base[last], params)
    return LineRun(
        robot=taker, box=ri[:, 0], slot=ri[:, 1], t_start=rf[:, 0], t_pick=rf[:, 1], t_place=rf[:, 2],
        pick_xy=rf[:, 3:5], place_xy=rf[:, 5:7], pick_path=rf[:, 7], place_path=rf[:, 8],
        # sensed: a track that placed nothing (not attempted, failed, phantom) gives its item up when it
        # leaves the window of the last robot that may take it, as an untaken item of the truth run
        lost_t=jnp.where(lost if sense is None else ri[:, 2] != PICKED, cross, inf), t_free=c.t_end,
        busy_s=c.busy, owner=owner, steps=c.steps,
        overflow=c.overflow, capped=jnp.isfinite(jnp.min(c.t)),
        status=None if sense is None else jnp.where(lost, EMPTY, ri[:, 2]),
    )


@functools.partial(jax.jit, static_argnames=("spec",))
def simulate_line_window_jit(items_xy, params, lp, *, spec):
    """Jitted :func:`simulate_line_window` (spec static)."""
    return simulate_line_window(items_xy, params, lp, spec)


@functools.partial(jax.jit, static_argnames=("spec",))
def simulate_line_beats_jit(layout_xy, params, lp, *, spec):
    """Jitted :func:`simulate_line_beats` (spec static)."""
    return simulate_line_beats(layout_xy, params, lp, spec)


def window_items_needed(x0_sorted: np.ndarray, length_mm: float) -> int:
    """The most items of a sorted stream within any ``length_mm`` of belt (closed at both
    ends): what the window scope's buffer must hold. Host side, exact."""
    x = np.asarray(x0_sorted, np.float64)
    if x.size == 0:
        return 0
    ends = np.searchsorted(x, x + length_mm, side="right")
    return int(np.max(ends - np.arange(x.size)))


def buffer_ladder(needed: int, minimum: int = 32) -> int:
    """The static buffer size for ``needed`` items: the next of 32, 48, 64, 96, 128, ...
    (a short ladder so that different streams share compiled programs)."""
    size = minimum
    while size < needed:
        size = size + size // 2 if (size & (size - 1)) == 0 else (size // 3) * 4
    return size
