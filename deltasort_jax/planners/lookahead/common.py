"""What the look-ahead planners share: their configs, the decision scan and the base ranking.

Every look-ahead planner (``exact``, ``dp``, ``rollout``, ``beam``) is a *decision
rule*: at each slot of a beat it looks at the engine's state (the clock, the robot,
the items taken and lost) and names the candidate to pick. :func:`plan_by_decisions`
runs such a rule through the beat: at each slot it computes the step's candidates
exactly as :func:`deltasort_jax.engine.simulate.beat_step` does (losses, waiting for
items to enter), asks the rule, and advances the state with the engine's own
``beat_step`` (``order`` policy, the chosen item ranked first). The picks in slot order
are the plan (``priority``); the engine's replay of that plan (``planners.base``) is
then the same sequence of steps, so the planner's simulation and the reported one are
one physics (:mod:`deltasort_jax.model.motion`).

Look-ahead (``lookahead_mm``, traced): at a decision at time ``t`` a planner may use the
items of the beat with ``x0 - v t <= x_max + lookahead_mm`` (inside the workspace, or at
most that far upstream of it: what a camera upstream of the workspace has seen). With
0 only items that have entered are known. Single beats start with every item inside,
so it matters in continuous mode only. A planner still never picks an item that has not
entered (the engine's candidates).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ...engine.policies import StepView, get_policy, standalone_policies
from ...engine.simulate import beat_step, beat_tables, initial_carry
from ...model.motion import entry_time, reachable
from ..base import Plan

LANES = 16  # the item axis is padded to a multiple of this (as the engine does)
FAR_MM = 1e9  # x of the padding items (never entered, never candidates)
MAX_EXACT_ITEMS = 20  # the subset DP holds 2^n states: 2^20 = 1 048 576 at most
MAX_WINDOW = MAX_EXACT_ITEMS
MAX_WIDTH = 64
MAX_BEAM = 64


class LookaheadParams(NamedTuple):
    """The look-ahead planners' traced numbers.

    Fields:
        lookahead_mm: () how far upstream of ``x_max`` a planner sees items, mm (>= 0).
    """

    lookahead_mm: Any = 0.0


def check_lookahead_params(pp: LookaheadParams) -> LookaheadParams:
    """``ValueError`` unless ``lookahead_mm`` is a finite number >= 0."""
    if not isinstance(pp, LookaheadParams):
        raise ValueError(f"planner_params must be a LookaheadParams, got {type(pp).__name__}")
    v = pp.lookahead_mm
    if isinstance(v, bool) or jnp.ndim(v) != 0 or not (math.isfinite(float(v)) and float(v) >= 0):
        raise ValueError(f"lookahead_mm must be a finite number >= 0 mm, got {v!r}")
    return pp


def _int_in(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


def _check_base(base: Any) -> None:
    allowed = standalone_policies()
    if base not in allowed:
        raise ValueError(f"base must be one of the policies {allowed}, got {base!r}")


def _check_common(cfg) -> None:
    v = cfg.lookahead_mm
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
        raise ValueError(f"lookahead_mm must be a finite number >= 0 mm, got {v!r}")
    _int_in("beat_batch", cfg.beat_batch, 1, 1_000_000)
    _int_in("unroll", cfg.unroll, 1, 1000)


@dataclasses.dataclass(frozen=True)
class ExactConfig:
    """``exact``: the subset DP over all items of a beat (at most 20).

    Attributes:
        lookahead_mm: look-ahead, mm (module docstring; traced).
        beat_batch: beats planned at once (a beat of 20 items holds ~30 MB of DP tables).
        unroll: ``lax.scan`` unroll of the replay.
    """

    lookahead_mm: float = 0.0
    beat_batch: int = 4
    unroll: int = 1

    def __post_init__(self) -> None:
        _check_common(self)


@dataclasses.dataclass(frozen=True)
class DPConfig:
    """``dp``: at each decision the exact DP over the next ``window`` items ranked by ``base``,
    its first pick chosen by completing the best sets of its last ``tail`` layers, over
    ``shifts`` windows (the ranks ``0..W-1``, ``1..W``, ...).

    Attributes:
        window: W, items per DP (1..20; 2^W states per decision).
        base: the policy that ranks the items into the window (``fs``: the most
            downstream first, Han et al.'s FIFO start) and completes the layers' sets.
        tail: L, DP layers compared (0..20, at most W used): the best set of the most items the window
            allows, of one fewer, ..., each followed by ``base`` (:mod:`.dp`); 0 or 1: the
            window's DP alone (the best set of the most items).
        tail_horizon: base-policy picks simulated after the window in each completion
            (1..1000; the completions end at the same slot, ``W + tail_horizon`` after the
            decision's, or at the beat's end).
        shifts: S, windows per decision (1..20): the window of ranks ``s .. s + W - 1`` for
            ``s = 0 .. S - 1`` (the items ranked before ``s`` left to the completions),
            each chosen as above; the best (items lost, then the end; a shifted window only
            by more than 1e-6) names the first pick. 1 (the default): the window of the first W
            ranks. Helps where many items must be lost, costs S times the DP (:mod:`.dp`).
        lookahead_mm, beat_batch, unroll: as :class:`ExactConfig`.
    """

    window: int = 9
    base: str = "fs"
    tail: int = 3
    tail_horizon: int = 9
    shifts: int = 1
    lookahead_mm: float = 0.0
    beat_batch: int = 32
    unroll: int = 1

    def __post_init__(self) -> None:
        _int_in("window", self.window, 1, MAX_WINDOW)
        _int_in("tail", self.tail, 0, MAX_WINDOW)
        _int_in("tail_horizon", self.tail_horizon, 1, 1000)
        _int_in("shifts", self.shifts, 1, MAX_WINDOW)
        _check_base(self.base)
        _check_common(self)


@dataclasses.dataclass(frozen=True)
class RolloutConfig:
    """``rollout``: score the ``width`` best candidates of ``base`` by simulating ``base``
    for ``horizon`` more picks (``None``: to the end of the beat), pick the best.

    Attributes:
        base: the base policy (its own choice is always among the candidates).
        width: M, candidates scored per decision (1..64).
        horizon: H, base-policy picks after the candidate (``None``: to the end of the beat).
        lookahead_mm, beat_batch, unroll: as :class:`ExactConfig`.
    """

    base: str = "fs"
    width: int = 4
    horizon: int | None = None
    lookahead_mm: float = 0.0
    beat_batch: int = 16
    unroll: int = 1

    def __post_init__(self) -> None:
        _check_base(self.base)
        _int_in("width", self.width, 1, MAX_WIDTH)
        if self.horizon is not None:
            _int_in("horizon", self.horizon, 1, 1000)
        _check_common(self)


@dataclasses.dataclass(frozen=True)
class BeamConfig:
    """``beam``: beam search ``horizon`` picks deep keeping the ``beam`` best partial
    orders (each expanded by its ``width`` best candidates by ``base``), the leaves
    completed with ``base`` to the end of the beat; the first pick of the best is taken.

    Attributes:
        beam: B, partial orders kept per level (1..64).
        horizon: H, levels (picks) searched per decision.
        width: children per partial order (its best candidates by ``base``).
        base: the ranking and completion policy.
        lookahead_mm, beat_batch, unroll: as :class:`ExactConfig`.
    """

    beam: int = 4
    horizon: int = 3
    width: int = 4
    base: str = "fs"
    lookahead_mm: float = 0.0
    beat_batch: int = 16
    unroll: int = 1

    def __post_init__(self) -> None:
        _int_in("beam", self.beam, 1, MAX_BEAM)
        _int_in("horizon", self.horizon, 1, 1000)
        _int_in("width", self.width, 1, MAX_WIDTH)
        _check_base(self.base)
        _check_common(self)


def static_of(config):
    """The static part of a look-ahead config (the ``jit`` key): all but ``lookahead_mm``."""
    return dataclasses.replace(config, lookahead_mm=0.0)


def params_of(config) -> LookaheadParams:
    return LookaheadParams(float(config.lookahead_mm))


def check_config_items(name: str, config, n: int):
    """``config`` if its sizes fit a beat of ``n`` items (``window``, ``width``,
    ``horizon``, ``beam`` at most ``n``; ``exact``: ``n`` at most 20), else ``ValueError``
    naming the option; returns it."""
    if name == "exact" and n > MAX_EXACT_ITEMS:
        raise ValueError(f"planner 'exact' plans at most {MAX_EXACT_ITEMS} items per beat (2^n DP states), "
                         f"got items_per_beat = {n}; use 'dp' with --window W <= {MAX_EXACT_ITEMS}")
    for field in ("window", "width", "horizon", "beam"):
        check_items(name, field, getattr(config, field, None), n)
    return config


def check_items(name: str, field: str, value: int | None, n: int) -> None:
    """``ValueError`` if a size of the config exceeds the beat's ``n`` items (at trace
    time, before anything compiles)."""
    if value is not None and value > n:
        raise ValueError(f"{field} (--{field}) must be an integer in [1, items_per_beat = {n}] for planner "
                         f"{name!r}, got {value}")


# ---------------------------------------------------------------------------------
# the beat's padded items and the step's candidates (the engine's rules)
# ---------------------------------------------------------------------------------
class Beat(NamedTuple):
    """A beat's items padded to a multiple of :data:`LANES` (padding starts done).

    Fields:
        x0, y0: (n_pad,) item positions at t = 0, mm.
        entry_t: (n_pad,) when each item crosses x_max, s.
        n: static number of real items.
    """

    x0: Any
    y0: Any
    entry_t: Any
    n: int


def pad_beat(items_xy, params) -> Beat:
    dtype = params.belt_speed_mm_s.dtype
    items_xy = jnp.asarray(items_xy, dtype)
    n = items_xy.shape[0]
    n_pad = -(-n // LANES) * LANES
    x0 = jnp.pad(items_xy[:, 0], (0, n_pad - n), constant_values=FAR_MM)
    y0 = jnp.pad(items_xy[:, 1], (0, n_pad - n))
    return Beat(x0, y0, entry_time(x0, params), n)


def decision_state(carry, beat: Beat, params, wait: bool):
    """The decision at the next slot, as :func:`deltasort_jax.engine.simulate.beat_step`
    steps 1-2 compute it (single plan): the decision time, the candidates, and the done
    mask with the items lost now.

    Returns:
        t () s, cand (n_pad,) bool, done (n_pad,) bool.
    """
    x0, y0, entry_t = beat.x0, beat.y0, beat.entry_t
    inf = jnp.array(jnp.inf, x0.dtype)

    def cands(t, done):
        pending = ~done
        ok = reachable(carry.robot_xy, x0 - params.belt_speed_mm_s * t, y0, params)
        return pending & ok & (t >= entry_t), pending & ~ok

    cand, lost_now = cands(carry.t, carry.done)
    done = carry.done | lost_now
    t = carry.t
    if wait:
        pending = ~done
        first_entry = jnp.min(jnp.where(pending, entry_t, inf))
        must_wait = ~cand.any() & pending.any() & jnp.isfinite(first_entry)
        t = jnp.where(must_wait, jnp.maximum(carry.t, first_entry), carry.t)
        cand2, lost_later = cands(t, done)
        cand = jnp.where(must_wait, cand2, cand)
        done = done | (lost_later & must_wait)
    return t, cand, done


def visible(beat: Beat, t, params, pp: LookaheadParams):
    """(n_pad,) items the planner knows at ``t``: at most ``lookahead_mm`` upstream of x_max."""
    return beat.x0 - params.belt_speed_mm_s * t <= params.x_max_mm + pp.lookahead_mm


def slot_at(params, i):
    """(2,) slot ``i`` (clamped to the last one), mm."""
    m = params.slots_mm.shape[0]
    return jnp.asarray(params.slots_mm, params.belt_speed_mm_s.dtype)[jnp.minimum(i, m - 1)]


def base_cost(base: str, beat: Beat, t, robot_xy, slot_xy, params):
    """(n_pad,) the base policy's costs at the decision (positions at ``t``)."""
    view = StepView(x_mm=beat.x0 - params.belt_speed_mm_s * t, y_mm=beat.y0, robot_xy_mm=robot_xy,
                    slot_xy_mm=slot_xy, priority=jnp.arange(beat.x0.shape[0], dtype=jnp.int32))
    return get_policy(base).cost_fn(view, params)


