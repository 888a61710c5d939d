"""``dp``: the sliding-window DP of Han, Feng & Yu (2020), re-planned at every decision.

At each decision the ``window`` pending items the planner sees (``lookahead_mm``) that
rank first by the ``base`` policy (``fs``: the most downstream first, Han's FIFO start)
form a window; the subset DP of :mod:`.exact` over it (most items picked, then the
earliest finish) names the first pick, which is committed; the next decision plans
again. Only the current candidates may be the first pick. A window that covers every
remaining item is the exact DP from the current state, so ``dp`` with ``window >=
items_per_beat`` plans single beats as well as ``exact`` (the same optimum; tested).
Cost per decision: ``W 2^(W-1)`` DP steps (W = 9: 2304).
"""

from __future__ import annotations

import jax.numpy as jnp

from ...engine.simulate import first_argmin
from .common import base_cost, check_items, plan_beat_with, ranked, slot_at, visible
from .exact import subset_dp


def decide(carry, beat, t, cand, done, *, params, static, planner_params, wait):
    """The dp rule at one decision: the window's DP first pick (padded item index), or the
    base policy's choice when the DP finds none."""
    w = static.window
    slot = slot_at(params, carry.step)
    cost = base_cost(static.base, beat, t, carry.robot_xy, slot, params)
    eligible = ~done & visible(beat, t, params, planner_params)
    idx, act = ranked(cost, eligible, w)
    slots = slot_at(params, carry.step + jnp.arange(w))
    dp = subset_dp(beat.x0[idx], beat.y0[idx], beat.entry_t[idx], act, cand[idx], t, carry.robot_xy, slots,
                   params, wait)
    fallback, _ = first_argmin(jnp.where(cand, cost.astype(t.dtype), jnp.inf))
    return jnp.where(dp.first >= 0, idx[jnp.maximum(dp.first, 0)], fallback)


def plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """``dp`` for one beat (module docstring); ``fitness`` is the planned beat time (s)."""
    check_items("dp", "window", static.window, items_xy.shape[0])

    return plan_beat_with(decide, items_xy, params, static, planner_params, t0=t0, robot_xy=robot_xy, wait=wait)
