"""``beam``: beam search over the next ``horizon`` picks, leaves completed by the base policy.

At each decision: level 0 is the current state; every partial order of a level is
expanded by its ``width`` candidates of least ``base`` cost (one engine step each); of
all children the ``beam`` best by (items lost, time) form the next level. After
``horizon`` levels each of the ``beam`` leaves is completed with the ``base`` policy to
the end of the beat (:func:`.rollout.simulate_base`) and the first pick of the best
completed order, by (items lost, end time), is committed; the next decision searches
again. A state with no candidate left (the beat is over) stays in the beam unchanged.
Items the planner cannot see yet (``lookahead_mm``) are left out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .common import (
    base_cost,
    check_items,
    decision_state,
    engine_step,
    plan_beat_with,
    ranked,
    slot_at,
    visible,
)
from .rollout import lexicographic_best, simulate_base


def _expand(c, beat, params, static, wait):
    """The ``width`` children of one state: (carries, first items' slots unchanged,
    valid (width,), items (width,))."""
    t, cand, _ = decision_state(c, beat, params, wait)
    cost = base_cost(static.base, beat, t, c.robot_xy, slot_at(params, c.step), params)
    idx, act = ranked(cost, cand, static.width)
    over = ~cand.any()  # nothing left to pick: keep the state as its own child
    act = act | (over & (jnp.arange(static.width) == 0))
    kids = jax.vmap(lambda j: engine_step(c, beat, params, j, slot_at(params, c.step), wait)[0])(idx)
    return kids, act, idx


def _lost(c, n):
    return jnp.sum(jnp.isfinite(c.lost_t[..., :n]), axis=-1).astype(jnp.int32)


def decide(carry, beat, t, cand, done, *, params, static, planner_params, wait):
    """The beam rule at one decision (padded item index)."""
    n, b = beat.n, static.beam
    tm = jax.tree_util.tree_map
    root = carry._replace(done=carry.done | ~visible(beat, t, params, planner_params))
    # a beam of fixed size B (the root, then B - 1 empty places): one program per level
    states = tm(lambda a: jnp.broadcast_to(a, (b,) + a.shape), root)
    valid = jnp.arange(b) == 0
    first = jnp.full(b, -1, jnp.int32)

    def level(c, lv):
        states, valid, first = c
        kids, act, idx = jax.vmap(lambda s: _expand(s, beat, params, static, wait))(states)  # (B, width)
        act = (act & valid[:, None]).reshape(-1)
        flat = tm(lambda a: a.reshape((-1,) + a.shape[2:]), kids)
        kid_first = jnp.where(lv == 0, idx.reshape(-1), jnp.repeat(first, static.width))
        lost = jnp.where(act, _lost(flat, n), jnp.iinfo(jnp.int32).max)
        keep = jnp.lexsort((jnp.where(act, flat.t, jnp.inf), lost))[:b]
        return (tm(lambda a: a[keep], flat), act[keep], kid_first[keep]), None

    (states, valid, first), _ = jax.lax.scan(level, (states, valid, first), jnp.arange(static.horizon))
    # complete the leaves with the base policy to the end of the beat
    steps = params.slots_mm.shape[0]
    ends, lost = jax.vmap(lambda c: simulate_base(c, beat, params, None, static.base, steps, wait))(states)
    return first[lexicographic_best(lost, ends.t, valid)]


def plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """``beam`` for one beat (module docstring); ``fitness`` is the planned beat time (s)."""
    n = items_xy.shape[0]
    check_items("beam", "width", static.width, n)
    check_items("beam", "horizon", static.horizon, n)
    return plan_beat_with(decide, items_xy, params, static, planner_params, t0=t0, robot_xy=robot_xy, wait=wait)
