"""The beat simulator: one pure step shared by all policies, ``lax.scan`` over slots
(a beat) and over beats (a continuous run), ``vmap`` over layouts and parameters.

One step (slot ``i`` of a beat) at decision time ``t`` with the robot at ``P``:

1. Items of the beat that are neither taken nor lost, whose current x is at most
   ``x_max`` (entered) and that can still be met before ``x_min``
   (:func:`deltasort_jax.model.motion.reachable`; for a batch of plans of one beat, ``t``
   before the item's :func:`deltasort_jax.model.motion.meet_deadline` from ``P``,
   tabulated once per beat in :class:`BeatTables`), are the candidates. Pending items that
   can no longer be met are lost now; their loss time is when they cross ``x_min``,
   or the decision time if that is earlier (``docs/formats.md#event-log-conventions``).
2. If there is no candidate but items of the beat have still to enter, the robot
   waits until the first of them crosses ``x_max`` (continuous mode), and step 1 is
   repeated then.
3. The policy gives a cost per item; the candidate of least cost is picked. The
   robot meets it where it will be (eq. 9), dwells, carries it along a bow to slot
   ``B_i``, dwells. A step with no candidate leaves its slot empty and the clock
   unchanged.

With the front end (``--vision``, :mod:`deltasort_jax.engine.frontend`) the engine's
items are the location filter's *tracks*: the robot plans and intercepts with their
positions, a track is a candidate only once it has been handed over
(:class:`Sensing` ``avail_t``), and a pick grips the true item only where the track
says it (``grip_ok``) and the item is still on the belt. A failed pick (the item is
not within the gripper's tolerance) or a phantom one (another track's pick already
took the item) costs the move to the pick point and the pick dwell and fills no
slot; slots are filled in order, so slot ``filled`` is the next one.

Times are seconds on the run's clock; positions mm; items move in -x.
"""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.motion import (
    bow_path_length,
    cross_time,
    entry_time,
    intercept_time,
    meet_deadline,
    move_duration,
    reachable,
)
from ..model.scene import Params
from .policies import StepView, get_policy

MODES = ("single", "continuous")
# SlotEvents.status of a sensed run: what each step did
EMPTY, PICKED, PICK_FAILED, PHANTOM = 0, 1, 2, 3
_LANES = 16  # the item axis is padded to a multiple of this
_FAR_MM = 1e9  # x of the padding items (never entered, never candidates)


class StepCarry(NamedTuple):
    """State carried through the slots of a beat (N items; for a batch of plans P,
    see :func:`initial_carry`, the per-item fields are (N, *P), the robot (2, *P) and
    the per-plan fields (*P)).

    Fields:
        t: () clock when the robot is free (after the last place dwell), s.
        robot_xy: (2,) robot position, mm.
        done: (N,) bool, item placed or lost (not pending any more).
        lost_t: (N,) time the item was lost (inf if not lost), s.
        src: () int32 row of :class:`BeatTables` ``deadline`` for where the robot is
            (0: where the beat started, ``i + 1``: slot ``i``).
        step: () int32 index of the slot to fill next.
        filled: () int32 slots filled so far (= items placed).
        taken: (n_true,) bool, true items already placed (sensed runs only; None else).
    """

    t: Any
    robot_xy: Any
    done: Any
    lost_t: Any
    src: Any
    step: Any
    filled: Any
    taken: Any = None


class SlotEvents(NamedTuple):
    """Per-slot outputs of a beat, each (N,) (or (N, 2) for points).

    ``item`` is -1 where the slot stayed empty; then the other fields are NaN. In a
    sensed run a row is a step (an attempt), ``item`` the track it went for, ``status``
    one of :data:`PICKED`, :data:`PICK_FAILED`, :data:`PHANTOM` (:data:`EMPTY`: no
    attempt) and ``slot`` the slot it filled (-1 if none); the place fields are NaN
    unless it was picked. Both are None in a run with perfect sensing.
    """

    item: Any
    t_start: Any
    t_pick: Any
    pick_xy: Any
    t_place: Any
    place_xy: Any
    pick_path: Any
    place_path: Any
    status: Any = None
    slot: Any = None


class BeatResult(NamedTuple):
    """Outputs of one beat.

    Fields:
        beat_time_s: () beat start to the end of its last place dwell.
        t_begin_s: () when the beat started.
        t_end_s: () when it ended.
        strokes_mm: () total bow path length of all its moves.
        misses: () number of its items lost.
        events: :class:`SlotEvents`, per slot.
        lost_t: (N,) when each item was lost (inf if not lost).
        robot_xy: (2,) where the robot ends.
        taken: (n_true,) bool true items placed by the end of the beat (sensed runs;
            None else).
    """

    beat_time_s: Any
    t_begin_s: Any
    t_end_s: Any
    strokes_mm: Any
    misses: Any
    events: SlotEvents
    lost_t: Any
    robot_xy: Any
    taken: Any = None