def ranked(cost, eligible, k: int):
    """The ``k`` eligible items of least cost (ties: lowest index, the engine's rule)
    and whether each of them is eligible: (k,) int32, (k,) bool."""
    key = jnp.where(eligible, cost.astype(jnp.result_type(float)), jnp.inf)
    idx = jnp.argsort(key, stable=True)[:k].astype(jnp.int32)
    return idx, eligible[idx]


def one_hot_priority(j, n_pad: int):
    """Ranks that make item ``j`` the plan's first (the rest by index)."""
    return jnp.where(jnp.arange(n_pad) == j, 0, 1).astype(jnp.int32)


def engine_step(carry, beat: Beat, params, j, slot_xy, wait: bool, policy: str = "order"):
    """One engine step (:func:`deltasort_jax.engine.simulate.beat_step`, single plan):
    item ``j`` is picked if it is a candidate (``policy="order"``), or the base policy's
    choice (``policy=base``). Returns (new carry, item picked or -1)."""
    n_pad = beat.x0.shape[0]
    tables = beat_tables(beat.x0, beat.y0, params, carry.robot_xy, tabulate=False)
    new, ev = beat_step(carry, (slot_xy, None), x0=beat.x0, y0=beat.y0, priority=one_hot_priority(j, n_pad),
                        params=params, policy=policy, tables=tables, wait=wait)
    return new, ev.item


