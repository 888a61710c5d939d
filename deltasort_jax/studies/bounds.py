"""How much headroom does any pick-order planner have? Optimal and bounding beat times.

A beat fills the slots ``B_0 .. B_{N-1}`` in the fixed placement order (Fig. 5); a
planner only chooses which item goes into which slot. With the robot at ``B_{i-1}``
(the start point O for ``i = 0``) when it decides slot ``i``, the step lasts

    c_i = T(|B_{i-1} - p_i|) + pick_dwell + T(|p_i - B_i|) + place_dwell,

where ``T(d) = move_duration(d)`` is the bow move time (eqs. 2-3 and 17-20) and
``p_i`` the pick point (eq. 9: the item where the robot meets it).

* **Static belt** (speed 0): ``p_i`` is where the item lies, so ``c_i`` depends only on
  the slot and the item, and the beat time of *any* pick order is a sum of entries of
  one N x N matrix ``C[i, j]``. The exact best beat time over all N! orders is the
  linear assignment :func:`static_optimum` (``scipy.optimize.linear_sum_assignment``).
* **Moving belt**: ``C`` depends on when each slot starts. :func:`achievable_schedule`
  solves the assignment with item positions predicted at each slot's expected start
  time and replays it with the exact simulator (``order`` policy), which makes it an
  achievable beat time (an upper bound on the optimum). :func:`lower_bound` holds for
  every pick order (proof in its docstring). The optimum lies between the two.

Entry points for experiments: :func:`run` (``results/bounds.csv``) and
:func:`report_md`.
"""

from __future__ import annotations

import functools
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..engine.simulate import simulate_beat
from ..model.motion import MT_K, intercept_time, move_duration, reachable
from ..model.scene import ORDERS, Scene, load_scene, make_params

BIG_S = 1.0e6  # cost of an (slot, item) pair that no schedule can realise, s
PAPER_GAINS_PCT = {"GRS1": 5.18, "GES1": 9.87, "GRS2": 10.32, "GES2": 10.61}  # Table 2
ORDER_TAG = {"bottom_to_top": "1", "top_to_bottom": "2"}


# ---------------------------------------------------------------------------------
# one compiled single-beat evaluator per policy, shared by the analysis modules
# ---------------------------------------------------------------------------------
CHUNK = 256  # beats per compiled call (the flat batch is padded to a multiple)


class BeatSummary(NamedTuple):
    """Per-beat outputs of :func:`single_beats` (B beats, N slots).

    Fields:
        beat_time_s: (B,) s.  misses: (B,) lost items.  strokes_mm: (B,) bow path length.
        t_start_s: (B, N) when each slot's step started, s (NaN for an empty slot).
        item: (B, N) item placed in each slot (-1: empty).
        pick_xy: (B, N, 2) where each slot's item was picked, mm (NaN: empty).
    """

    beat_time_s: Any
    misses: Any
    strokes_mm: Any
    t_start_s: Any
    item: Any
    pick_xy: Any


def analysis_jit(fn, **kwargs):
    """``jax.jit`` for the analysis programs. On XLA:CPU the expensive LLVM passes are
    skipped: the single-beat program compiles in ~1.8 s instead of ~3 s with the same
    run time (measured on the 2-core CI machine); other backends use the defaults.
    Call it lazily (inside a function), so the backend is chosen after the CLI set
    the device count."""
    opts = {"xla_llvm_disable_expensive_passes": True} if jax.default_backend() == "cpu" else None
    return jax.jit(fn, compiler_options=opts, **kwargs)


@functools.cache
def _single_beats_fn(policy: str):
    def one(items_xy, params, priority):
        r = simulate_beat(items_xy, params, policy, priority=priority, wait=False)
        return BeatSummary(r.beat_time_s, r.misses, r.strokes_mm, r.events.t_start, r.events.item,
                           r.events.pick_xy)

    return analysis_jit(jax.vmap(one))


