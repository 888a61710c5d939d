"""Batched evaluation: many independent beats or runs, each with its own parameters.

The studies sweep whole grids at once -- belt speeds, placement orders, lambda, plans,
candidate scenes -- by giving every beat (or run) its own :class:`Params`: each field
gets a leading batch axis (:func:`stack_params`, :func:`broadcast_params`) and the
batch goes through :func:`deltasort_jax.runtime.parallel.batch_apply`, which compiles
one program per policy and chunk width of its fixed ladder, whatever values the
parameters take and whatever the batch size.

* :func:`single_beats` -- independent single beats (Tables 2-3's setting) with any
  policy; :func:`fs_beats` runs FS as the ``order`` policy's identity plan.
* :func:`continuous_runs` -- continuous runs of K beats on one clock (Table 4's
  setting), each drawing its stream from a shared set.
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine import soft
from ..engine.policies import get_policy
from ..engine.simulate import simulate_beat, simulate_beats, simulate_run
from ..model.scene import Params
from .parallel import batch_apply

# examples per compiled chunk, one fixed width each: a beat or run is cheap next to a
# compile, so every batch size shares one program per policy
BEAT_CHUNK = 256  # single beats
RUN_CHUNK = 32  # continuous runs
SOFT_RUN_CHUNK = 8  # soft (differentiable) runs per compiled chunk (one fixed width: one program per policy)


class BeatSummary(NamedTuple):
    """Per-beat outputs of :func:`single_beats` (B beats, N slots).

    Fields:
        beat_time_s: (B,) s.
        misses: (B,) items lost.
        strokes_mm: (B,) total bow path length, mm.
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


class RunSummary(NamedTuple):
    """Per-run outputs of :func:`continuous_runs` (B runs of K beats).

    Fields:
        misses: (B,) items lost over the run.
        total_time_s: (B,) end of the last beat, s.
        mean_beat_time_s: (B,) s.
    """

    misses: Any
    total_time_s: Any
    mean_beat_time_s: Any


def stack_params(params_list) -> Params:
    """Stack unbatched :class:`Params` into one with a new leading axis (NumPy)."""
    return jax.tree_util.tree_map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *params_list)


def broadcast_params(params: Params, b: int) -> Params:
    """``params`` with a leading axis of length ``b``: unchanged if it already has one
    (a batched belt speed), else every field broadcast (NumPy views, no copy)."""
    if np.ndim(params.belt_speed_mm_s) == 1:
        return params
    return jax.tree_util.tree_map(lambda x: np.broadcast_to(np.asarray(x), (b,) + np.shape(x)), params)


@functools.cache
def beat_summary_fn(policy: str):
    """``(fn, vectorize)`` for :func:`~deltasort_jax.runtime.parallel.batch_apply`: the
    :class:`BeatSummary` of single beats. For a policy that is ``item_major``
    (:class:`~deltasort_jax.engine.policies.Policy`: the built-ins) ``fn(layouts (b, N, 2),
    params (b, ...), priority (b, N))`` simulates the b beats item-major
    (:func:`~deltasort_jax.engine.simulate.simulate_beats`, ``vectorize="batched"``); for
    any other (a plugin whose cost function may reduce along its last axis) one beat per
    ``vmap`` lane (:func:`~deltasort_jax.engine.simulate.simulate_beat`). One object per
    policy, so ``batch_apply`` reuses its programs."""

    def summary(r):
        return BeatSummary(r.beat_time_s, r.misses, r.strokes_mm, r.events.t_start, r.events.item,
                           r.events.pick_xy)

    if get_policy(policy).item_major:
        return (lambda layouts, params, priority:
                summary(simulate_beats(layouts, params, policy, priority=priority))), "batched"
    return (lambda items_xy, params, priority:
            summary(simulate_beat(items_xy, params, policy, priority=priority, wait=False))), True


def single_beats(layout_xy, params: Params, policy: str, priority=None, progress=None) -> BeatSummary:
    """Simulate B independent single beats, each with its own parameters.

    Args:
        layout_xy: (B, N, 2) beats, every item inside the workspace, mm.
        params: :class:`Params` with a leading axis B on every field
            (:func:`stack_params`, :func:`broadcast_params`).
        policy: a registered policy name (:mod:`deltasort_jax.engine.policies`).
        priority: (B, N) ranks for ``order`` (default: item index).
        progress: optional ``progress(n)``, called with the beats of each finished
            chunk (e.g. a tqdm bar's ``update``).
    Returns:
        :class:`BeatSummary` of numpy arrays.
    """
    layout = np.asarray(layout_xy)
    b, n, _ = layout.shape
    if priority is None:
        priority = np.broadcast_to(np.arange(n, dtype=np.int32), (b, n))
    priority = np.asarray(priority, np.int32)
    fn, vectorize = beat_summary_fn(policy)
    return batch_apply(fn, (layout, params, priority), chunk_size=BEAT_CHUNK,
                       progress=progress, fast_compile=True, min_chunk=BEAT_CHUNK, devices=1,
                       vectorize=vectorize)