def start_carry(beat: Beat, params, t0, robot_xy):
    dtype = params.belt_speed_mm_s.dtype
    robot_xy = params.start_xy_mm if robot_xy is None else robot_xy
    return initial_carry(beat.n, beat.x0.shape[0], jnp.asarray(t0, dtype), jnp.asarray(robot_xy, dtype))


def priority_from_picks(picks, n: int):
    """(n,) int32 ranks from the picks in slot order (M,) (-1: empty slot): the k-th pick
    gets rank k, items never picked come after, by index."""
    m = picks.shape[0]
    pri = m + jnp.arange(n, dtype=jnp.int32)
    return pri.at[jnp.where(picks >= 0, picks, n)].set(jnp.arange(m, dtype=jnp.int32), mode="drop")


def plan_by_decisions(decide, items_xy, params, *, t0, robot_xy, wait: bool, unroll: int = 1):
    """Run a decision rule through one beat with the engine's step; returns (priority (N,),
    picks (M,) in slot order (-1: empty), the time the beat ends (s)).

    ``decide(carry, beat, t, cand, done) -> j`` names the item (padded index) to pick at
    the decision time ``t`` among the candidates ``cand`` (``done``: taken or lost, with
    the losses of this decision); it is called once per slot inside a ``lax.scan``.
    """
    beat = pad_beat(items_xy, params)
    carry = start_carry(beat, params, t0, robot_xy)

    def step(carry, slot_xy):
        t, cand, done = decision_state(carry, beat, params, wait)
        j = decide(carry, beat, t, cand, done)
        carry, item = engine_step(carry, beat, params, j, slot_xy, wait)
        return carry, item

    slots = jnp.asarray(params.slots_mm, params.belt_speed_mm_s.dtype)
    carry, picks = jax.lax.scan(step, carry, slots, unroll=unroll)
    return priority_from_picks(picks, beat.n), picks, carry.t


def plan_beat_with(decide, items_xy, params, static, planner_params, *, t0, robot_xy, wait: bool) -> Plan:
    """A look-ahead planner's ``plan_beat``: :func:`plan_by_decisions` with the rule
    ``decide(carry, beat, t, cand, done, *, params, static, planner_params, wait)``;
    ``fitness`` is the planned beat time (s), ``aux["picks"]`` the picks in order."""
    def rule(carry, beat, t, cand, done):
        return decide(carry, beat, t, cand, done, params=params, static=static, planner_params=planner_params,
                      wait=wait)

    priority, picks, t_end = plan_by_decisions(rule, items_xy, params, t0=t0, robot_xy=robot_xy, wait=wait,
                                               unroll=static.unroll)
    return Plan(priority=priority, fitness=t_end - jnp.asarray(t0, t_end.dtype), aux={"picks": picks})