def stack_params(params_list):
    """Stack unbatched :class:`Params` into one batched along a new leading axis."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params_list)


def single_beats(layout_xy, params, policy: str, priority=None, progress=None) -> BeatSummary:
    """Simulate B independent single beats, each with its own parameters.

    One compiled program per policy whatever B (the flat batch is cut into chunks of
    :data:`CHUNK` beats, the last one padded), so sweeps over speeds, orders, lambda or
    whole candidate scenes never recompile.

    Args:
        layout_xy: (B, N, 2) beats, every item inside the workspace, mm.
        params: :class:`Params` with a leading axis B on every field (see
            :func:`stack_params`; ``jax.tree_util.tree_map`` + ``np.broadcast_to`` also
            works).
        policy: ``fs``, ``greedy_nc``, ``greedy`` or ``order``.
        priority: (B, N) ranks for ``order`` (default: item index).
        progress: optional tqdm bar, advanced by the beats of each chunk.
    Returns:
        :class:`BeatSummary` of numpy arrays.
    """
    layout = np.asarray(layout_xy)
    b, n, _ = layout.shape
    if priority is None:
        priority = np.broadcast_to(np.arange(n, dtype=np.int32), (b, n))
    priority = np.asarray(priority, np.int32)
    fn = _single_beats_fn(policy)
    outs = []
    for lo in range(0, b, CHUNK):
        idx = np.minimum(np.arange(lo, lo + CHUNK), b - 1)
        part = jax.tree_util.tree_map(lambda x, idx=idx: np.asarray(x)[idx], params)
        res = fn(layout[idx], part, priority[idx])
        m = min(CHUNK, b - lo)
        outs.append(jax.tree_util.tree_map(lambda y, m=m: np.asarray(y)[:m], res))
        if progress is not None:
            progress.update(m)
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)


def fs_beats(layout_xy, params, progress=None) -> BeatSummary:
    """FS on B single beats, evaluated as the ``order`` policy with the identity plan.

    Items are numbered by x ascending at t = 0 and all move alike, so "the available
    item with the smallest x" (FS) is "the available item with the lowest index": the
    two policies make the same choices (tested: equal events on random beats), and the
    analysis modules save one compiled program by sharing ``order``'s.
    """
    return single_beats(layout_xy, params, "order", None, progress)


# ---------------------------------------------------------------------------------
# cost matrices
# ---------------------------------------------------------------------------------
def previous_points(params):
    """(N, 2) where the robot is when it decides slot i: B_{i-1}, and O for i = 0."""
    start = jnp.asarray(params.start_xy_mm)[None, :]
    return jnp.concatenate([start, params.slots_mm[:-1]], axis=0)


def _move_time(ax, ay, bx, by, params):
    """T(S(|a - b|)): bow move duration between two points, s (broadcasting)."""
    return move_duration(jnp.sqrt((ax - bx) ** 2 + (ay - by) ** 2), params)


def two_move_time(px, py, params):
    """h[i, j](p) = T(|B_{i-1} - p|) + T(|p - B_i|) for pick points ``p = (px, py)``.

    Args:
        px, py: (N, N, ...) pick point of item j for slot i, mm.
    Returns:
        (N, N, ...) s, without the dwells.
    """
    shape = (-1,) + (1,) * (px.ndim - 1)  # slot axis first, broadcast over the rest
    prev = previous_points(params)
    slots = params.slots_mm
    pbx, pby = prev[:, 0].reshape(shape), prev[:, 1].reshape(shape)
    sbx, sby = slots[:, 0].reshape(shape), slots[:, 1].reshape(shape)
    return _move_time(pbx, pby, px, py, params) + _move_time(px, py, sbx, sby, params)


def static_cost_matrix(items_xy, params):
    """C[i, j]: duration of step i if it takes item j on a static belt, s.

    Args:
        items_xy: (N, 2) item positions, mm.
        params: :class:`deltasort_jax.model.scene.Params` (the belt speed is ignored).
    Returns:
        (N slots, N items) step durations including both dwells, s.
    """
    n = items_xy.shape[0]
    px = jnp.broadcast_to(items_xy[None, :, 0], (n, n))
    py = jnp.broadcast_to(items_xy[None, :, 1], (n, n))
    return two_move_time(px, py, params) + params.pick_dwell_s + params.place_dwell_s


def moving_cost_matrix(items_xy, params, t_start):
    """C[i, j]: exact duration of step i if it starts at ``t_start[i]`` and takes item j.

    Same laws as :func:`deltasort_jax.engine.simulate.beat_step`: the robot leaves
    ``B_{i-1}`` at ``t_start[i]``, meets the item (eq. 9, :func:`intercept_time`),
    dwells, carries it to ``B_i``, dwells. Pairs where the item cannot be met inside
    the workspace cost :data:`BIG_S`.

    Args:
        items_xy: (N, 2) item positions at t = 0 of the beat's clock, mm.
        t_start: (N,) start time of each slot's step, s.
    Returns:
        (N slots, N items) s.
    """
    n = items_xy.shape[0]
    prev = previous_points(params)
    v = params.belt_speed_mm_s
    x = items_xy[None, :, 0] - v * t_start[:, None]  # (N, N) item x at slot i's start
    y = jnp.broadcast_to(items_xy[None, :, 1], (n, n))
    frm = jnp.stack([prev[:, 0, None], prev[:, 1, None]])  # (2, N, 1)
    tau = intercept_time(frm, jnp.stack([x, y]), params)
    ok = reachable(frm, x, y, params)
    pick_x = x - v * tau
    slots = params.slots_mm
    t2 = _move_time(pick_x, y, slots[:, 0, None], slots[:, 1, None], params)
    cost = tau + params.pick_dwell_s + t2 + params.place_dwell_s
    return jnp.where(ok, cost, BIG_S)


def _assign(cost):
    """Linear assignment of each (N, N) matrix of a (K, N, N) stack.

    Returns:
        total (K,) minimal sum, s, and priority (K, N) int32: the slot assigned to each
        item (the ``order`` policy's rank).
    """
    cost = np.asarray(cost, dtype=np.float64)
    k, n, _ = cost.shape
    total = np.empty(k)
    priority = np.empty((k, n), np.int32)
    for b in range(k):  # scipy's Hungarian solver; ~50 us per 60 x 60 matrix
        rows, cols = linear_sum_assignment(cost[b])
        total[b] = cost[b][rows, cols].sum()
        priority[b, cols] = rows
    return total, priority


@functools.cache
def _cost_fns():
    return analysis_jit(jax.vmap(static_cost_matrix)), analysis_jit(jax.vmap(moving_cost_matrix))


def _static_costs(layout, params):
    return _cost_fns()[0](layout, params)


def _moving_costs(layout, params, t_start):
    return _cost_fns()[1](layout, params, t_start)


def _batched(params, b: int):
    """``params`` with a leading axis of length b (broadcast if it is unbatched)."""
    if np.ndim(params.belt_speed_mm_s) == 1:
        return params
    return jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (b,) + np.shape(x)), params)


def static_optimum(layout_xy, params):
    """Exact best beat time of each beat on a static belt (any pick order).

    Args:
        layout_xy: (B, N, 2) beats, mm.
        params: :class:`Params`, unbatched or with a leading axis B. The belt speed
            should be 0: then replaying ``priority`` with the ``order`` policy gives
            exactly ``beat_time_s`` (checked by the tests).
    Returns:
        beat_time_s (B,) and priority (B, N): the slot assigned to each item.
    """
    layout = np.asarray(layout_xy)
    return _assign(_static_costs(layout, _batched(params, layout.shape[0])))


def achievable_schedule(layout_xy, params, t_start, rounds: int = 3):
    """An achievable pick order on a moving belt, from assignments at predicted times.

    Round r solves the assignment of :func:`moving_cost_matrix` with the slot start
    times of round r - 1 (``t_start`` for round 0, e.g. the FS run's), replays the
    plan with the exact simulator (``order`` policy) and takes its actual start times
    for the next round. The best replayed plan without a lost item is kept.

    Args:
        layout_xy: (B, N, 2) single beats, mm.
        params: :class:`Params`, unbatched or with a leading axis B.
        t_start: (B, N) initial guess of each slot's start time, s.
        rounds: assignment-replay rounds (>= 1).
    Returns:
        beat_time_s (B,) of the best replayed plan (inf if every plan lost an item)
        and priority (B, N) of that plan.
    """
    if rounds < 1:
        raise ValueError(f"rounds must be >= 1, got {rounds}")
    layout = np.asarray(layout_xy)
    b, n, _ = layout.shape
    params = _batched(params, b)
    best = np.full(b, np.inf)
    best_pri = np.tile(np.arange(n, dtype=np.int32), (b, 1))
    ts = np.asarray(t_start)
    for _ in range(rounds):
        _, pri = _assign(_moving_costs(layout, params, ts))
        res = single_beats(layout, params, "order", pri)
        bt = np.asarray(res.beat_time_s, np.float64)
        better = (res.misses == 0) & (bt < best)
        best = np.where(better, bt, best)
        best_pri = np.where(better[:, None], pri, best_pri)
        ts = np.where(np.isfinite(res.t_start_s), res.t_start_s, ts)
    return best, best_pri


# ---------------------------------------------------------------------------------
# lower bound for any pick order on a moving belt
# ---------------------------------------------------------------------------------
def lipschitz_two_moves(params):
    """A Lipschitz constant (s/mm) of ``x -> h[i, j]((x, y_j))`` (:func:`two_move_time`).

    ``|d/dx |p - B|| <= 1``; ``dS/dd <= 1`` (eqs. 2-3); ``S >= 2h`` for every d, and the
    motion law's ``dT/dS`` is ``1/v_max`` on the cruise branch and
    ``1/sqrt(k a_max S) <= 1/sqrt(k a_max 2h)`` on the short branch. Two moves: x2.
    """
    slope = jnp.maximum(1.0 / params.v_max_mm_s, 1.0 / jnp.sqrt(MT_K * params.a_max_mm_s2 * 2.0 * params.h_mm))
    return 2.0 * slope


def _pick_x(items_xy, params, t):
    """Pick x of item j for slot i if slot i's step starts at ``t[i]``: (N, N), mm."""
    n = items_xy.shape[0]
    prev = previous_points(params)
    v = params.belt_speed_mm_s
    x = items_xy[None, :, 0] - v * t[:, None]
    y = jnp.broadcast_to(items_xy[None, :, 1], (n, n))
    frm = jnp.stack([prev[:, 0, None], prev[:, 1, None]])
    tau = intercept_time(frm, jnp.stack([x, y]), params)
    return x - v * tau


def _interval_min(items_xy, params, p_lo, p_hi, grid: int):
    """A guaranteed lower bound of ``min_{x in [p_lo, p_hi]} h[i, j]((x, y_j))``.

    The minimum over ``grid`` equally spaced points minus ``L * spacing / 2`` (L from
    :func:`lipschitz_two_moves`): every x of the interval lies within half a spacing
    of a grid point. Exact when ``p_lo == p_hi`` (static belt).
    """
    u = jnp.linspace(0.0, 1.0, grid, dtype=p_lo.dtype)
    px = p_lo[..., None] + (p_hi - p_lo)[..., None] * u
    py = jnp.broadcast_to(items_xy[None, :, 1, None], px.shape)
    h = two_move_time(px, py, params)
    slack = lipschitz_two_moves(params) * (p_hi - p_lo) / (2.0 * (grid - 1))
    return jnp.min(h, axis=-1) - slack


def lower_bound_costs(items_xy, params, upper_s, rounds: int = 3, grid: int = 33):
    """Per-(slot, item) lower bounds whose assignment bounds every pick order's beat time.

    Let ``T*`` be the best beat time over all pick orders that fill every slot, and
    ``upper_s >= T*`` (any replayed schedule without a lost item qualifies). Take an
    optimal order, with slot i started at ``t_i`` from ``B_{i-1}`` and item
    ``sigma(i)`` picked at ``p_i``. Its step i lasts ``c_i >= h[i, sigma(i)](p_i) + dwells``
    (:func:`two_move_time`; ``>`` only if the robot waited for an item to enter).

    *Windows.* Suppose ``m_k`` bounds every step k from below. Then
    ``t_i >= lo_i = sum_{k<i} m_k`` (the clock starts at 0 and steps are sequential)
    and ``t_i <= hi_i = upper_s - sum_{k>=i} m_k`` (the remaining steps still have to
    fit into ``T* <= upper_s``). Round 0 uses ``[0, upper_s]``.

    *Pick intervals.* Items move at -v along x and the pick x of item j started at t,
    ``x_j - v (t + tau(t))``, decreases in t (``|d tau/dt| < 1`` under the contraction
    that scene validation enforces), so a start in ``[lo_i, hi_i]`` picks item j in
    ``[max(x_min, x(hi_i)), x(lo_i)]``; an empty interval means no optimal order can
    give item j to slot i (cost :data:`BIG_S`).

    *Costs.* ``w[i, j] = min over that interval of h[i, j] + dwells``, bounded from
    below by :func:`_interval_min` (grid + Lipschitz slack), is ``<= c_i`` for
    ``j = sigma(i)``. So ``m_i = min_j w[i, j]`` again bounds step i from below and
    the windows can be narrowed; this is repeated ``rounds`` times (each round's
    windows still contain the optimal order's ``t_i``, by induction; they are
    intersected with the previous ones).

    *Bound.* ``T* >= sum_i c_i >= sum_i w[i, sigma(i)] >= min_pi sum_i w[i, pi(i)]``,
    the linear assignment of ``w``. Every simulated policy that loses no item has a
    beat time ``>= T*``, so none beats the bound. On a static belt every interval is
    a point and the bound equals :func:`static_optimum`.

    Args:
        items_xy: (N, 2) one single beat at t = 0, mm.
        params: :class:`Params` (unbatched).
        upper_s: () an achievable beat time of this beat, s (``inf`` is allowed:
            then only the lower windows narrow anything).
        rounds: window-narrowing rounds (static).
        grid: points per pick interval (static, >= 2).
    Returns:
        (N slots, N items) cost matrix, s; its assignment is the lower bound.
    """
    dtype = items_xy.dtype
    n = items_xy.shape[0]
    dwell = params.pick_dwell_s + params.place_dwell_s
    finite_ub = jnp.isfinite(upper_s)

    def costs(lo, hi):
        p_hi = _pick_x(items_xy, params, lo)
        p_far = jnp.where(finite_ub, _pick_x(items_xy, params, hi), params.x_min_mm)
        p_lo = jnp.maximum(p_far, params.x_min_mm)
        p_hi = jnp.maximum(p_hi, p_lo)
        feasible = p_hi > params.x_min_mm
        return jnp.where(feasible, _interval_min(items_xy, params, p_lo, p_hi, grid) + dwell, BIG_S)

    def narrow(_, window):
        lo, hi = window
        m = jnp.min(costs(lo, hi), axis=1)
        new_lo = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(m)[:-1]])
        new_hi = upper_s - jnp.cumsum(m[::-1])[::-1]
        lo = jnp.maximum(lo, new_lo)
        hi = jnp.where(finite_ub, jnp.maximum(jnp.minimum(hi, new_hi), lo), hi)
        return lo, hi

    lo = jnp.zeros(n, dtype)
    hi = jnp.where(finite_ub, jnp.full(n, upper_s, dtype), jnp.zeros(n, dtype))
    lo, hi = jax.lax.fori_loop(0, rounds, narrow, (lo, hi))
    return costs(lo, hi)


