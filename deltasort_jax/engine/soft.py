"""The soft (differentiable) beat step: the engine's step with its choice relaxed.

The exact step (:func:`deltasort_jax.engine.simulate.beat_step`) picks
``argmin_j L_j`` of the policy's cost. :func:`soft_beat_step` takes a fraction
``w_j`` of every available item instead -- an entropic softmin of ``L`` at a
temperature, capped by the mass the item has left (:func:`capped_softmin`) -- and
advances the clock by the ``w``-expected step duration; items are taken and lost
fractionally (an item's "availability" mass). Losses use a logistic of the
reachability margin (the inequality of :func:`deltasort_jax.model.motion.reachable`)
instead of its step. Everything else is the engine's: the policy's cost function
(:func:`deltasort_jax.engine.policies.get_policy`, the same :class:`StepView`), the
entry time, eq. 9's interception and the move durations of
:mod:`deltasort_jax.model.motion`. As the temperature and the margin scale go to 0
the soft run is the exact simulator (tested), and its beat times are differentiable
in every traced parameter (the lambda study optimises ``log(lambda)`` through
:func:`deltasort_jax.runtime.evaluate.surrogate_value_and_grad`, which batches runs).
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..model.motion import entry_time, intercept_time, move_duration, reach_margin
from .policies import StepView, get_policy

# Newton steps of eq. 9 in the soft step, fewer than the engine's 6: the soft step
# solves eq. 9 for every item at every slot, and the surrogate only gives the tuner
# its search direction (every tuned lambda is scored with the exact simulator)
SOFT_INTERCEPT_STEPS = 3


class SoftCarry(NamedTuple):
    """State of the relaxed beat (N items).

    Fields:
        t: () clock, s (an expectation under the soft choices).
        robot_xy: (2,) robot position, mm (always the last slot: it does not depend
            on the choice).
        avail: (N,) availability mass of each item in [0, 1] (1: pending, 0: taken or
            lost).
        lost: () lost mass so far (items).
    """

    t: Any
    robot_xy: Any
    avail: Any
    lost: Any


def soft_reach(t, robot_xy, x0, y0, params, reach_scale_mm):
    """Item x at t, entry mask, a smooth "still reachable" weight in (0, 1), entry times.

    The weight is the logistic of :func:`deltasort_jax.model.motion.reach_margin` with scale
    ``reach_scale_mm``; it tends to the exact step as the scale goes to 0.

    Args:
        t: () decision time, s.
        robot_xy: (2,) robot position, mm.
        x0, y0: (N,) item positions at t = 0, mm.
        reach_scale_mm: () logistic scale, mm.
    Returns:
        x (N,) mm, entered (N,) bool, p_ok (N,), entry (N,) s
        (:func:`deltasort_jax.model.motion.entry_time`).
    """
    x = x0 - params.belt_speed_mm_s * t
    p_ok = jax.nn.sigmoid(reach_margin(robot_xy, x, y0, params) / reach_scale_mm)
    entry = entry_time(x0, params)
    entered = (x <= params.x_max_mm) | (t >= entry)
    return x, entered, p_ok, entry


def capped_softmin(cost, avail, cand, temperature, iterations: int = 60):
    """Soft choice of one unit of mass among items with capacities (entropic, capped).

    Solves ``r = argmin_{0 <= r <= avail, sum r = m} <r, cost> - T H(r)`` with
    ``m = min(1, sum avail)``: ``r_j = min(avail_j, exp((tau - cost_j) / T))`` with the
    threshold ``tau`` found by bisection. Its gradient comes from the implicit
    function theorem (one Newton step whose value is exactly zero), not from the
    bisection. As ``T -> 0`` with 0/1 capacities, ``r`` is the indicator of the
    masked argmin (the exact policy's pick).

    Args:
        cost: (N,) the policy's cost (eq. 11 for ``greedy``, mm).
        avail: (N,) capacities in [0, 1].
        cand: (N,) bool, the candidates.
        temperature: () in the unit of the cost.
        iterations: bisection steps (static).
    Returns:
        (N,) r >= 0, zero off ``cand``, summing to ``min(1, sum avail[cand])``.
    """
    dtype = cost.dtype
    a = jnp.where(cand, avail, 0.0)
    target = jnp.minimum(1.0, jnp.sum(a))
    log_a = jnp.log(jnp.where(cand & (a > 0), a, 1.0))
    c = jnp.where(cand, cost, 0.0)
    n = cost.shape[0]

    def mass(tau):
        logr = jnp.minimum(log_a, (tau - c) / temperature)
        return jnp.where(cand & (a > 0), jnp.exp(logr), 0.0)

    c_sg = jax.lax.stop_gradient(c)
    big = jnp.asarray(1e30, dtype)
    lo0 = jnp.min(jnp.where(cand, c_sg, big)) + jax.lax.stop_gradient(temperature) * (
        jnp.log(jnp.maximum(jax.lax.stop_gradient(target), 1e-30)) - math.log(n))
    hi0 = jnp.max(jnp.where(cand, c_sg, -big))

    def bisect(_, b):
        lo, hi = b
        mid = 0.5 * (lo + hi)
        under = jnp.sum(jax.lax.stop_gradient(mass(mid))) < jax.lax.stop_gradient(target)
        return jnp.where(under, mid, lo), jnp.where(under, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iterations, bisect, (lo0, hi0))
    tau0 = jax.lax.stop_gradient(0.5 * (lo + hi))
    r0 = mass(tau0)
    # d tau / d(cost, avail) by the implicit function theorem: F(tau) = sum r - target = 0,
    # dF/dtau = sum of the uncapped r / T (entries at the cap boundary count as uncapped)
    free = cand & (a > 0) & ((tau0 - c) / temperature <= log_a + 1e-9)
    slope = jax.lax.stop_gradient(jnp.sum(jnp.where(free, r0, 0.0)) / temperature)
    safe_slope = jnp.where(slope > 0, slope, 1.0)
    corr = jnp.where(slope > 0, (jnp.sum(r0) - target) / safe_slope, 0.0)
    tau = tau0 - (corr - jax.lax.stop_gradient(corr))  # value tau0, gradient of the root
    r = mass(tau)
    total = jnp.sum(r)
    return jnp.minimum(r * (target / jnp.where(total > 0, total, 1.0)), a)


def soft_beat_step(carry: SoftCarry, slot_xy, *, x0, y0, params, temperature, reach_scale_mm,
                   policy: str = "greedy", eps: float = 1e-6,
                   intercept_iterations: int = SOFT_INTERCEPT_STEPS):
    """One relaxed step of :func:`deltasort_jax.engine.simulate.beat_step`.

    Differences from the exact step, all of which vanish as ``temperature`` and
    ``reach_scale_mm`` go to 0: items are lost with weight ``1 - p_ok`` (logistic of
    the reachability margin) instead of all-or-nothing; the pick is a distribution
    ``w`` over available items, the softmin of the policy's cost ``L`` capped by their
    mass, instead of the argmin; the clock advances by the ``w``-expected step
    duration (eq. 9 interception, dwells, place move: the motion law's functions);
    each item's availability shrinks by ``w``. An item counts as pending while its
    mass exceeds ``eps``. The choice ``w = capped_softmin(L, avail)`` moves exactly
    one unit of mass per filled slot (no item gives more than it has), so mass is
    conserved: taken + lost + pending = N at all times.

    Args:
        carry: :class:`SoftCarry`.
        slot_xy: (2,) slot B_i, mm.
        x0, y0: (N,) item positions at t = 0, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched, traced).
        temperature: () softmin temperature, in the unit of the policy's cost (mm
            for ``greedy``, eq. 11).
        reach_scale_mm: () logistic scale of the reachability margin, mm.
        policy: a registered policy whose cost is a real number (static; not an
            indexed one such as ``order``).
        eps: mass below which an item no longer counts as pending.
        intercept_iterations: Newton steps of eq. 9 (static).
    Returns:
        (new carry, expected step duration in s (0 if the slot stays empty)).
    """
    pol = get_policy(policy)
    if pol.indexed:
        raise ValueError(f"policy {policy!r} has indexed (integer) costs: the soft step needs real costs")
    # 1. soft losses at the decision time
    _, entered, p_ok, entry = soft_reach(carry.t, carry.robot_xy, x0, y0, params, reach_scale_mm)
    lost_now = carry.avail * (1.0 - p_ok)
    avail = carry.avail - lost_now
    lost = carry.lost + jnp.sum(lost_now)
    # 2. nothing entered yet: wait for the first pending item (as the exact step)
    pending = avail > eps
    first_entry = jnp.min(jnp.where(pending, entry, jnp.inf))
    must_wait = ~(pending & entered).any() & pending.any() & jnp.isfinite(first_entry)
    t = jnp.where(must_wait, jnp.maximum(carry.t, jnp.where(jnp.isfinite(first_entry), first_entry, 0.0)),
                  carry.t)
    x, entered, p_ok2, _ = soft_reach(t, carry.robot_xy, x0, y0, params, reach_scale_mm)
    lost_wait = jnp.where(must_wait, avail * (1.0 - p_ok2), 0.0)
    avail = avail - lost_wait
    lost = lost + jnp.sum(lost_wait)
    cand = (avail > eps) & entered
    has = cand.any()
    # 3. soft choice: capped softmin of the policy's cost over the available items
    view = StepView(x_mm=x, y_mm=y0, robot_xy_mm=carry.robot_xy, slot_xy_mm=slot_xy,
                    priority=jnp.zeros_like(x, jnp.int32))
    w = capped_softmin(pol.cost_fn(view, params), avail, cand, temperature)
    # durations of every candidate pick (eq. 9, dwells, place move)
    tau = intercept_time(carry.robot_xy, jnp.stack([x, y0]), params, iterations=intercept_iterations)
    pick_x = x - params.belt_speed_mm_s * tau
    d2 = jnp.sqrt((slot_xy[0] - pick_x) ** 2 + (slot_xy[1] - y0) ** 2)
    dur = tau + params.pick_dwell_s + move_duration(d2, params) + params.place_dwell_s
    step = jnp.where(has, jnp.sum(w * jnp.where(cand, dur, 0.0)), 0.0)
    new = SoftCarry(
        t=t + step,
        robot_xy=jnp.where(has, slot_xy, carry.robot_xy),
        avail=jnp.where(has, jnp.maximum(avail - w, 0.0), avail),
        lost=lost,
    )
    return new, step


def soft_simulate_beat(items_xy, params, temperature, reach_scale_mm, t0=0.0, robot_xy=None,
                       policy: str = "greedy"):
    """Relaxed :func:`deltasort_jax.engine.simulate.simulate_beat`: ``lax.scan`` of
    :func:`soft_beat_step` over the slots.

    Args:
        items_xy: (N, 2) items at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        temperature, reach_scale_mm: see :func:`soft_beat_step`.
        t0: () when the beat starts, s.
        robot_xy: (2,) robot position at t0 (default ``params.start_xy_mm``).
        policy: see :func:`soft_beat_step` (static).
    Returns:
        (beat_time_s, t_end_s, robot_xy (2,), lost mass incl. mass left at the end).
    """
    dtype = params.belt_speed_mm_s.dtype
    items_xy = jnp.asarray(items_xy, dtype)
    n = items_xy.shape[0]
    robot_xy = params.start_xy_mm if robot_xy is None else robot_xy
    t0 = jnp.asarray(t0, dtype)
    carry = SoftCarry(t=t0, robot_xy=jnp.asarray(robot_xy, dtype), avail=jnp.ones(n, dtype),
                      lost=jnp.zeros((), dtype))
    step = functools.partial(soft_beat_step, x0=items_xy[:, 0], y0=items_xy[:, 1], params=params,
                             temperature=temperature, reach_scale_mm=reach_scale_mm, policy=policy)
    carry, _ = jax.lax.scan(step, carry, params.slots_mm)
    lost = carry.lost + jnp.sum(carry.avail)  # mass still pending at the end is lost
    return carry.t - t0, carry.t, carry.robot_xy, lost


def soft_simulate_run(layout_xy, params, temperature, reach_scale_mm, mode: str = "continuous",
                      policy: str = "greedy"):
    """Relaxed :func:`deltasort_jax.engine.simulate.simulate_run`.

    Args:
        layout_xy: (K, N, 2) items of K beats at t = 0, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        temperature, reach_scale_mm: see :func:`soft_beat_step`.
        mode: ``single`` (independent beats) or ``continuous`` (one clock).
        policy: see :func:`soft_beat_step` (static).
    Returns:
        beat_time_s (K,), t_end_s (K,), lost (K,) lost mass per beat.
    """
    dtype = params.belt_speed_mm_s.dtype
    layout_xy = jnp.asarray(layout_xy, dtype)
    if mode == "single":
        bt, te, _, lost = jax.vmap(
            lambda xy: soft_simulate_beat(xy, params, temperature, reach_scale_mm, policy=policy))(layout_xy)
        return bt, te, lost

    def one(carry, xy):
        t, robot = carry
        bt, te, robot, lost = soft_simulate_beat(xy, params, temperature, reach_scale_mm, t, robot, policy)
        return (te, robot), (bt, te, lost)

    init = (jnp.zeros((), dtype), jnp.asarray(params.start_xy_mm, dtype))
    _, (bt, te, lost) = jax.lax.scan(one, init, layout_xy)
    return bt, te, lost


def surrogate_objective(log_lam, stream_xy, params, temperature, reach_scale_mm, miss_penalty_s,
                        policy: str = "greedy"):
    """Surrogate objective of one continuous run: mean beat time + ``miss_penalty_s``
    * lost items per beat, s.

    Args:
        log_lam: () log lambda of the run (replaces ``params.lam``).
        stream_xy: (K, N, 2) the run's stream, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        temperature, reach_scale_mm: see :func:`soft_beat_step`.
        miss_penalty_s: () s per lost item.
        policy: see :func:`soft_beat_step` (static).
    Returns:
        () s.
    """
    p = params._replace(lam=jnp.exp(log_lam))
    bt, te, lost = soft_simulate_run(stream_xy, p, temperature, reach_scale_mm, policy=policy)
    k = bt.shape[0]
    return te[-1] / k + miss_penalty_s * jnp.sum(lost) / k