def fs_beats(layout_xy, params: Params, progress=None) -> BeatSummary:
    """FS on B single beats, evaluated as the ``order`` policy with the identity plan.

    Items are numbered by x ascending at t = 0 and all move alike, so "the available
    item with the smallest x" (FS) is "the available item with the lowest index": the
    two policies make the same choices (tested: equal events on random beats), and the
    studies save one compiled program by sharing ``order``'s.
    """
    return single_beats(layout_xy, params, "order", None, progress)


@functools.cache
def run_summary_fn(policy: str):
    """Per-example function ``fn(stream_index (), params, streams (S, K, N, 2)) ->``
    :class:`RunSummary` of one continuous run of stream ``streams[stream_index]``."""

    def one(stream_index, params, streams):
        r = simulate_run(streams[stream_index], params, policy, "continuous")
        return RunSummary(jnp.sum(r.misses), r.t_end_s[-1], jnp.mean(r.beat_time_s))

    return one


def continuous_runs(streams, stream_index, params: Params, policy: str = "greedy",
                    progress=None) -> RunSummary:
    """Exact continuous runs, each with its own parameters and stream.

    Args:
        streams: (S, K, N, 2) stream layouts at t = 0, mm.
        stream_index: (B,) int, which stream each run uses.
        params: :class:`Params` with a leading axis B (lambda, speed, slots, ...).
        policy: a registered policy name.
        progress: optional ``progress(n)``, called with the runs of each chunk.
    Returns:
        :class:`RunSummary` of numpy arrays (B,).
    """
    streams = np.asarray(streams)
    stream_index = np.asarray(stream_index, np.int32)
    return batch_apply(run_summary_fn(policy), (stream_index, params), (streams,), chunk_size=RUN_CHUNK,
                       progress=progress, fast_compile=True, min_chunk=RUN_CHUNK, devices=1)


@functools.cache
def _surrogate_slope_fn(policy: str):
    """Per-run ``fn(log_lam, stream, params, temperature, reach_scale_mm, miss_penalty_s)
    -> (objective, d objective / d log_lam)`` by forward mode (one object per policy)."""

    def value_and_slope(log_lam, stream_xy, params, temperature, reach_scale_mm, miss_penalty_s):
        f = lambda ll: soft.surrogate_objective(ll, stream_xy, params, temperature, reach_scale_mm,
                                           miss_penalty_s, policy)
        return jax.jvp(f, (log_lam,), (jnp.ones_like(log_lam),))

    return value_and_slope


def surrogate_value_and_grad(theta, order_index, streams, params, temperature, reach_scale_mm,
                             miss_penalty_s, n_orders: int, policy: str = "greedy"):
    """Mean surrogate objective per order and its derivative in theta = log lambda.

    Run r depends only on ``theta[order_index[r]]``, so each run's forward-mode
    derivative (tangent 1) is its derivative in its own order's theta (forward mode:
    no stored residuals and a third of the reverse-mode compile time).

    Args:
        theta: (n_orders,) log lambda.
        order_index: (B,) int, each run's order.
        streams: (B, K, N, 2) each run's stream, mm.
        params: :class:`deltasort_jax.model.scene.Params` batched over B.
        temperature, reach_scale_mm, miss_penalty_s: () see :func:`deltasort_jax.engine.soft.surrogate_objective`.
        n_orders: number of orders (length of theta).
        policy: see :func:`deltasort_jax.engine.soft.soft_beat_step` (static).
    Returns:
        objective (n_orders,) s and gradient (n_orders,) s per unit of log lambda.
    """
    order_index = np.asarray(order_index)
    dtype = np.asarray(params.belt_speed_mm_s).dtype
    log_lam = np.asarray(theta, dtype)[order_index]
    vals, slopes = batch_apply(_surrogate_slope_fn(policy), (log_lam, np.asarray(streams), params),
                               (temperature, reach_scale_mm, miss_penalty_s), chunk_size=SOFT_RUN_CHUNK,
                               fast_compile=True, min_chunk=SOFT_RUN_CHUNK, devices=1)
    vals, slopes = np.asarray(vals, np.float64), np.asarray(slopes, np.float64)
    counts = np.bincount(order_index, minlength=n_orders)
    obj = np.bincount(order_index, vals, minlength=n_orders) / counts
    grad = np.bincount(order_index, slopes, minlength=n_orders) / counts
    return obj, grad