@functools.cache
def _lower_bound_fn(rounds: int, grid: int):
    def batch(layout_xy, params, upper_s):
        return jax.lax.map(lambda a: lower_bound_costs(a[0], a[1], a[2], rounds, grid),
                           (layout_xy, params, upper_s))

    return analysis_jit(batch)


def lower_bound(layout_xy, params, upper_s, rounds: int = 3, grid: int = 33):
    """Lower bound on the beat time of every pick order (see :func:`lower_bound_costs`).

    Args:
        layout_xy: (B, N, 2) single beats, mm.
        params: :class:`Params`, unbatched or with a leading axis B.
        upper_s: (B,) achievable beat times (e.g. from :func:`achievable_schedule`).
    Returns:
        (B,) s. A tolerance for the simulator's rounding is subtracted
        (N * 1e-9 s in float64, N * 1e-5 s in float32).
    """
    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    layout = np.asarray(layout_xy)
    b, n, _ = layout.shape
    params = _batched(params, b)
    dtype = np.asarray(params.slots_mm).dtype
    w = _lower_bound_fn(rounds, grid)(layout, params, np.asarray(upper_s, dtype))
    total, _ = _assign(w)
    return total - rounding_tol(n, dtype)


def rounding_tol(n: int, dtype) -> float:
    """Slack for the simulator's rounding over n steps, s."""
    return n * (1e-9 if np.dtype(dtype) == np.float64 else 1e-5)