class Sensing(NamedTuple):
    """What the front end tells the engine about one beat's P items (tracks).

    Fields:
        avail_t: (P,) when each track is handed to the robot (before that it is not a
            candidate), s on the run's clock.
        item_of: (P,) int32 the true item (index into the run's true items) a pick at
            the track's position would meet.
        grip_ok: (P,) bool, that item lies within the gripper's tolerance of the track.
        valid: (P,) bool, a real track (False: padding, never a candidate).
        slots_xy: (M, 2) the box's slots in fill order (a step fills slot ``filled``).
    """

    avail_t: Any
    item_of: Any
    grip_ok: Any
    valid: Any
    slots_xy: Any


class BeatTables(NamedTuple):
    """What a beat's steps look up instead of recomputing (N items, M slots).

    Fields:
        entry_t: (N,) when each item crosses x_max (0 if inside at t = 0), s; None for
            single beats known to start with every item inside (:func:`simulate_beats`:
            the step then skips the entry test; not with ``wait``).
        cross_t: (N,) when each item crosses x_min (inf on a static belt), s.
        deadline: (M + 1, N) :func:`deltasort_jax.model.motion.meet_deadline` of each item
            from where the beat starts (row 0) and from each slot (row ``i + 1``):
            the robot only ever leaves from one of these, so the reachability test
            of a step is ``t < deadline[src]``. ``None`` when not tabulated (one
            plan): the step then tests reachability itself with the sqrt-free
            :func:`deltasort_jax.model.motion.reachable` -- the same inequality (tested),
            cheaper than filling a table that only one simulation would read. The
            two forms round differently, so they can disagree only about an item
            within float rounding of its last reachable instant.
    """

    entry_t: Any
    cross_t: Any
    deadline: Any
    sure_x: Any = None


# lanes of an item-major batch of single beats (:func:`simulate_beats`) whose reachability
# is tested exactly at every step; the others only when one of them is near x_min
_EXACT_LANES = 16
# relative and absolute margin (mm) of :func:`sure_reach_x`: far above float32 rounding of
# the reachability test, far below the width of the band that gets the exact test
_SURE_REL, _SURE_ABS_MM = 1e-3, 1e-2


def sure_reach_x(sources_xy, y_lo, y_hi, params: Params):
    """An x beyond which every item with y in [y_lo, y_hi] passes
    :func:`deltasort_jax.model.motion.reachable` from every one of ``sources_xy``.

    The longest move from a source to the line ``x = x_min`` at those y takes
    ``T_max``; an item further than ``v T_max`` from ``x_min`` can be met before it
    (eq. 9's contraction, :func:`deltasort_jax.model.motion.reachable`). The relative
    and absolute margins keep the float32 test on the same side (its relative
    rounding is ~1e-7, the margin 1e-3).

    Args:
        sources_xy: (S, 2, *P) where the robot may leave from (a single beat's start and
            its slots), mm.
        y_lo, y_hi: (*P) the items' y range, mm.
    Returns:
        (*P) x, mm.
    """
    dx = params.x_min_mm - sources_xy[:, 0]
    dy = jnp.maximum(jnp.abs(y_lo - sources_xy[:, 1]), jnp.abs(y_hi - sources_xy[:, 1]))
    d_far = jnp.max(jnp.sqrt(dx * dx + dy * dy), axis=0)
    band = params.belt_speed_mm_s * move_duration(d_far, params)
    return params.x_min_mm + band * (1.0 + _SURE_REL) + _SURE_ABS_MM


def _reach_now(carry: StepCarry, x_now, y0, params: Params, sure_x):
    """:func:`deltasort_jax.model.motion.reachable` of every lane at one step of an
    item-major batch of single beats: exactly on the first :data:`_EXACT_LANES` lanes;
    the rest are reachable when every pending one lies beyond ``sure_x``
    (:func:`sure_reach_x`), else (any beat of the batch) all lanes are tested. Beats
    sorted by x (as drawn) put the items near x_min in the first lanes, so the full
    test almost never runs; the values are the full test's either way."""
    head = _EXACT_LANES

    def full():
        return reachable(carry.robot_xy, x_now, y0, params)

    if x_now.shape[0] <= head:
        return full()

    def part():
        first = reachable(carry.robot_xy, x_now[:head], y0[:head], params)
        return jnp.concatenate([first, jnp.ones(x_now[head:].shape, bool)])

    sure = jnp.all((x_now[head:] > sure_x) | carry.done[head:])
    return jax.lax.cond(sure, part, full)


def beat_tables(x0, y0, params: Params, robot_xy, tabulate: bool = True) -> BeatTables:
    """The :class:`BeatTables` of a beat whose robot starts at ``robot_xy``.

    They depend on the items, the parameters and the start position only: a batch of
    plans for the same beat (the GA's population) shares one table. ``tabulate``
    (static) False leaves ``deadline`` None.
    """
    deadline = None
    if tabulate:
        sources = jnp.concatenate([jnp.asarray(robot_xy, x0.dtype)[None, :], params.slots_mm.astype(x0.dtype)])
        deadline = meet_deadline(sources.T[:, :, None], x0[None, :], y0[None, :], params)
    return BeatTables(entry_t=entry_time(x0, params), cross_t=cross_time(x0, params), deadline=deadline)


