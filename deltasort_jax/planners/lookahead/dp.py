"""``dp``: the sliding-window DP of Han, Feng & Yu (2020), re-planned at every decision.

At each decision the ``window`` pending items the planner sees (``lookahead_mm``) that
rank first by the ``base`` policy (``fs``: the most downstream first, Han's FIFO start)
form a window, and the subset DP of :mod:`.exact` runs over it. Only the current
candidates may be the first pick; it is committed, and the next decision plans again.

**Which first pick** (``tail`` = L). The DP gives, per layer k, the best set of k window
items (the earliest ``V``) and its first pick. The window's own answer is the layer of
the most items (then the earliest finish). Alone it is short-sighted where items must be
lost anyway: it keeps an expensive downstream item because the window can still save it,
and an item outside the window is lost later instead, or saved at a higher cost. So the
best sets of the layers ``count, count - 1, ..., count - L + 1`` are each completed with
the engine's step by ``base`` over every item left (the window's others included) for
``tail_horizon`` picks after the window (all completions end at the same slot, or at the
beat's end), scored lexicographically (items lost, then the end), and the first pick of
the best is committed; a smaller set must take less time from the decision by more than
1e-6 relative (ties and float near-ties keep the layer of the most items). ``tail`` <= 1
is the window's DP alone. Measured on the ``han_oneshot`` instances (150 mm/s, W = 9;
README): the optimum found on 99.6 / 77 / 44 % of the instances at n = 12 / 16 / 20 with
L = 3, against 83 / 29 / 12.5 % with the DP alone. Limits: a completion starts from the
DP's end state, so with distinct slots an item the engine would write off at one of the
skipped decisions may still be picked in it; losses are counted up to the completions'
common last slot. A window that covers every remaining item is the exact DP from the
current state (its layer of the most items is the optimum, which no completion beats by
more than the margin), so ``dp`` with ``window >= items_per_beat`` plans single beats as
well as ``exact`` (the same optimum; tested).

**Which window** (``shifts`` = S). Where many items must be lost (the fixed drop-off at
150 mm/s, n = 20: the optimum gives up 8-10 of 20), the first W ranks are mostly items
the optimum gives up at once, and a window of them cannot hold its first picks (read
off the instances: the optimum's first pick is often the 6th-10th most downstream, dp's
one of the first five). So the windows of the ranks ``s .. s + W - 1`` for ``s = 0 ..
S - 1`` are each chosen as above (the items ranked before ``s`` stay with the
completions: they are picked there if they can still be), and the best of their choices
(items lost, then the end; a shifted window only by more than the same 1e-6) is
committed. Measured (W = 9, L = 3, S = 3 against S = 1, ``deltasort reproduce`` with
S = 3 as the default at commit 92fbe75; README): one-shot instances (``han_oneshot``) the
optimum on 97.1 / 83.5 / 68.8 % of them at n = 12 / 16 / 20 (99.6 / 77.0 / 43.8 %), time
over it -0.039 / -0.159 / +0.158 % (-0.042 / -0.168 / +0.368 %); continuous fixed
drop-off (``han_continuous``) +15.6 % over FIFO at 5 items/s (+14.0 %); but in the
paper's scene across beat boundaries (``planners_continuous``) a matching speed 0.098
mm/s *below* FS's (0.045 above with S = 1): there nothing must be lost and the FIFO
completions that score a shifted window mislead it. So the default is S = 1; S = 3 is
for dense streams where items must be given up, at S times the DP's cost per decision.
With ``window >= items`` the unshifted window is the exact DP and a shifted one cannot
beat it by the margin, so ``dp`` still equals ``exact`` there (tested).

Cost per decision: S windows of ``W 2^(W-1)`` DP steps (W = 9: 2304) and ``S L``
completions of at most ``W + tail_horizon`` engine steps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ...engine.simulate import first_argmin
from .common import base_cost, check_items, plan_beat_with, ranked, slot_at, visible
from .exact import subset_dp
from .rollout import lexicographic_best, simulate_base

_NEAR_TIE = 1e-6  # a smaller set's completion must take this much less time (relative) to win


def decide(carry, beat, t, cand, done, *, params, static, planner_params, wait):
    """The dp rule at one decision: the first pick (padded item index) of the best of the
    ``shifts`` windows' choices (module docstring), or the base policy's choice when no
    window's DP finds one."""
    w = static.window
    shifts = static.shifts
    slot = slot_at(params, carry.step)
    cost = base_cost(static.base, beat, t, carry.robot_xy, slot, params)
    eligible = ~done & visible(beat, t, params, planner_params)
    n_pad = beat.x0.shape[0]
    idx_all, act_all = ranked(cost, eligible, min(w + shifts - 1, n_pad))
    slots = slot_at(params, carry.step + jnp.arange(w))
    fallback, _ = first_argmin(jnp.where(cand, cost.astype(t.dtype), jnp.inf))

    def one(s):  # the window of ranks s .. s + w - 1: (pick, its items lost, span, found)
        idx = jax.lax.dynamic_slice_in_dim(idx_all, s, w)
        act = jax.lax.dynamic_slice_in_dim(act_all, s, w)
        dp = subset_dp(beat.x0[idx], beat.y0[idx], beat.entry_t[idx], act, cand[idx], t, carry.robot_xy, slots,
                       params, wait)
        if min(static.tail, w) > 1 or shifts > 1:
            first, lost, span, ok = _tail_choice(carry, beat, t, done, dp, idx, slots, params, static,
                                                 planner_params, wait)
        else:
            first, lost, span, ok = dp.first, jnp.zeros((), jnp.int32), jnp.zeros((), t.dtype), dp.first >= 0
        return jnp.where(first >= 0, idx[jnp.maximum(first, 0)], -1), lost, span, ok & (first >= 0)

    if shifts == 1:
        j, _, _, _ = one(0)
    else:
        n_win = min(shifts, n_pad - w + 1)  # windows inside the ranked items
        js, lost, span, ok = jax.vmap(one)(jnp.arange(n_win))
        span = span * jnp.where(jnp.arange(n_win) > 0, 1 + _NEAR_TIE, 1.0).astype(span.dtype)
        j = js[lexicographic_best(lost, span, ok)]
    return jnp.where(j >= 0, j, fallback)