# ---------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------
def mean_ci(values, level: float = 0.95):
    """Mean and two-sided t confidence interval of a sample: (mean, lo, hi)."""
    from scipy import stats

    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(v.mean())
    if v.size < 2:
        return (m, math.nan, math.nan)
    half = float(stats.t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return (m, m - half, m + half)


def gain_pct(baseline, other):
    """Per-beat gain of ``other`` over ``baseline``: (BT_base - BT_other) / BT_base * 100."""
    b = np.asarray(baseline, np.float64)
    return (b - np.asarray(other, np.float64)) / b * 100.0


# ---------------------------------------------------------------------------------
# the experiment
# ---------------------------------------------------------------------------------
def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def evaluate_bounds(scene: Scene, layout, speeds=(0.0, 7.0), ga_beats: int = 0, ga_config=None,
                    seed: int = 0, rounds: int = 3, grid: int = 33, progress: bool = False,
                    ga_speeds=(0.0,), return_ga_history: bool = False):
    """FS, GRS-NC, GRS, (GES), the optimum / achievable schedule and the lower bound.

    GRS-NC is the ``greedy`` policy with lambda = 0 (eq. 11 without its cost term is
    eq. 8, the ``greedy_nc`` cost), so both share one compiled program.

    Args:
        scene: the scene.
        layout: (K, N, 2) single beats (every item inside the workspace).
        speeds: belt speeds, mm/s (0 = static: the assignment optimum is exact).
        ga_beats: plan the first ``ga_beats`` beats with the GA too (0: no GA), at the
            belt speeds ``ga_speeds``.
        ga_config: :class:`deltasort_jax.planners.ga.GAConfig` (default: the paper's 100 x 300).
    Returns:
        a pandas DataFrame, one row per (order, speed, beat); with
        ``return_ga_history`` also the GA's best-so-far fitness per generation (or None).
    """
    import pandas as pd

    dtype = _dtype()
    layout = np.asarray(layout, dtype)
    k, n, _ = layout.shape
    jobs = [(o, float(v)) for o in ORDERS for v in speeds]
    flat = np.concatenate([layout] * len(jobs))
    params = stack_params([make_params(scene, o, v, dtype=dtype) for o, v in jobs for _ in range(k)])
    params_nc = params._replace(lam=np.zeros_like(params.lam))
    bar = _bar(len(flat) * 5, "bounds", progress)
    fs = fs_beats(flat, params, progress=bar)
    gnc = single_beats(flat, params_nc, "greedy", progress=bar)
    gr = single_beats(flat, params, "greedy", progress=bar)
    speed = np.asarray(params.belt_speed_mm_s, np.float64)
    static = speed == 0.0
    # static beats: the exact optimum; moving beats: assignment at predicted times
    opt = np.full(len(flat), np.nan)
    achieved = np.full(len(flat), np.nan)
    if static.any():
        sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[static], params)
        opt_s, pri = static_optimum(flat[static], sub)
        opt[static] = opt_s
        achieved[static] = single_beats(flat[static], sub, "order", pri).beat_time_s
    moving = ~static
    lb = opt - rounding_tol(n, dtype)
    bar.update(len(flat))
    if moving.any():
        sub = jax.tree_util.tree_map(lambda x: np.asarray(x)[moving], params)
        ach, _ = achievable_schedule(flat[moving], sub, fs.t_start_s[moving], rounds=rounds)
        achieved[moving] = ach
        no_miss = lambda r: np.where(r.misses[moving] == 0, r.beat_time_s[moving], np.inf)
        upper = np.min(np.stack([ach, no_miss(fs), no_miss(gnc), no_miss(gr)]), axis=0)
        lb[moving] = lower_bound(flat[moving], sub, upper, rounds=rounds, grid=grid)
    bar.update(len(flat))
    ga = np.full(len(flat), np.nan)
    ga_hist = []
    if ga_beats > 0:
        for j, (o, v) in enumerate(jobs):
            if v not in ga_speeds:
                continue
            p1 = make_params(scene, o, v, dtype=dtype)
            bt, hist = _ga_beat_times(layout[:ga_beats], p1, ga_config, seed)
            ga[j * k: j * k + ga_beats] = bt
            for b in range(ga_beats):
                ga_hist.append(pd.DataFrame({"order": o, "belt_speed_mm_s": v, "beat": b,
                                             "generation": np.arange(1, hist.shape[1] + 1),
                                             "best_fitness_s": hist[b]}))
    best_known = np.nanmin(np.stack([achieved, fs.beat_time_s, gnc.beat_time_s, gr.beat_time_s, ga]), axis=0)
    bar.close()
    order = np.repeat([o for o, _ in jobs], k)
    frame = pd.DataFrame({
        "beat": np.tile(np.arange(k), len(jobs)),
        "order": order,
        "belt_speed_mm_s": speed,
        "bt_fs_s": fs.beat_time_s, "bt_greedy_nc_s": gnc.beat_time_s, "bt_greedy_s": gr.beat_time_s,
        "bt_ga_s": ga, "bt_opt_exact_s": opt, "bt_assignment_s": achieved,
        "bt_best_known_s": best_known, "bt_lower_bound_s": lb,
        "misses_fs": fs.misses, "misses_greedy_nc": gnc.misses, "misses_greedy": gr.misses,
    })
    history = pd.concat(ga_hist, ignore_index=True) if ga_hist else None
    return (frame, history) if return_ga_history else frame