def first_argmin(values):
    """Index of the first minimum along axis 0 (ties -> lowest index), and the minimum.

    Same result as ``jnp.argmin(values, axis=0)`` for non-NaN input, written as two
    plain reductions: XLA's CPU backend lowers ``argmin`` to a variadic reduce that
    does not vectorize, and this form made the whole beat simulation about 2x faster.
    Trailing axes are batch axes (one result each).
    """
    n = values.shape[0]
    vmin = jnp.min(values, axis=0)
    lanes = _col(jnp.arange(n), values.ndim - 1)
    first = jnp.min(jnp.where(values == vmin, lanes, n), axis=0)
    return jnp.minimum(first, n - 1), vmin


def _col(a, nb: int):
    """``a`` with ``nb`` trailing unit axes (broadcasts against trailing plan axes)."""
    return _trail(a, a.ndim, nb)


def _trail(a, lead: int, nb: int):
    """``a`` (``lead`` leading axes, then none or all of the ``nb`` batch axes) with the
    missing trailing unit axes: per-beat arrays of a batch of beats (item-major, batch
    axes trailing, :func:`simulate_beats`) already carry them, shared ones do not."""
    return a.reshape(a.shape + (1,) * (lead + nb - a.ndim))


def _at(a, j):
    """``a[j]`` along the item axis: ``a`` (N,) shared by every plan, or (N, *P) one
    column per beat of an item-major batch (then a gather along axis 0)."""
    if a.ndim == 1:
        return a[j]
    return jnp.take_along_axis(a, j[None], axis=0)[0]


def _candidates(t, done, reach, entry_t):
    """The candidate mask at t and the pending items found lost at t.

    ``reach(t)`` is the reachability mask at t (``t < deadline`` of
    :func:`deltasort_jax.model.motion.meet_deadline`, or
    :func:`deltasort_jax.model.motion.reachable` at the items' positions then); an item is
    inside once t reaches its entry time (x0 - v t <= x_max), so an item the robot
    waited for is inside at that instant whatever the rounding. ``entry_t`` None: every
    item is inside (a beat that never waits).
    """
    pending = ~done
    ok = reach(t)
    cand = pending & ok if entry_t is None else pending & ok & (t >= entry_t)
    return cand, pending & ~ok