def _tail_choice(carry, beat, t, done, dp, idx, slots, params, static, planner_params, wait):
    """The first pick (window index) of the best of the layers ``count, count - 1, ...``
    (``min(tail, W)`` of them; module docstring): each layer's best set, then ``base``
    over every item left (the window's others included) up to slot ``step + W +
    tail_horizon``; lexicographic (items lost, then the end), ties and near-ties to the
    larger set. Returns (first pick or -1 if no layer has a set, the best completion's items
    lost and time from the decision (margin included), whether a layer has a set)."""
    w, n_pad = static.window, beat.x0.shape[0]
    n_layers = max(1, min(static.tail, w))
    ks = dp.count - jnp.arange(n_layers, dtype=jnp.int32)
    valid = (ks >= 1) & jnp.isfinite(dp.layer_value[jnp.maximum(ks, 0)])
    ks = jnp.maximum(ks, 0)
    hidden = done | ~visible(beat, t, params, planner_params)  # the items lost now are no one's
    bits = (dp.layer_set[ks][:, None] >> jnp.arange(w, dtype=jnp.int32)[None, :]) & 1  # (L, W)
    member = jnp.zeros((n_layers, n_pad), bool).at[:, idx].max(bits.astype(bool))

    until = carry.step + w + static.tail_horizon  # the common last slot
    steps = w + static.tail_horizon - 1  # the longest completion (from one pick on)

    def complete(k, mem):
        c = carry._replace(t=dp.layer_value[k], robot_xy=slots[jnp.maximum(k - 1, 0)], done=hidden | mem,
                           step=carry.step + k, filled=carry.filled + k, src=carry.step + k)
        end, lost = simulate_base(c, beat, params, None, static.base, steps, wait, until=until)
        return end.t, lost

    t_end, lost = jax.vmap(complete)(ks, member)
    # the margin scales the time from this decision (not the run's clock, which grows)
    span = (t_end - t) * jnp.where(jnp.arange(n_layers) > 0, 1 + _NEAR_TIE, 1.0).astype(t_end.dtype)
    best = lexicographic_best(lost, span, valid)
    return (jnp.where(valid.any(), dp.layer_first[ks[best]], dp.first), lost[best], span[best], valid.any())


def plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """``dp`` for one beat (module docstring); ``fitness`` is the planned beat time (s)."""
    check_items("dp", "window", static.window, items_xy.shape[0])

    return plan_beat_with(decide, items_xy, params, static, planner_params, t0=t0, robot_xy=robot_xy, wait=wait)