def _ga_beat_times(layout, params, ga_config, seed):
    from ..planners import ga as ga_mod

    cfg = ga_config or ga_mod.GAConfig()
    res = ga_mod.plan_run(jax.random.PRNGKey(seed), layout, params, cfg, mode="single")
    bt = np.asarray(res.beat_time_s, np.float64)
    return np.where(np.asarray(res.misses) == 0, bt, np.nan), np.asarray(res.history, np.float64)


def ga_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("deltasort_jax.planners.ga") is not None


def _bar(total, desc, progress):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not progress, leave=False)


def summarize(df):
    """Gains with 95 % CIs per order and speed (JSON-able dict)."""
    out = {}
    for (order, speed), g in df.groupby(["order", "belt_speed_mm_s"], sort=False):
        tag = ORDER_TAG[order]
        key = f"{tag}@{speed:g}"
        fs = g["bt_fs_s"].to_numpy()
        d = {"order": order, "belt_speed_mm_s": float(speed), "beats": int(len(g)),
             "mean_bt_fs_s": float(fs.mean())}
        cols = {"greedy_nc": "bt_greedy_nc_s", "greedy": "bt_greedy_s", "ga": "bt_ga_s",
                "assignment": "bt_assignment_s", "best_known": "bt_best_known_s",
                "lower_bound": "bt_lower_bound_s", "opt_exact": "bt_opt_exact_s"}
        for name, col in cols.items():
            vals = g[col].to_numpy()
            if not np.isfinite(vals).any():
                continue
            sel = np.isfinite(vals)
            m, lo, hi = mean_ci(gain_pct(fs[sel], vals[sel]))
            d[f"mean_bt_{name}_s"] = float(np.nanmean(vals))
            d[f"gain_{name}_pct"] = [m, lo, hi]
            if name == "ga":
                d["ga_beats"] = int(sel.sum())
                ref = g["bt_opt_exact_s"].to_numpy()[sel]
                if np.isfinite(ref).all():
                    d["gain_opt_on_ga_beats_pct"] = mean_ci(gain_pct(fs[sel], ref))[0]
        d["share_beats_grs_equals_grs_nc"] = float(np.mean(np.isclose(g["bt_greedy_s"], g["bt_greedy_nc_s"],
                                                                     rtol=0, atol=1e-9)))
        if "bt_lower_bound_s" in g and np.isfinite(g["bt_lower_bound_s"]).all():
            gap = (g["bt_best_known_s"] - g["bt_lower_bound_s"]).to_numpy()
            d["mean_gap_best_known_minus_lb_s"] = float(gap.mean())
        out[key] = d
    return out