def beat_step(carry: StepCarry, slot, *, x0, y0, priority, params: Params, policy: str,
              tables: BeatTables, wait: bool = True, sense: Sensing | None = None):
    """Fill one slot. ``slot`` is ``(slot_xy (2,), deadline_row (N,))``. Pure; shared by
    all policies.

    ``wait`` (static) enables step 2; a beat whose items are all inside the workspace
    at its start never needs it (items only move downstream), which saves one
    candidate pass per step. Without it the step also takes ``deadline_row`` (row
    ``i`` of ``tables.deadline`` for slot ``i``: the robot left from slot ``i - 1``, or
    from the start for ``i = 0``) instead of looking up ``tables.deadline[carry.src]``:
    the two differ only after an empty slot, and in a beat that never waits a slot is
    empty only when every pending item has just been lost, so no step after it has
    a candidate either way.

    Plan batches: ``priority`` may be (N, *P) -- several plans of the same beat at
    once, with the plan axes *trailing* (item-major). The carry then has the shapes
    of :func:`initial_carry` with ``plan_shape = P``: per-item state (N, *P), per-plan
    state (*P), the robot (2, *P); reductions run over axis 0 across contiguous
    plans, which vectorises on the CPU where a ``vmap`` over plans (plan axis
    leading) does not.

    ``sense`` (a :class:`Sensing`, one plan only) makes it a step of a sensed run: the
    slot to fill is ``sense.slots_xy[carry.filled]`` (``slot`` is ignored), a step
    attempts a pick only while the box has room, and its outcome is decided by
    ``grip_ok`` and ``carry.taken`` (module docstring).
    """
    slot_xy, row = slot
    if sense is not None:
        n_slots = sense.slots_xy.shape[0]
        slot_xy = sense.slots_xy[jnp.minimum(carry.filled, n_slots - 1)]
    nb = priority.ndim - 1
    col = functools.partial(_trail, lead=1, nb=nb)
    pol = get_policy(policy)
    inf = jnp.array(jnp.inf, dtype=x0.dtype)
    # entry_t None (simulate_beats' single beats): every item is inside from the start
    entry_t = None if tables.entry_t is None else col(tables.entry_t)
    cross_t = col(tables.cross_t)
    if tables.deadline is None:  # one plan (or a batch of beats): test where the items are at t
        def reach(t):
            x_now = x0 - params.belt_speed_mm_s * t
            if tables.sure_x is None:
                return reachable(carry.robot_xy, x_now, y0, params)
            return _reach_now(carry, x_now, y0, params, tables.sure_x)
    else:
        deadline = jnp.moveaxis(tables.deadline[carry.src], -1, 0) if wait else col(row)  # (N, *P)

        def reach(t):
            return t < deadline

    # 1. candidates now; pending items that cannot be met any more are lost
    cand, lost_now = _candidates(carry.t, carry.done, reach, entry_t)
    lost_t = jnp.where(lost_now, jnp.minimum(cross_t, carry.t), carry.lost_t)
    carry = carry._replace(done=carry.done | lost_now, lost_t=lost_t)

    # 2. nothing to pick yet: wait for the next item of the beat to enter
    t = carry.t
    if wait:
        pending = ~carry.done
        first_entry = jnp.min(jnp.where(pending, entry_t, inf), axis=0)
        must_wait = ~cand.any(axis=0) & pending.any(axis=0) & jnp.isfinite(first_entry)
        t = jnp.where(must_wait, jnp.maximum(carry.t, first_entry), carry.t)
        cand2, lost_later = _candidates(t, carry.done, reach, entry_t)
        cand = jnp.where(must_wait, cand2, cand)
        lost_later = lost_later & must_wait
        carry = carry._replace(
            done=carry.done | lost_later,
            lost_t=jnp.where(lost_later, jnp.minimum(cross_t, t), carry.lost_t),
        )

    # 3. the policy's choice, then the two moves
    n_lanes = x0.shape[0]
    view = StepView(x_mm=col(x0) - params.belt_speed_mm_s * t, y_mm=col(y0), robot_xy_mm=carry.robot_xy,
                    slot_xy_mm=col(slot_xy), priority=priority)
    cost = pol.cost_fn(view, params)
    if pol.indexed:
        # distinct integer costs = item mod N: the least one is the choice (ties in the
        # policy's own order were broken by index inside the cost, as first_argmin does)
        big = jnp.iinfo(cost.dtype).max
        kmin = jnp.min(jnp.where(cand, cost, big), axis=0)
        j, has = kmin % n_lanes, kmin < big
    else:
        j, cmin = first_argmin(jnp.where(cand, cost, inf))
        has = cmin < inf  # candidates have finite costs: one reduction less than cand.any()
    if sense is not None:
        return _sensed_outcome(carry, t, j, has & (carry.filled < n_slots), slot_xy, x0, y0, params, sense)

    slot_c = col(slot_xy)
    pick_xy, t_pick, s1, s2, t_place = _moves(carry.robot_xy, _at(x0, j), _at(y0, j), t, slot_c, params)
    t_free = t_place + params.place_dwell_s

    nan = jnp.array(jnp.nan, dtype=x0.dtype)
    sel = lambda a: jnp.where(has, a, nan)
    events = SlotEvents(
        item=jnp.where(has, j, -1),
        t_start=sel(t),
        t_pick=sel(t_pick),
        pick_xy=jnp.where(has, pick_xy, nan),
        t_place=sel(t_place),
        place_xy=jnp.where(has, jnp.broadcast_to(slot_c, pick_xy.shape), nan),
        pick_path=sel(s1),
        place_path=sel(s2),
    )
    new = StepCarry(
        t=jnp.where(has, t_free, carry.t),
        robot_xy=jnp.where(has, slot_c, carry.robot_xy),
        done=carry.done | ((col(jnp.arange(n_lanes)) == j) & has),
        lost_t=carry.lost_t,
        src=jnp.where(has, carry.step + 1, carry.src),
        step=carry.step + 1,
        filled=carry.filled + has.astype(jnp.int32),
    )
    return new, events


def _moves(robot_xy, x0_j, y0_j, t, slot_xy, params: Params):
    """The two moves of a step that goes for the item at ``(x0_j, y0_j)`` (t = 0
    position) at ``t`` from ``robot_xy``: where it is met (eq. 9), when, the bow lengths
    of the pick and place moves, and when the gripper reaches the slot. Trailing plan
    axes broadcast. Returns ``(pick_xy (2, ...), t_pick, s_pick, s_place, t_place)``."""
    v = params.belt_speed_mm_s
    item_now = jnp.stack([x0_j - v * t, y0_j])
    tau = intercept_time(robot_xy, item_now, params)
    pick_xy = item_now - jnp.stack([v * tau, jnp.zeros_like(tau)])
    t_pick = t + tau
    d1 = jnp.sqrt(jnp.sum((pick_xy - robot_xy) ** 2, axis=0))
    d2 = jnp.sqrt(jnp.sum((slot_xy - pick_xy) ** 2, axis=0))
    s1 = bow_path_length(d1, params.h_mm, params.corner_radius_mm)
    s2 = bow_path_length(d2, params.h_mm, params.corner_radius_mm)
    t_place = t_pick + params.pick_dwell_s + move_duration(d2, params)
    return pick_xy, t_pick, s1, s2, t_place


