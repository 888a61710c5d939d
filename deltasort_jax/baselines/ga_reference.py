"""A straightforward NumPy/Python genetic algorithm, the baseline of :func:`deltasort_jax.studies.bench.bench_ga`.

Same encoding, operators, sizes and fitness as :mod:`deltasort_jax.planners.ga` (tournament
selection, OX1 or PMX crossover, swap and inversion mutation, elitism, fitness =
beat time + ``miss_penalty_s`` per lost item, the elites' fitness carried over),
written the way one would write it without JAX: a Python loop over generations and
children, each child's fitness by a NumPy simulation of the beat (a Python loop over
the slots, NumPy vectors over the items), float64. Random numbers come from
``numpy.random.Generator``, so the runs differ from the JAX GA's draw by draw but
not in distribution.

The beat simulator here is a NumPy port of :func:`deltasort_jax.engine.simulate.beat_step`
(same step semantics, same closed-form reachability test, same Newton solution of
eq. 9, all from the baselines' :mod:`.physics`); the tests check that both give the
same beat times. ``vectorized=True``
evaluates the whole population at once instead ((P, N) arrays per slot), the faster
NumPy formulation, reported beside the straightforward one.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from ..planners.ga.config import GAConfig, check_config
from .physics import (
    MoveLaw,
    bow_length,
    cross_time,
    entry_time,
    intercept_time,
    intercept_time_scalar,
    move_duration,
    move_duration_scalar,
    reachable,
    risk_f,
)


class NpParams(NamedTuple):
    """Scalars as Python floats, slots (N, 2) and start (2,) as float64 arrays."""

    v: float
    lam: float
    a_max: float
    v_max: float
    h: float
    r: float
    pick_dwell: float
    place_dwell: float
    x_min: float
    x_max: float
    f_unit: float
    f_offset: float
    start_xy: np.ndarray
    slots: np.ndarray

    @classmethod
    def of(cls, params) -> NpParams:
        """From a :class:`deltasort_jax.model.scene.Params` (unbatched)."""
        f = lambda a: float(np.asarray(a, dtype=np.float64))
        return cls(
            f(params.belt_speed_mm_s), f(params.lam), f(params.a_max_mm_s2), f(params.v_max_mm_s),
            f(params.h_mm), f(params.corner_radius_mm), f(params.pick_dwell_s), f(params.place_dwell_s),
            f(params.x_min_mm), f(params.x_max_mm), f(params.f_unit_mm), f(params.f_offset),
            np.asarray(params.start_xy_mm, dtype=np.float64),
            np.asarray(params.slots_mm, dtype=np.float64),
        )

    @property
    def law(self) -> MoveLaw:
        """h, R, v_max, a_max of every move."""
        return MoveLaw(self.h, self.r, self.v_max, self.a_max)


# ---------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------
def _policy_cost(policy, x, y, rx, ry, sx, sy, priority, p: NpParams):
    if policy == "order":
        return priority.astype(np.float64)
    if policy == "fs":
        return x
    s = bow_length(np.sqrt((x - rx) ** 2 + (y - ry) ** 2), p.h, p.r) + bow_length(
        np.sqrt((x - sx) ** 2 + (y - sy) ** 2), p.h, p.r)
    if policy == "greedy":  # eq. 11 with f of eq. 12
        s = s - p.lam * risk_f(x, p.x_min, p.f_unit, p.f_offset)
    return s


# ---------------------------------------------------------------------------------
# one beat, one plan: Python loop over slots, NumPy over items
# ---------------------------------------------------------------------------------
def simulate_beat_np(items_xy, p: NpParams, policy="order", priority=None, t0=0.0, robot_xy=None):
    """Simulate one beat (the engine's step semantics; see :mod:`deltasort_jax.engine.simulate`).

    Args:
        items_xy: (N, 2) items at t = 0, mm.
        p: :class:`NpParams`.
        policy: ``order``, ``fs``, ``greedy_nc`` or ``greedy``.
        priority: (N,) rank of each item (``order``).
    Returns:
        (beat_time_s, misses, items (N,) per slot (-1 = empty), t_end_s, robot_xy (2,)).
    """
    x0, y0 = items_xy[:, 0], items_xy[:, 1]
    n = x0.shape[0]
    v = p.v
    law = p.law
    cross = cross_time(x0, v, p.x_min)
    entry = entry_time(x0, v, p.x_max)
    taken = np.zeros(n, bool)
    lost = np.zeros(n, bool)
    lost_t = np.full(n, np.inf)
    picked = np.full(n, -1)
    t = float(t0)
    rx, ry = (p.start_xy if robot_xy is None else np.asarray(robot_xy, dtype=np.float64)).tolist()
    slots = p.slots.tolist()

    def candidates(t):
        x = x0 - v * t
        pending = ~(taken | lost)
        ok = reachable(rx, ry, x, y0, v, p.x_min, law)
        newly_lost = pending & ~ok
        lost_t[newly_lost] = np.minimum(cross[newly_lost], t)
        lost[newly_lost] = True
        return x, pending & ok & ((x <= p.x_max) | (t >= entry))

    for i in range(n):
        x, cand = candidates(t)
        if not cand.any():
            pending = ~(taken | lost)
            if not pending.any() or not np.isfinite(entry[pending].min()):
                continue  # the slot stays empty
            t = max(t, float(entry[pending].min()))  # wait for the next item to enter
            x, cand = candidates(t)
            if not cand.any():
                continue
        sx, sy = slots[i]
        cost = np.where(cand, _policy_cost(policy, x, y0, rx, ry, sx, sy, priority, p), np.inf)
        j = int(np.argmin(cost))
        xj, yj = float(x[j]), float(y0[j])
        tau = intercept_time_scalar(rx, ry, xj, yj, v, law)
        d2 = math.hypot(sx - (xj - v * tau), sy - yj)
        t = t + tau + p.pick_dwell + move_duration_scalar(d2, law) + p.place_dwell
        rx, ry = sx, sy
        taken[j] = True
        picked[i] = j
    lost |= ~(taken | lost)  # still pending at the end: lost at the end of the beat
    return t - t0, int(lost.sum()), picked, t, np.array([rx, ry])


def simulate_population_np(items_xy, p: NpParams, priorities, t0=0.0, robot_xy=None):
    """The ``order`` policy for P plans at once ((P, N) arrays per slot).

    Returns:
        (beat_time_s (P,), misses (P,)).
    """
    x0, y0 = items_xy[:, 0], items_xy[:, 1]
    npop, n = priorities.shape
    v = p.v
    law = p.law
    entry = entry_time(x0, v, p.x_max)
    taken = np.zeros((npop, n), bool)
    lost = np.zeros((npop, n), bool)
    t = np.full(npop, float(t0))
    start = p.start_xy if robot_xy is None else np.asarray(robot_xy, dtype=np.float64)
    rx, ry = np.full(npop, start[0]), np.full(npop, start[1])
    rows = np.arange(npop)
    prio = priorities.astype(np.float64)

    def candidates(t):
        x = x0[None, :] - v * t[:, None]
        ok = reachable(rx[:, None], ry[:, None], x, y0[None, :], v, p.x_min, law)
        lost[:] |= ~(taken | lost) & ~ok
        return x, ~(taken | lost) & ok & ((x <= p.x_max) | (t[:, None] >= entry[None, :]))

    for i in range(n):
        x, cand = candidates(t)
        pending = ~(taken | lost)
        first = np.where(pending, entry[None, :], np.inf).min(axis=1)
        wait = ~cand.any(axis=1) & pending.any(axis=1) & np.isfinite(first)
        if wait.any():
            t = np.where(wait, np.maximum(t, first), t)
            x2, cand2 = candidates(t)
            x, cand = np.where(wait[:, None], x2, x), np.where(wait[:, None], cand2, cand)
        has = cand.any(axis=1)
        j = np.argmin(np.where(cand, prio, np.inf), axis=1)
        xj, yj = x[rows, j], y0[j]
        tau = intercept_time(rx, ry, xj, yj, v, law)
        sx, sy = p.slots[i]
        d2 = np.sqrt((sx - (xj - v * tau)) ** 2 + (sy - yj) ** 2)
        t_free = t + tau + p.pick_dwell + move_duration(d2, law) + p.place_dwell
        t = np.where(has, t_free, t)
        rx, ry = np.where(has, sx, rx), np.where(has, sy, ry)
        taken[rows[has], j[has]] = True
    return t - t0, (~taken).sum(axis=1)


# ---------------------------------------------------------------------------------
# operators (one individual, plain Python / NumPy)
# ---------------------------------------------------------------------------------
def _cuts(rng, n):
    a, b = rng.integers(0, n, 2)
    return (int(a), int(b)) if a <= b else (int(b), int(a))


def ox1(rng, p1, p2, cuts=None):
    """Order crossover (OX1): keep p1[a..b], fill from b + 1 with p2's order."""
    n = len(p1)
    a, b = _cuts(rng, n) if cuts is None else cuts
    child = np.empty(n, dtype=p1.dtype)
    child[a:b + 1] = p1[a:b + 1]
    kept = set(p1[a:b + 1].tolist())
    fill = [g for g in np.roll(p2, -(b + 1)).tolist() if g not in kept]
    for k, g in enumerate(fill):
        child[(b + 1 + k) % n] = g
    return child


def pmx(rng, p1, p2, cuts=None):
    """Partially mapped crossover (PMX): keep p1[a..b], map p2's other genes."""
    n = len(p1)
    a, b = _cuts(rng, n) if cuts is None else cuts
    child = p2.copy()
    child[a:b + 1] = p1[a:b + 1]
    seg = set(p1[a:b + 1].tolist())
    pos1 = {g: i for i, g in enumerate(p1.tolist())}
    for i in list(range(a)) + list(range(b + 1, n)):
        g = int(p2[i])
        while g in seg:
            g = int(p2[pos1[g]])
        child[i] = g
    return child


def swap_mutation(rng, perm):
    i, j = rng.integers(0, len(perm), 2)
    perm = perm.copy()
    perm[i], perm[j] = perm[j], perm[i]
    return perm


def inversion_mutation(rng, perm, cuts=None):
    a, b = _cuts(rng, len(perm)) if cuts is None else cuts
    perm = perm.copy()
    perm[a:b + 1] = perm[a:b + 1][::-1]
    return perm


CROSSOVER_FNS = {"ox1": ox1, "pmx": pmx}


def ranks_of(perm):
    rank = np.empty(len(perm), dtype=np.int64)
    rank[perm] = np.arange(len(perm))
    return rank


# ---------------------------------------------------------------------------------
# the GA
# ---------------------------------------------------------------------------------
def plan_beat(seed, items_xy, params, config: GAConfig | None = None, t0=0.0, robot_xy=None,
              vectorized: bool = False):
    """Plan one beat with the NumPy GA.

    Args:
        seed: int or ``numpy.random.Generator``.
        items_xy: (N, 2) items at t = 0, mm.
        params: :class:`deltasort_jax.model.scene.Params` or :class:`NpParams`.
        config: :class:`deltasort_jax.planners.ga.config.GAConfig` (the same fields as the JAX GA; None = defaults).
        vectorized: evaluate each generation's children in one NumPy call
            (:func:`simulate_population_np`) instead of one simulation per child.
    Returns:
        perm (N,) item per pick rank, best_fitness (s), history (generations,) best so far.
    """
    config = check_config(config)
    rng = np.random.default_rng(seed)
    p = params if isinstance(params, NpParams) else NpParams.of(params)
    items = np.asarray(items_xy, dtype=np.float64)
    n = items.shape[0]
    pen = config.miss_penalty_s

    def fitness(pop):
        if vectorized:
            bt, miss = simulate_population_np(items, p, np.stack([ranks_of(q) for q in pop]), t0, robot_xy)
            return bt + pen * miss
        out = np.empty(len(pop))
        for k, perm in enumerate(pop):
            bt, miss, *_ = simulate_beat_np(items, p, "order", ranks_of(perm), t0, robot_xy)
            out[k] = bt + pen * miss
        return out

    pop = [rng.permutation(n) for _ in range(config.pop_size)]
    if config.seed_heuristics:
        picked = simulate_beat_np(items, p, "greedy", None, t0, robot_xy)[2]
        order = [int(j) for j in picked if j >= 0]
        greedy = order + [j for j in range(n) if j not in set(order)]
        pop[0], pop[1] = np.arange(n), np.asarray(greedy)
    fit = fitness(pop)
    idx = np.argsort(fit, kind="stable")
    pop, fit = [pop[k] for k in idx], fit[idx]
    best, best_fit = pop[0].copy(), float(fit[0])
    cross = CROSSOVER_FNS[config.crossover]
    history = np.empty(config.generations)
    for g in range(config.generations):
        children = []
        for _ in range(config.pop_size - config.elite):
            w1, w2 = (min(rng.integers(0, config.pop_size, config.tournament_size), key=lambda k: fit[k])
                      for _ in range(2))
            child = cross(rng, pop[w1], pop[w2]) if rng.random() < config.crossover_rate else pop[w1].copy()
            if rng.random() < config.swap_rate:
                child = swap_mutation(rng, child)
            if rng.random() < config.inversion_rate:
                child = inversion_mutation(rng, child)
            children.append(child)
        new_pop = pop[: config.elite] + children
        new_fit = np.concatenate([fit[: config.elite], fitness(children)])  # elites carried over
        idx = np.argsort(new_fit, kind="stable")
        pop, fit = [new_pop[k] for k in idx], new_fit[idx]
        if fit[0] < best_fit:
            best, best_fit = pop[0].copy(), float(fit[0])
        history[g] = best_fit
    return best, best_fit, history


def plan_beats(seed, layout_xy, params, config: GAConfig | None = None, vectorized: bool = False):
    """Plan K independent single beats (each from t = 0 at the start point).

    Returns:
        dict with ``perm`` (K, N), ``fitness`` (K,), ``beat_time_s`` (K,), ``misses`` (K,),
        ``history`` (K, generations); beat ``k`` uses ``default_rng([seed, k])``.
    """
    p = NpParams.of(params)
    layout = np.asarray(layout_xy, dtype=np.float64)
    out: dict[str, Any] = {k: [] for k in ("perm", "fitness", "beat_time_s", "misses", "history")}
    for k, items in enumerate(layout):
        perm, fit, hist = plan_beat(np.random.default_rng([seed, k]), items, p, config,
                                    vectorized=vectorized)
        bt, miss, *_ = simulate_beat_np(items, p, "order", ranks_of(perm))
        for name, val in zip(out, (perm, fit, bt, miss, hist), strict=True):
            out[name].append(val)
    return {k: np.asarray(v) for k, v in out.items()}