def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, beats: int | None = None,
        ga_beats: int | None = None) -> dict:
    """Bounds experiment: ``out_dir/bounds.csv`` (one row per beat, order and speed) and
    ``out_dir/bounds_summary.json``.

    Args:
        out_dir: output folder.
        quick: 12 beats, no GA (else 200 beats, and the GA with the paper's 100 x 300 on 4
            of them at speed 0; its convergence goes to ``bounds_ga_history.csv``).
        seed: layouts ``random_beats(PRNGKey(seed))``; GA key ``PRNGKey(seed)``.
        scene: scene file or preset name (default ``paper``).
        beats, ga_beats: override the sample sizes.
    """
    from ..model.layouts import random_beats

    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    n_beats = beats if beats is not None else (12 if quick else 200)
    n_ga = ga_beats if ga_beats is not None else (0 if quick else 4)
    if n_beats < 1:
        raise ValueError(f"beats must be >= 1, got {n_beats}")
    if not 0 <= n_ga <= n_beats:
        raise ValueError(f"ga_beats must be in [0, beats={n_beats}], got {n_ga}")
    if n_ga and not ga_available():
        n_ga = 0
    layout = random_beats(jax.random.PRNGKey(seed), sc, n_beats, dtype=_dtype())
    df, hist = evaluate_bounds(sc, layout, ga_beats=n_ga, seed=seed, progress=progress, return_ga_history=True)
    df.to_csv(out / "bounds.csv", index=False, float_format="%.6f")
    if hist is not None:
        hist.to_csv(out / "bounds_ga_history.csv", index=False, float_format="%.6f")
    summary = {"scene": sc.name, "seed": seed, "quick": quick, "beats": n_beats, "ga_beats": n_ga,
               "lambda": sc.lambda_,
               "results": summarize(df), "paper_gain_pct": PAPER_GAINS_PCT,
               "wall_s": round(time.perf_counter() - t0, 2)}
    (out / "bounds_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def _fmt_ci(x):
    m, lo, hi = x
    return f"{m:.2f} [{lo:.2f}, {hi:.2f}]" if np.isfinite(lo) else f"{m:.2f}"


def report_md(out_dir) -> str:
    """Markdown section built from ``bounds_summary.json``."""
    path = Path(out_dir) / "bounds_summary.json"
    if not path.exists():
        return "## Optimal bounds\n\n(bounds_summary.json not found: run `deltasort bound` first.)\n"
    s = json.loads(path.read_text())
    res = s["results"]
    lines = [
        "## How much headroom has any planner? (optimal bounds)",
        "",
        f"Scene `{s['scene']}`, {s['beats']} random single beats (seed {s['seed']}), the same layouts for "
        "every method. Gains are `(BT_FS - BT_X) / BT_FS` in %, mean over beats with a 95 % t-interval. "
        "At speed 0 the assignment optimum is the exact best beat time over all 60! pick orders; at "
        "7 mm/s the optimum lies between the best achieved schedule and the lower bound.",
        "",
        "| order | belt mm/s | BT FS s | GRS-NC gain % | GRS gain % | GES gain % | optimum / best achieved gain % "
        "| lower-bound gain % (max possible) | paper GRS / GES % |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for d in res.values():
        tag = ORDER_TAG[d["order"]]
        ga = "n/a"
        if "gain_ga_pct" in d:
            ga = _fmt_ci(d["gain_ga_pct"]) + f" (n={d['ga_beats']}"
            ga += f"; optimum on them {d['gain_opt_on_ga_beats_pct']:.2f})" if "gain_opt_on_ga_beats_pct" in d else ")"
        best = d.get("gain_opt_exact_pct", d.get("gain_best_known_pct"))
        lines.append(
            f"| {d['order']} | {d['belt_speed_mm_s']:g} | {d['mean_bt_fs_s']:.3f} | "
            f"{_fmt_ci(d['gain_greedy_nc_pct'])} | {_fmt_ci(d['gain_greedy_pct'])} | {ga} | "
            f"{_fmt_ci(best)} | {_fmt_ci(d['gain_lower_bound_pct'])} | "
            f"{PAPER_GAINS_PCT['GRS' + tag]:.2f} / {PAPER_GAINS_PCT['GES' + tag]:.2f} |"
        )
    lines.append("")
    for d in res.values():
        tag = ORDER_TAG[d["order"]]
        ub = d["gain_lower_bound_pct"][0]
        paper = PAPER_GAINS_PCT["GRS" + tag]
        verdict = "within" if ub >= paper else "beyond"
        lines.append(
            f"- Order {tag} at {d['belt_speed_mm_s']:g} mm/s: no pick order can gain more than "
            f"{ub:.2f} % over FS on average in this scene (lower bound), so the paper's GRS{tag} gain of "
            f"{paper:.2f} % is {verdict} reach; our GRS gains {d['gain_greedy_pct'][0]:.2f} %. GRS (lambda = "
            f"{s.get('lambda', 100):g}) and GRS-NC give the same beat time in "
            f"{100 * d['share_beats_grs_equals_grs_nc']:.0f} % of the beats (f of eq. 12 is 0 for x >= 0, and a "
            "single beat's items rarely pass x = 0)."
        )
    lines.append("")
    return "\n".join(lines)