def _sensed_outcome(carry: StepCarry, t, j, attempt, slot_xy, x0, y0, params: Params, sense: Sensing):
    """The moves and the outcome of one step of a sensed run (one plan): the robot
    goes for track ``j`` at ``t`` if ``attempt``; it grips the true item only if the
    track's position is within tolerance and the item is still on the belt."""
    nan = jnp.array(jnp.nan, dtype=x0.dtype)
    pick_xy, t_pick, s1, s2, t_place = _moves(carry.robot_xy, x0[j], y0[j], t, slot_xy, params)
    t_free = t_place + params.place_dwell_s
    it = jnp.maximum(sense.item_of[j], 0)
    gone = carry.taken[it]
    ok = attempt & sense.grip_ok[j] & ~gone
    status = jnp.where(~attempt, EMPTY, jnp.where(ok, PICKED, jnp.where(gone, PHANTOM, PICK_FAILED)))
    sel = lambda m, a: jnp.where(m, a, nan)
    events = SlotEvents(
        item=jnp.where(attempt, j, -1),
        t_start=sel(attempt, t),
        t_pick=sel(attempt, t_pick),
        pick_xy=jnp.where(attempt, pick_xy, nan),
        t_place=sel(ok, t_place),
        place_xy=jnp.where(ok, slot_xy, nan),
        pick_path=sel(attempt, s1),
        place_path=sel(ok, s2),
        status=status.astype(jnp.int32),
        slot=jnp.where(ok, carry.filled, -1),
    )
    n_lanes = x0.shape[0]
    new = StepCarry(
        t=jnp.where(ok, t_free, jnp.where(attempt, t_pick + params.pick_dwell_s, carry.t)),
        robot_xy=jnp.where(ok, slot_xy, jnp.where(attempt, pick_xy, carry.robot_xy)),
        done=carry.done | ((jnp.arange(n_lanes) == j) & attempt),
        lost_t=carry.lost_t,
        src=carry.src,
        step=carry.step + 1,
        filled=carry.filled + ok.astype(jnp.int32),
        taken=carry.taken.at[it].set(gone | ok),
    )
    return new, events


def initial_carry(n: int, n_pad: int, t0, robot_xy, plan_shape: tuple = ()) -> StepCarry:
    """The carry at a beat's start: ``n`` items padded to ``n_pad`` (the padding starts
    done, so it is never a candidate), for a batch of plans of shape ``plan_shape``
    (trailing axes; ``()`` for one plan)."""
    dtype = robot_xy.dtype
    nb = len(plan_shape)
    return StepCarry(
        t=jnp.full(plan_shape, t0, dtype),
        robot_xy=jnp.broadcast_to(_trail(robot_xy, 1, nb), (2, *plan_shape)),
        done=jnp.broadcast_to(_col(jnp.arange(n_pad) >= n, nb), (n_pad, *plan_shape)),
        lost_t=jnp.full((n_pad, *plan_shape), jnp.inf, dtype=dtype),
        src=jnp.zeros(plan_shape, jnp.int32),
        step=jnp.zeros((), jnp.int32),
        filled=jnp.zeros(plan_shape, jnp.int32),
    )


