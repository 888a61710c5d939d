"""Exact assignment planning: the best pick order of a beat as a linear assignment.

A beat fills the slots ``B_0 .. B_{N-1}`` in the fixed placement order (Fig. 5); a
planner only chooses which item goes into which slot. With the robot at ``B_{i-1}``
(the start point O for ``i = 0``) when it decides slot ``i``, the step lasts

    c_i = T(|B_{i-1} - p_i|) + pick_dwell + T(|p_i - B_i|) + place_dwell,

where ``T(d) = move_duration(d)`` is the bow move time (eqs. 2-3 and 17-20) and
``p_i`` the pick point (eq. 9: the item where the robot meets it).

* **Static belt** (speed 0): ``p_i`` is where the item lies, so ``c_i`` depends only on
  the slot and the item, and the beat time of *any* pick order is a sum of entries of
  one N x N matrix ``C[i, j]`` (:func:`static_cost_matrix`). The exact best beat time
  over all N! orders is the linear assignment :func:`static_optimum`
  (``scipy.optimize.linear_sum_assignment``, :func:`assign`).
* **Moving belt**: ``C`` depends on when each slot starts. :func:`achievable_schedule`
  solves the assignment with item positions predicted at each slot's expected start
  time (:func:`moving_cost_matrix`) and replays it with the exact simulator (``order``
  policy), which makes it an achievable beat time (an upper bound on the optimum).
  :func:`lower_bound` holds for every pick order (proof in :func:`lower_bound_costs`).
  The optimum lies between the two.

Cost matrices are computed per beat (pure functions of one beat's items and
parameters) and batched by :func:`deltasort_jax.runtime.parallel.batch_apply`.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

from ..model.motion import contraction_slope, intercept_time, move_duration, reachable
from ..runtime.evaluate import broadcast_params, single_beats
from ..runtime.parallel import batch_apply

BIG_S = 1.0e6  # cost of a (slot, item) pair that no schedule can realise, s
# beats per compiled chunk; the programs run on one device (their values are those of
# the committed results: XLA's partitioned programs round some sums differently)
COST_CHUNK = 256  # cost matrices, one fixed width (one program whatever the batch size)
# lower-bound matrices, one beat after the other ((N, N, grid) intermediates per beat),
# chunk widths from the ladder (a beat costs ~10 ms: small batches stay small)
BOUND_CHUNK = 64


# ---------------------------------------------------------------------------------
# cost matrices of one beat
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
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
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
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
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


# ---------------------------------------------------------------------------------
# batched matrices and their assignments
# ---------------------------------------------------------------------------------
def assign(cost):
    """Linear assignment of each (N, N) matrix of a (K, N, N) stack (scipy's solver,
    ~50 us per 60 x 60 matrix), in float64.

    Returns:
        total (K,) minimal sum, s, and priority (K, N) int32: the slot assigned to each
        item (the ``order`` policy's rank).
    """
    cost = np.asarray(cost, dtype=np.float64)
    k, n, _ = cost.shape
    total = np.empty(k)
    priority = np.empty((k, n), np.int32)
    for b in range(k):
        rows, cols = linear_sum_assignment(cost[b])
        total[b] = cost[b][rows, cols].sum()
        priority[b, cols] = rows
    return total, priority


def static_costs(layout_xy, params):
    """:func:`static_cost_matrix` of B beats: (B, N, N) s (NumPy).

    Args:
        layout_xy: (B, N, 2) beats, mm.
        params: :class:`Params` with a leading axis B (:func:`broadcast_params`).
    """
    return batch_apply(static_cost_matrix, (np.asarray(layout_xy), params), chunk_size=COST_CHUNK,
                       fast_compile=True, min_chunk=COST_CHUNK, devices=1)


def moving_costs(layout_xy, params, t_start):
    """:func:`moving_cost_matrix` of B beats: (B, N, N) s (NumPy); ``t_start`` (B, N)."""
    return batch_apply(moving_cost_matrix, (np.asarray(layout_xy), params, np.asarray(t_start)),
                       chunk_size=COST_CHUNK, fast_compile=True, min_chunk=COST_CHUNK, devices=1)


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
    return assign(static_costs(layout, broadcast_params(params, layout.shape[0])))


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
    params = broadcast_params(params, b)
    best = np.full(b, np.inf)
    best_pri = np.tile(np.arange(n, dtype=np.int32), (b, 1))
    ts = np.asarray(t_start)
    for _ in range(rounds):
        _, pri = assign(moving_costs(layout, params, ts))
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

    ``|d/dx |p - B|| <= 1`` and each move's duration changes by at most
    :func:`deltasort_jax.model.motion.contraction_slope` s per mm; two moves: x2.
    """
    return 2.0 * contraction_slope(params.v_max_mm_s, params.a_max_mm_s2, params.h_mm)


def pick_x(items_xy, params, t):
    """Pick x of item j for slot i if slot i's step starts at ``t[i]``: (N, N), mm."""
    n = items_xy.shape[0]
    prev = previous_points(params)
    v = params.belt_speed_mm_s
    x = items_xy[None, :, 0] - v * t[:, None]
    y = jnp.broadcast_to(items_xy[None, :, 1], (n, n))
    frm = jnp.stack([prev[:, 0, None], prev[:, 1, None]])
    tau = intercept_time(frm, jnp.stack([x, y]), params)
    return x - v * tau


def interval_min(items_xy, params, p_lo, p_hi, grid: int):
    """A guaranteed lower bound of ``min_{x in [p_lo, p_hi]} h[i, j]((x, y_j))``.

    The minimum over ``grid`` equally spaced points minus ``L * spacing / 2`` (L from
    :func:`lipschitz_two_moves`): every x of the interval lies within half a spacing
    of a grid point. Exact when ``p_lo == p_hi`` (static belt).

    Args:
        items_xy: (N, 2) items at t = 0, mm.
        p_lo, p_hi: (N, N) pick-x interval of item j for slot i, mm.
        grid: points per interval (static, >= 2).
    Returns:
        (N, N) s.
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
    below by :func:`interval_min` (grid + Lipschitz slack), is ``<= c_i`` for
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
        p_hi = pick_x(items_xy, params, lo)
        p_far = jnp.where(finite_ub, pick_x(items_xy, params, hi), params.x_min_mm)
        p_lo = jnp.maximum(p_far, params.x_min_mm)
        p_hi = jnp.maximum(p_hi, p_lo)
        feasible = p_hi > params.x_min_mm
        return jnp.where(feasible, interval_min(items_xy, params, p_lo, p_hi, grid) + dwell, BIG_S)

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
    """Per-beat :func:`lower_bound_costs` with static ``rounds`` and ``grid`` (one
    object per pair, so its programs are reused)."""
    return functools.partial(lower_bound_costs, rounds=rounds, grid=grid)


def rounding_tol(n: int, dtype) -> float:
    """Slack for the simulator's rounding over n steps, s."""
    return n * (1e-9 if np.dtype(dtype) == np.float64 else 1e-5)


def lower_bound(layout_xy, params, upper_s, rounds: int = 3, grid: int = 33):
    """Lower bound on the beat time of every pick order (see :func:`lower_bound_costs`).

    Args:
        layout_xy: (B, N, 2) single beats, mm.
        params: :class:`Params`, unbatched or with a leading axis B.
        upper_s: (B,) achievable beat times (e.g. from :func:`achievable_schedule`).
        rounds: window-narrowing rounds (>= 0).
        grid: points per pick interval (>= 2).
    Returns:
        (B,) s. A tolerance for the simulator's rounding is subtracted
        (:func:`rounding_tol`: N * 1e-9 s in float64, N * 1e-5 s in float32).
    """
    if grid < 2:
        raise ValueError(f"grid must be >= 2, got {grid}")
    if rounds < 0:
        raise ValueError(f"rounds must be >= 0, got {rounds}")
    layout = np.asarray(layout_xy)
    b, n, _ = layout.shape
    params = broadcast_params(params, b)
    dtype = np.asarray(params.slots_mm).dtype
    w = batch_apply(_lower_bound_fn(rounds, grid), (layout, params, np.asarray(upper_s, dtype)),
                    chunk_size=BOUND_CHUNK, fast_compile=True, devices=1, vectorize=False)
    total, _ = assign(w)
    return total - rounding_tol(n, dtype)
