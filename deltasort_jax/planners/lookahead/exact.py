"""The subset dynamic programme over pick orders (Han, Feng & Yu 2020, in this engine's physics),
and the ``exact`` planner.

**The DP.** From a decision at time ``t_0`` with the robot at ``P_0``, the state after
some picks is the set ``Q`` of items picked; the robot is then at the slot of the
``|Q|``-th pick (slots are filled in a fixed order), so the set fixes where the robot is,
and ``V(Q)`` is the earliest time at which the robot can be free there having picked
exactly ``Q``. ``V({}) = t_0`` and, layer by layer in ``|Q|``::

    V(Q) = min_{j in Q} F_j(V(Q - j), |Q|)

where ``F_j(t, k)`` is the engine's step (:func:`deltasort_jax.engine.simulate.beat_step`,
the same functions of :mod:`deltasort_jax.model.motion`): the robot leaves the place of
pick ``k - 1`` at ``t``, meets item ``j`` where it will be (eq. 9), dwells, carries it to
slot ``k``, dwells; ``+inf`` if ``j`` cannot be met before ``x_min`` from there at ``t``
(:func:`deltasort_jax.model.motion.reachable`). The plan is the set of most items with a
finite ``V``, and among them the least ``V`` (lexicographic: items first, then the
completion time), its order read back from the argmin of each layer. Work ``n 2^(n-1)``
steps, memory ``2^n`` times; 20 items at most (:data:`MAX_EXACT_ITEMS`).

**Why it is exact** (single beats: every item inside the workspace; and the rule that an
item is lost at the first decision at which it cannot be met). Claim: for a fixed set
``Q`` (hence a fixed robot position), being free earlier is never worse. (i) Reachability
is monotone in time: item ``j`` can be met from ``P`` at ``t`` iff ``t < D(P, j)``
(:func:`deltasort_jax.model.motion.meet_deadline`), so an item reachable at ``t'`` is
reachable at every ``t <= t'``. (ii) ``F_j`` is increasing in ``t``: the meeting time
``t + tau(t)`` has slope ``1 / (1 - g')`` with ``|g'| <= v L <= 1/2`` (eq. 9 is a
contraction, :func:`deltasort_jax.model.motion.contraction_slope`), so at least 2/3; the
place move's duration changes by at most ``L`` s per mm of its start point, which moves at
``v``, so the completion time has slope at least ``(1 - v L) 2/3 > 0``. Hence, by
induction over the remaining picks, every continuation open to a state reached at ``t'``
is open to the same set reached at ``t <= t'``, with every pick no later; so it picks at
least as many items and, with as many, finishes no later. Keeping only the earliest time
per set therefore loses no optimal order, and the DP's best set and time are the best of
all orders the engine can execute (the engine never idles while it has a candidate; a
set of the most items has no candidate left, so the engine's run ends there). The one
path-dependent rule of the engine is the loss of an item at the first decision at which
it cannot be met: with one drop-off point (all slots at one point, the ``fixed_dropoff``
preset) every decision after the first is from that point, so by (i) an item that cannot
be met at one decision can be met at no later one and the DP's reachability is the
engine's; items lost at the first decision (from the start point) are left out of the DP.
With distinct slots (the paper's box) an item could be out of reach from one slot and
in reach from a later one: the DP would then plan an item the engine has already written
off, and it is exact only for the orders that lose no item (the engine's replay, not the
DP's value, is what is reported). The tests compare it with brute force over all
permutations (n <= 7) and with the static assignment optimum at belt speed 0.

In continuous mode (items still upstream at the beat's start) the DP lets the robot wait
for an item to enter (``max(t, entry)``), which the engine does only when it has no
candidate; ``exact`` plans once at the beat's start and the engine replays the order
(its first pick is always a candidate then).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax.numpy as jnp
import numpy as np

from ...model.motion import intercept_time, move_duration, reachable
from ..base import Plan
from .common import (
    MAX_EXACT_ITEMS,
    decision_state,
    pad_beat,
    priority_from_picks,
    slot_at,
    start_carry,
    visible,
)


class SubsetDP(NamedTuple):
    """The DP's answer over a window of W items.

    Fields:
        value: () V of the best set (most items, then least V), s (``t_start`` if none).
        count: () int32 items in the best set.
        first: () int32 the first pick (window index) of its order, -1 if it is empty.
        order: (W,) int32 its order (window indices), -1 after the last pick; None unless asked.
        layer_value: (W + 1,) the least V of each layer k = 0..W (the best set of k items), s
            (+inf where no set of k items is feasible).
        layer_first: (W + 1,) int32 the first pick (window index) of each layer's best set.
        layer_set: (W + 1,) int32 each layer's best set as a bit mask over the window.
    """

    value: Any
    count: Any
    first: Any
    order: Any
    layer_value: Any = None
    layer_first: Any = None
    layer_set: Any = None


@functools.cache
def _layers(w: int):
    """Per layer k = 1..w (the sets of k items, in increasing value): the members of
    each set (C_k, k) and, for each member, the index in layer k - 1 of the set without
    it (C_k, k). NumPy, cached per W."""
    sets = np.arange(1 << w, dtype=np.int64)
    bits = (sets[:, None] >> np.arange(w)) & 1
    pc = bits.sum(1)
    pos = np.zeros(1 << w, np.int64)
    for k in range(w + 1):
        pos[pc == k] = np.arange(int((pc == k).sum()))
    layers = []
    for k in range(1, w + 1):
        q = sets[pc == k]
        mem = np.nonzero(bits[pc == k])[1].reshape(-1, k)
        layers.append((mem.astype(np.int32), pos[q[:, None] ^ (1 << mem)].astype(np.int32)))
    return layers


def transition(t_prev, x0, y0, entry, from_xy, slot_xy, params, wait: bool):
    """F_j: when the robot is free at ``slot_xy`` after leaving ``from_xy`` at ``t_prev``
    to pick item (x0, y0) -- the engine's step, elementwise over items; +inf where the
    item cannot be met. Shapes broadcast; s."""
    v = params.belt_speed_mm_s
    t = jnp.maximum(t_prev, entry) if wait else t_prev
    x_now = x0 - v * t
    ok = jnp.isfinite(t) & reachable(from_xy, x_now, y0, params)
    x_now = jnp.where(ok, x_now, 0.0)
    tau = intercept_time(from_xy, (x_now, y0), params, rolled=True)  # W copies of eq. 9: one in the program
    px = x_now - v * tau
    d2 = jnp.sqrt((slot_xy[0] - px) ** 2 + (slot_xy[1] - y0) ** 2)
    t_pick = t + tau
    t_free = t_pick + params.pick_dwell_s + move_duration(d2, params) + params.place_dwell_s
    return jnp.where(ok, t_free, jnp.inf)


def subset_dp(x0, y0, entry, active, first_ok, t_start, robot_xy, slots_after, params, wait: bool,
              want_order: bool = False) -> SubsetDP:
    """The DP over W items (module docstring), one dense array per layer.

    Args:
        x0, y0, entry: (W,) the items at t = 0 (mm) and when they enter (s).
        active: (W,) bool items the DP may pick.
        first_ok: (W,) bool items allowed as the first pick (the decision's candidates).
        t_start: () when the robot is free at ``robot_xy``, s.
        robot_xy: (2,) where it is, mm.
        slots_after: (W, 2) the slots of the next W picks, mm.
        params: the traced :class:`deltasort_jax.model.scene.Params`.
        wait: static; let the robot wait for an item to enter.
        want_order: static; read the whole order back (``exact``), not only its first pick.
    Returns:
        :class:`SubsetDP`.
    """
    w = x0.shape[0]
    layers = _layers(w)
    dtype = params.belt_speed_mm_s.dtype
    value = jnp.asarray(t_start, dtype)[None]
    first = jnp.full(1, -1, jnp.int32)
    mins, argmins, firsts, choices = [value[0]], [jnp.zeros((), jnp.int32)], [jnp.full((), -1, jnp.int32)], []
    masks = [jnp.zeros((), jnp.int32)]
    for k, (mem, prank) in enumerate(layers, start=1):
        from_xy = robot_xy if k == 1 else slots_after[k - 2]
        ok = active[mem] & (first_ok[mem] if k == 1 else True)
        tn = transition(value[prank], x0[mem], y0[mem], entry[mem], from_xy, slots_after[k - 1], params, wait)
        tn = jnp.where(ok, tn, jnp.inf)
        b = jnp.argmin(tn, axis=1).astype(jnp.int32)
        rows = np.arange(mem.shape[0])
        value = tn[rows, b]
        first = jnp.asarray(mem)[rows, b] if k == 1 else first[jnp.asarray(prank)[rows, b]]
        r = jnp.argmin(value).astype(jnp.int32)
        mins.append(value[r])
        argmins.append(r)
        firsts.append(first[r])
        choices.append(b.astype(jnp.int8))
        masks.append(jnp.sum(jnp.left_shift(jnp.int32(1), jnp.asarray(mem)[r]), dtype=jnp.int32))
    mins, argmins, firsts, masks = jnp.stack(mins), jnp.stack(argmins), jnp.stack(firsts), jnp.stack(masks)
    count = jnp.max(jnp.where(jnp.isfinite(mins), jnp.arange(w + 1), 0)).astype(jnp.int32)
    order = None
    if want_order:
        order = jnp.full(w, -1, jnp.int32)
        r = jnp.zeros((), jnp.int32)
        for k in range(w, 0, -1):
            mem, prank = layers[k - 1]
            r = jnp.where(k == count, argmins[k], r)
            b = choices[k - 1][r].astype(jnp.int32)
            valid = k <= count
            order = order.at[k - 1].set(jnp.where(valid, jnp.asarray(mem)[r, b], -1))
            r = jnp.where(valid, jnp.asarray(prank)[r, b], 0)
    return SubsetDP(mins[count], count, firsts[count], order, mins, firsts, masks)


def plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """``exact``: the DP over every item of the beat, at its start (module docstring).

    Returns:
        :class:`deltasort_jax.planners.base.Plan`: ``priority`` (N,), ``fitness`` the
        DP's beat time (s), ``aux`` ``{"order": (N,) the planned order (-1 padded),
        "planned": () items it plans to pick}``.
    """
    n = items_xy.shape[0]
    if n > MAX_EXACT_ITEMS:
        raise ValueError(f"planner 'exact' plans at most {MAX_EXACT_ITEMS} items per beat (2^n DP states), "
                         f"got items_per_beat = {n}; use 'dp' with --window W <= {MAX_EXACT_ITEMS}")
    beat = pad_beat(items_xy, params)
    carry = start_carry(beat, params, t0, robot_xy)
    t, cand, done = decision_state(carry, beat, params, wait)
    active = (~done & visible(beat, t, params, planner_params))[:n]
    slots = slot_at(params, jnp.arange(n))
    dp = subset_dp(beat.x0[:n], beat.y0[:n], beat.entry_t[:n], active, cand[:n], t, carry.robot_xy, slots,
                   params, wait, want_order=True)
    order = dp.order
    t_best = dp.value
    return Plan(priority=priority_from_picks(order, n), fitness=t_best - jnp.asarray(t0, t_best.dtype),
                aux={"order": order, "planned": dp.count})