def simulate_beat(
    items_xy,
    params: Params,
    policy: str = "greedy",
    t0=0.0,
    robot_xy=None,
    priority=None,
    unroll: int = 1,
    wait: bool = True,
    sense: Sensing | None = None,
    taken=None,
) -> BeatResult:
    """Simulate one beat: a ``lax.scan`` of :func:`beat_step` over its slots.

    Args:
        items_xy: (N, 2) item positions at t = 0 of the run's clock (x ascending).
        params: :class:`Params`; ``params.slots_mm`` is (M, 2).
        policy: a registered policy name (static; :mod:`deltasort_jax.engine.policies`).
        t0: () when the beat starts (the robot is free).
        robot_xy: (2,) robot position at t0 (default: ``params.start_xy_mm``).
        priority: (N,) rank of each item, for the ``order`` policy; or (N, *P) for a
            batch of P plans of this beat, simulated together (plan axes trailing;
            every output then has the trailing axes *P, see :func:`beat_step`).
        unroll: ``lax.scan`` unroll (static).
        wait: allow waiting for items to enter (static; needed unless every item is
            inside the workspace at ``t0``, see :func:`beat_step`).
        sense: a :class:`Sensing` of the N items (tracks) for a sensed run (one plan):
            the scan then runs one step per track (N >= attempts), filling the M slots
            of ``sense.slots_xy`` in order.
        taken: (n_true,) bool true items already placed (sensed runs).
    Returns:
        :class:`BeatResult` (per-slot events stacked on axis 0: (M, ...)).
    """
    dtype = params.belt_speed_mm_s.dtype
    items_xy = jnp.asarray(items_xy, dtype=dtype)
    n = items_xy.shape[0]
    if priority is None:
        priority = jnp.arange(n)
    priority = jnp.asarray(priority)
    plan_shape = priority.shape[1:]
    # pad the item axis to a multiple of _LANES with dummy items that start done
    # (never candidates): whole SIMD vectors and simpler reductions on the CPU
    n_pad = -(-n // _LANES) * _LANES
    x0 = jnp.pad(items_xy[:, 0], (0, n_pad - n), constant_values=_FAR_MM)
    y0 = jnp.pad(items_xy[:, 1], (0, n_pad - n))
    priority = jnp.pad(priority, ((0, n_pad - n),) + ((0, 0),) * len(plan_shape), constant_values=n_pad)
    robot_xy = params.start_xy_mm if robot_xy is None else robot_xy
    t0 = jnp.asarray(t0, dtype=dtype)
    robot_xy = jnp.asarray(robot_xy, dtype=dtype)
    carry = initial_carry(n, n_pad, t0, robot_xy, plan_shape)
    # tabulate the reachability deadlines only for a plan batch, which shares them
    tables = beat_tables(x0, y0, params, robot_xy, tabulate=len(plan_shape) > 0)
    xs = params.slots_mm
    if sense is not None:
        if plan_shape:
            raise ValueError("a sensed beat simulates one plan (priority must be (N,))")
        pad = (0, n_pad - n)
        sense = Sensing(
            avail_t=jnp.pad(jnp.asarray(sense.avail_t, dtype), pad, constant_values=jnp.inf),
            item_of=jnp.pad(jnp.asarray(sense.item_of, jnp.int32), pad),
            grip_ok=jnp.pad(jnp.asarray(sense.grip_ok, bool), pad),
            valid=jnp.pad(jnp.asarray(sense.valid, bool), pad),
            slots_xy=jnp.asarray(sense.slots_xy, dtype),
        )
        # a track is a candidate once it is inside the workspace *and* handed over
        tables = tables._replace(entry_t=jnp.maximum(tables.entry_t, sense.avail_t))
        carry = carry._replace(done=~sense.valid, taken=jnp.asarray(taken, bool))
        xs = jnp.zeros((n, 2), dtype)  # one step per track; the slot comes from sense
    step = functools.partial(
        beat_step, x0=x0, y0=y0, priority=priority, params=params, policy=policy, tables=tables, wait=wait,
        sense=sense,
    )
    rows = None if tables.deadline is None else tables.deadline[:-1]
    carry, ev = jax.lax.scan(step, carry, (xs, rows), unroll=unroll)
    # a beat ends when its last place dwell ends; items still pending at the end
    # (none in a well-formed beat) are counted as lost at the end of the beat.
    pending = ~carry.done
    lost_t = jnp.where(pending, carry.t, carry.lost_t)[:n]
    strokes = jnp.nansum(ev.pick_path, axis=0) + jnp.nansum(ev.place_path, axis=0)
    return BeatResult(
        beat_time_s=carry.t - t0,
        t_begin_s=jnp.broadcast_to(t0, carry.t.shape),
        t_end_s=carry.t,
        strokes_mm=strokes,
        # every item not placed is lost (or still pending); sensed: the box's empty slots
        misses=(n if sense is None else sense.slots_xy.shape[0]) - carry.filled,
        events=ev,
        lost_t=lost_t,
        robot_xy=carry.robot_xy,
        taken=carry.taken,
    )


def _to_trailing(params: Params, batched: bool) -> Params:
    """``params`` with the batch axis of every field moved from the front to the end
    (scalars (B,), slots (M, 2, B), start (2, B)); unchanged if not ``batched``."""
    if not batched:
        return params
    return jax.tree_util.tree_map(lambda a: jnp.moveaxis(jnp.asarray(a), 0, -1), params)


def simulate_beats(layouts, params: Params, policy: str = "greedy", priority=None) -> BeatResult:
    """B independent single beats at once: ``jax.vmap`` of :func:`simulate_beat` (with
    ``wait=False``: every item inside the workspace at the start), computed item-major.

    The beats are columns of (N, B) arrays and :func:`beat_step` runs on all of them
    with the batch axis trailing, so the least-cost search of a step is an elementwise
    min over the item rows across contiguous beats (where a ``vmap`` reduces each beat's
    short row on its own), and the reachability test of a step is exact on the first
    lanes only while every other pending item lies beyond :func:`sure_reach_x` (always
    the case for beats sorted by x; the full test otherwise). The same semantics as the
    vmapped :func:`simulate_beat` (tested equal on random beats); the two are compiled
    differently, so in float32 a choice within one rounding of a tie or of an item's
    last reachable instant can go the other way (measured: about 1 beat in 4,096 at
    25-45 mm/s; none in the paper's Tables at 7 mm/s), and times may differ in the last bit.
    Every item must lie inside the workspace at the start, x in (x_min, x_max] (as
    :func:`deltasort_jax.engine.simulate.check_layout` checks for single mode): there is
    no entry test.

    Args:
        layouts: (B, N, 2) beats, x ascending per beat, at t = 0.
        params: :class:`Params`, unbatched or with a leading axis B on every field (each
            beat its own parameters, :func:`deltasort_jax.runtime.evaluate.broadcast_params`).
        policy: a registered policy name (static).
        priority: (B, N) ranks for the ``order`` policy (default: item index).
    Returns:
        :class:`BeatResult` with a leading axis B on every field (events (B, M, ...)).
    """
    dtype = params.belt_speed_mm_s.dtype
    layouts = jnp.asarray(layouts, dtype=dtype)
    b, n, _ = layouts.shape
    pt = _to_trailing(params, jnp.ndim(params.belt_speed_mm_s) == 1)
    n_pad = -(-n // _LANES) * _LANES
    rows = ((0, n_pad - n), (0, 0))
    x0 = jnp.pad(layouts[:, :, 0].T, rows, constant_values=_FAR_MM)
    y0 = jnp.pad(layouts[:, :, 1].T, rows)
    priority = jnp.broadcast_to(jnp.arange(n), (b, n)) if priority is None else jnp.asarray(priority)
    priority = jnp.pad(priority.T, rows, constant_values=n_pad)
    start = jnp.asarray(pt.start_xy_mm, dtype)
    carry = initial_carry(n, n_pad, 0.0, start, (b,))
    slots = jnp.asarray(pt.slots_mm, dtype)  # (M, 2[, B])
    # the robot only ever leaves from the start or from a slot
    sources = jnp.concatenate([_trail(start, 1, 1)[None], _trail(slots, 2, 1)])  # (M + 1, 2, 1 or B)
    real_y = layouts[:, :, 1].T
    sure_x = sure_reach_x(sources, jnp.min(real_y, axis=0), jnp.max(real_y, axis=0), pt)
    # single beats: every item inside from the start (x in (x_min, x_max], the callers' layouts are
    # checked), so no entry test
    tables = BeatTables(entry_t=None, cross_t=cross_time(x0, pt), deadline=None, sure_x=sure_x)
    step = functools.partial(beat_step, x0=x0, y0=y0, priority=priority, params=pt, policy=policy,
                             tables=tables, wait=False)
    carry, ev = jax.lax.scan(step, carry, (slots, None))
    front = lambda a: jnp.moveaxis(a, -1, 0)  # batch axis first again
    lost_t = jnp.where(~carry.done, carry.t, carry.lost_t)[:n]
    strokes = jnp.nansum(ev.pick_path, axis=0) + jnp.nansum(ev.place_path, axis=0)
    return BeatResult(
        beat_time_s=carry.t,
        t_begin_s=jnp.zeros_like(carry.t),
        t_end_s=carry.t,
        strokes_mm=strokes,
        misses=n - carry.filled,
        events=jax.tree_util.tree_map(front, ev),
        lost_t=front(lost_t),
        robot_xy=front(carry.robot_xy),
        taken=None,
    )


def simulate_run(
    layout_xy,
    params: Params,
    policy: str = "greedy",
    mode: str = "single",
    priority=None,
    unroll: int = 1,
) -> BeatResult:
    """Simulate the beats of one layout.

    Args:
        layout_xy: (K, N, 2) items of K beats (beat k owns row k), at t = 0.
        params: :class:`Params` (unbatched; vmap this function to batch).
        policy: static policy name.
        mode: ``single`` -- every beat is independent, starts at t = 0 from
            ``start_xy_mm`` (Tables 2-3); ``continuous`` -- one stream on one clock,
            each beat starting when the previous one ends, from where it ended
            (Table 4).
        priority: (K, N) ranks for the ``order`` policy.
    Returns:
        :class:`BeatResult` with a leading beat axis K on every field.
    """
    layout_xy = jnp.asarray(layout_xy, dtype=params.belt_speed_mm_s.dtype)
    k, n, _ = layout_xy.shape
    if priority is None:
        priority = jnp.broadcast_to(jnp.arange(n), (k, n))
    if mode == "single":
        # single beats start with all items inside the workspace (check_layout), so
        # they never wait
        return jax.vmap(
            lambda xy, pr: simulate_beat(xy, params, policy, priority=pr, unroll=unroll, wait=False)
        )(layout_xy, priority)

    def one_beat(carry, inputs):
        t, robot_xy = carry
        xy, pr = inputs
        res = simulate_beat(xy, params, policy, t0=t, robot_xy=robot_xy, priority=pr, unroll=unroll)
        return (res.t_end_s, res.robot_xy), res

    dtype = params.belt_speed_mm_s.dtype
    init = (jnp.zeros((), dtype), jnp.asarray(params.start_xy_mm, dtype))
    _, res = jax.lax.scan(one_beat, init, (layout_xy, priority))
    return res


def simulate_run_sensed(tracks_xy, sense: Sensing, n_true: int, params: Params, policy: str = "greedy",
                        mode: str = "single", unroll: int = 1) -> BeatResult:
    """Simulate a run whose items are the front end's tracks (``docs/model.md#the-front-end``).

    Args:
        tracks_xy: (K, P, 2) track positions at t = 0 (the run's clock), grouped into
            the beats (boxes) they are offered to; padding rows are not ``valid``.
        sense: :class:`Sensing` with (K, P) fields (``slots_xy`` (M, 2) shared); in
            single mode ``item_of`` indexes the beat's own true items, in continuous
            mode the run's.
        n_true: true items per beat (single) or in the run (continuous) (static).
        params, policy, mode, unroll: as :func:`simulate_run`.
    Returns:
        :class:`BeatResult` with a leading beat axis K (``taken`` None: the placed
        items are the ``PICKED`` steps' ``item_of``).
    """
    tracks_xy = jnp.asarray(tracks_xy, dtype=params.belt_speed_mm_s.dtype)
    k, p, _ = tracks_xy.shape
    priority = jnp.broadcast_to(jnp.arange(p), (k, p))
    taken0 = jnp.zeros((n_true,), bool)
    per_beat = Sensing(sense.avail_t, sense.item_of, sense.grip_ok, sense.valid,
                       jnp.broadcast_to(sense.slots_xy, (k,) + sense.slots_xy.shape))
    if mode == "single":
        # tracks may be handed over after t = 0 (latency): the beat may wait
        return jax.vmap(
            lambda xy, pr, se: simulate_beat(xy, params, policy, priority=pr, unroll=unroll, wait=True,
                                             sense=se, taken=taken0)._replace(taken=None)
        )(tracks_xy, priority, per_beat)

    def one_beat(carry, inputs):
        t, robot_xy, taken = carry
        xy, pr, se = inputs
        res = simulate_beat(xy, params, policy, t0=t, robot_xy=robot_xy, priority=pr, unroll=unroll,
                            sense=se, taken=taken)
        return (res.t_end_s, res.robot_xy, res.taken), res._replace(taken=None)

    dtype = params.belt_speed_mm_s.dtype
    init = (jnp.zeros((), dtype), jnp.asarray(params.start_xy_mm, dtype), taken0)
    _, res = jax.lax.scan(one_beat, init, (tracks_xy, priority, per_beat))
    return res


@functools.partial(jax.jit, static_argnames=("policy", "mode", "unroll"))
def simulate_run_jit(layout_xy, params, priority=None, *, policy="greedy", mode="single", unroll=1):
    """Jitted :func:`simulate_run` (policy, mode static; params traced)."""
    return simulate_run(layout_xy, params, policy, mode, priority, unroll)


# The largest run (or sweep chunk of runs) held at once by simulate, joint-report and the
# experiment commands: beats x items_per_beat <= MAX_RUN_ITEMS, and at most the available
# memory at RUN_BYTES_PER_ITEM per item (layout, the per-slot event arrays in float64,
# their NumPy copies and the event table, with room to spare).
MAX_RUN_ITEMS = 2**24
RUN_BYTES_PER_ITEM = 512


def _free_memory_bytes() -> int | None:
    """Memory available to a new allocation on this host, bytes: Linux's ``MemAvailable``
    (free plus reclaimable caches), else the free pages; None where the OS does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, ValueError, OSError):
        return None


def check_run_size(n_beats: int, scene, name: str = "beats") -> int:
    """Refuse a run (or a batch of runs) too large to hold: ``n_beats * items_per_beat``
    items must be at most :data:`MAX_RUN_ITEMS` and fit the free memory at
    :data:`RUN_BYTES_PER_ITEM` each.

    Args:
        n_beats: beats held at once (of one run, or of every run of a sweep chunk).
        scene: the scene (its ``items_per_beat``).
        name: what the error names (the option that sets ``n_beats``).
    Returns:
        ``n_beats``. Raises ``ValueError`` naming ``name`` and the largest allowed value.
    """
    n = scene.items_per_beat
    limit = MAX_RUN_ITEMS // n
    free = _free_memory_bytes()
    if free is not None:
        limit = max(1, min(limit, free // (RUN_BYTES_PER_ITEM * n)))
    if n_beats > limit:
        raise ValueError(
            f"{name} must be <= {limit}, got {n_beats}: one run holds at most {MAX_RUN_ITEMS} items "
            f"(beats x items_per_beat = {n}) and needs {RUN_BYTES_PER_ITEM} bytes of available memory per item"
        )
    return n_beats


def check_layout(layout_xy, scene, mode: str) -> np.ndarray:
    """Validate a (K, N, 2) layout before any tracing; returns it as float64."""
    arr = np.asarray(layout_xy, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[2] != 2:
        raise ValueError(f"layout must have shape (beats, items_per_beat, 2), got {arr.shape}")
    if arr.shape[1] != scene.items_per_beat:
        raise ValueError(
            f"items per beat in the layout ({arr.shape[1]}) must equal the number of slots "
            f"items_per_beat = {scene.items_per_beat}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("layout contains NaN or infinite coordinates")
    y = arr[..., 1]
    if np.any(y < scene.belt_y_min_mm) or np.any(y > scene.belt_y_max_mm):
        raise ValueError(
            f"layout y must lie on the belt, in [belt_y_min_mm, belt_y_max_mm] = "
            f"[{scene.belt_y_min_mm}, {scene.belt_y_max_mm}], got [{y.min()}, {y.max()}]"
        )
    x = arr[..., 0]
    if np.any(x <= scene.x_min_mm):
        raise ValueError(f"layout x must be > x_min_mm = {scene.x_min_mm} (items already lost)")
    if mode == "single" and np.any(x > scene.x_max_mm):
        raise ValueError(
            f"in single mode every item must lie inside the workspace at the beat's start, "
            f"x in (x_min_mm, x_max_mm] = ({scene.x_min_mm}, {scene.x_max_mm}]; got x up to {x.max()}"
        )
    # a continuous stream's items lie within its extent, x_max + K L_beat, plus one
    # workspace length of margin; an item further upstream would arrive long after the
    # run and make its clock meaningless
    x_far = scene.x_max_mm + arr.shape[0] * scene.beat_length_mm + (scene.x_max_mm - scene.x_min_mm)
    if mode == "continuous" and np.any(x > x_far):
        raise ValueError(
            f"in continuous mode every item must lie within the stream's extent, x <= x_max_mm + "
            f"beats * beat_length_mm + (x_max_mm - x_min_mm) = {x_far:g} mm; got x up to {x.max()}"
        )
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return arr
