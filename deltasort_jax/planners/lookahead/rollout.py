"""``rollout``: one-step look-ahead with the base policy as the heuristic (Bertsekas' rollout).

At each decision the ``width`` candidates of least ``base`` cost (the base's own choice
first) are each scored by simulating, with the engine's step, the pick of that candidate
followed by ``horizon`` picks of the ``base`` policy (``None``: to the end of the beat);
the score is lexicographic: items lost, then the time the simulation ends. The best is
committed (ties: the base's choice). Items the planner cannot see yet
(``lookahead_mm``) are left out of the simulations.

**Never worse than its base** (single beats, full horizon; tested). Let ``R_k`` be the
score of the candidate chosen at decision ``k``: the outcome of picking it and then
following the base to the end. After that pick, the base's own choice is among the next
decision's candidates and its score is the rest of that same simulation, ``R_k`` (the
base is a policy of the state: its run from a state on its own path is the rest of the
path); so ``R_{k+1} <= R_k``, ``R_0`` is at most the base's own outcome, and the last
score is the planner's actual outcome.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .common import base_cost, check_items, engine_step, plan_beat_with, ranked, slot_at, visible


def simulate_base(carry, beat, params, first, base: str, steps: int, wait: bool, until=None):
    """Pick ``first`` (padded index; ``None``: no forced pick) from ``carry`` with the
    engine's step, then follow ``base`` for at most ``steps`` slots (never past the
    beat's last slot, nor past slot ``until`` when given: a traced slot index).

    Returns:
        (carry after it, items lost () int32): lost counts the items lost on the way
        and, if the simulation reached the beat's end, the items left pending.
    """
    n_slots = params.slots_mm.shape[0]
    c = carry
    if first is not None:
        c, _ = engine_step(carry, beat, params, first, slot_at(params, carry.step), wait)

    def body(c, _):
        new, _ = engine_step(c, beat, params, 0, slot_at(params, c.step), wait, policy=base)
        live = c.step < (n_slots if until is None else jnp.minimum(until, n_slots))
        return jax.tree_util.tree_map(lambda a, b: jnp.where(live, a, b), new, c), None

    c, _ = jax.lax.scan(body, c, None, length=steps)
    n = beat.n
    lost = jnp.sum(jnp.isfinite(c.lost_t[:n])) + jnp.where(c.step >= n_slots, jnp.sum(~c.done[:n]), 0)
    return c, lost.astype(jnp.int32)


def lexicographic_best(lost, t, valid):
    """Index of the least (lost, t) among ``valid`` (ties: the lowest index)."""
    big = jnp.iinfo(jnp.int32).max
    lmin = jnp.min(jnp.where(valid, lost, big))
    key = jnp.where(valid & (lost == lmin), t, jnp.inf)
    tmin = jnp.min(key)
    return jnp.argmax(key == tmin).astype(jnp.int32)


def decide(carry, beat, t, cand, done, *, params, static, planner_params, wait):
    """The rollout rule at one decision (padded item index)."""
    n_slots = params.slots_mm.shape[0]
    steps = n_slots if static.horizon is None else static.horizon
    cost = base_cost(static.base, beat, t, carry.robot_xy, slot_at(params, carry.step), params)
    idx, act = ranked(cost, cand, static.width)
    hidden = carry._replace(done=carry.done | ~visible(beat, t, params, planner_params))
    ends, lost = jax.vmap(lambda j: simulate_base(hidden, beat, params, j, static.base, steps, wait))(idx)
    return idx[lexicographic_best(lost, ends.t, act)]


def plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """``rollout`` for one beat (module docstring); ``fitness`` is the planned beat time (s)."""
    n = items_xy.shape[0]
    check_items("rollout", "width", static.width, n)
    check_items("rollout", "horizon", static.horizon, n)
    return plan_beat_with(decide, items_xy, params, static, planner_params, t0=t0, robot_xy=robot_xy, wait=wait)
