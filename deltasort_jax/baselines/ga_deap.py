"""The GA a careful programmer writes with DEAP and NumPy: the fast baseline of
:func:`deltasort_jax.studies.bench.bench_ga`.

Same encoding, sizes and operators as :mod:`deltasort_jax.planners.ga` (population,
generations, tournament selection with replacement, PMX or OX1 crossover with
probability ``crossover_rate``, else a copy of the first winner, one swap with
probability ``swap_rate``, one segment reversed with probability ``inversion_rate``,
``elite`` best kept with their fitness carried over), written with DEAP's toolbox:
``deap.tools.selTournament``, ``deap.tools.cxPartialyMatched`` / ``cxOrdered`` (the
first child), and the swap and inversion mutations as two small registered functions
(DEAP has neither). DEAP draws from Python's :mod:`random`, seeded from ``seed`` (its
state is restored afterwards).

The fitness of a generation is one NumPy simulation of all its children at once
(:func:`plans_fitness_numpy`), the cheapest exact form: with the ``order`` policy the
item picked at a slot is the first of the plan that is neither placed nor lost, so each
plan keeps a pointer into its permutation and only the pointed-at items and the few
items near ``x_min`` (:func:`.numpy_batch.certainly_reachable_x`) are looked at; the
robot stands at the same place in every plan (:mod:`.numpy_batch`'s argument), and eq.
9 runs on the (P,) picked items. Single beats only (every item inside the workspace at
t = 0, the robot at ``start_xy_mm``).

``deap`` is an optional dependency (the ``test`` extra): without it
:data:`DEAP_MISSING` says why and :func:`plan_beats` raises ``ImportError``.
"""

from __future__ import annotations

import random
from typing import Any

import numpy as np

from ..planners.ga.config import GAConfig, check_config
from .numpy_batch import certainly_reachable_x, intercept_from, scalars_of
from .physics import MoveLaw, move_duration, reachable

try:  # optional dependency (the test/bench extra); the bench reports its absence
    from deap import base, creator, tools

    DEAP_MISSING = ""
except ImportError as exc:  # pragma: no cover - deap is installed with the test extra
    base = creator = tools = None
    DEAP_MISSING = f"deap is not installed ({exc}); pip install deap"

_FITNESS, _INDIVIDUAL = "DeltaSortFitnessMin", "DeltaSortPlan"


def plans_fitness_numpy(perms: np.ndarray, items_xy: np.ndarray, params: Any, miss_penalty_s: float = 100.0,
                        dtype=np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Simulate P plans of one single beat with the ``order`` policy, all at once.

    Args:
        perms: (P, N) int permutations (``perms[p, r]`` = item picked at rank r).
        items_xy: (N, 2) items at t = 0, mm, every x in (x_min, x_max].
        params: unbatched :class:`deltasort_jax.model.scene.Params` (``slots_mm`` (N, 2)).
        miss_penalty_s: seconds per lost item added to the fitness.
        dtype: float type of the simulation.
    Returns:
        fitness (P,) s (beat time + penalty x misses), beat_time_s (P,), misses (P,) int.
    """
    perms = np.asarray(perms)
    items = np.asarray(items_xy, dtype=dtype)
    npl, n = perms.shape
    if items.shape != (n, 2):
        raise ValueError(f"items_xy must have shape ({n}, 2) for plans of {n} items, got {items.shape}")
    c = scalars_of(params, dtype)
    v, x_min = c["belt_speed_mm_s"], c["x_min_mm"]
    if items[:, 0].max() > c["x_max_mm"] or items[:, 0].min() <= x_min:
        raise ValueError(f"items_xy x must lie in (x_min_mm, x_max_mm] = ({x_min}, {c['x_max_mm']}] "
                         f"(single beats)")
    law = MoveLaw(*(np.asarray(c[k], dtype) for k in ("h_mm", "corner_radius_mm", "v_max_mm_s", "a_max_mm_s2")))
    slots = np.asarray(params.slots_mm, dtype=dtype).tolist()
    sources = [[float(a) for a in np.asarray(params.start_xy_mm, dtype)]] + slots[:-1]
    x0, y0 = items[:, 0], items[:, 1]
    near_x = certainly_reachable_x(c, sources, float(y0.min()), float(y0.max()))
    rows = np.arange(npl)
    done = np.zeros((npl, n), bool)  # placed or lost
    ptr = np.zeros(npl, np.intp)  # rank of the plan's next item
    t = np.zeros(npl, dtype)
    filled = np.zeros(npl, np.int64)
    dwell = c["pick_dwell_s"] + c["place_dwell_s"]
    for i in range(n):
        px, py = sources[i]
        sx, sy = slots[i]
        # items near x_min that cannot be met any more are lost (the rest certainly can be)
        pr, pc = np.nonzero((x0 < near_x + v * t[:, None]) & ~done)  # (P, N): x0 - v t < near_x
        if pr.size:
            ok = reachable(px, py, x0[pc] - v * t[pr], y0[pc], v, x_min, law)
            done[pr[~ok], pc[~ok]] = True
        # the plan's first item neither placed nor lost
        while True:
            cur = perms[rows, np.minimum(ptr, n - 1)]
            skip = (ptr < n) & done[rows, cur]
            if not skip.any():
                break
            ptr += skip
        has = ptr < n
        j = perms[rows, np.minimum(ptr, n - 1)]
        ax = x0[j] - v * t
        ay = y0[j]
        tau = intercept_from(px, py, ax, ay, c, dtype)
        dx, dy = sx - (ax - v * tau), sy - ay
        t_free = t + tau + move_duration(np.sqrt(dx * dx + dy * dy), law) + dwell
        np.copyto(t, t_free, where=has, casting="same_kind")
        done[rows[has], j[has]] = True
        ptr += has
        filled += has
    misses = n - filled
    return t + miss_penalty_s * misses, t, misses


def _swap(rng: random.Random, ind):
    """One swap of two positions drawn uniformly (a no-op if equal), in place."""
    i, j = rng.randrange(len(ind)), rng.randrange(len(ind))
    ind[i], ind[j] = ind[j], ind[i]
    return ind


def _invert(rng: random.Random, ind):
    """The segment between two positions drawn uniformly reversed, in place."""
    a, b = sorted((rng.randrange(len(ind)), rng.randrange(len(ind))))
    ind[a:b + 1] = ind[a:b + 1][::-1]
    return ind


def _toolbox(config: GAConfig, rng: random.Random):
    if tools is None:
        raise ImportError(DEAP_MISSING)
    if not hasattr(creator, _FITNESS):
        creator.create(_FITNESS, base.Fitness, weights=(-1.0,))
        creator.create(_INDIVIDUAL, list, fitness=getattr(creator, _FITNESS))
    tb = base.Toolbox()
    tb.register("select", tools.selTournament, tournsize=config.tournament_size)
    tb.register("mate", tools.cxPartialyMatched if config.crossover == "pmx" else tools.cxOrdered)
    tb.register("swap", _swap, rng)
    tb.register("invert", _invert, rng)
    return tb


def plan_beat(seed: int, items_xy, params, config: GAConfig | None = None, dtype=np.float64):
    """Plan one single beat with the DEAP GA.

    Args:
        seed: int seed of Python's :mod:`random` for this beat (DEAP's operators) .
        items_xy: (N, 2) items at t = 0, mm.
        params: unbatched :class:`deltasort_jax.model.scene.Params`.
        config: :class:`deltasort_jax.planners.ga.config.GAConfig` (None: the paper's sizes).
        dtype: float type of the fitness simulation.
    Returns:
        perm (N,) int item per pick rank, best_fitness (s), history (generations,) best so far.
    """
    config = check_config(config)
    items = np.asarray(items_xy, dtype=dtype)
    n = items.shape[0]
    pen = float(config.miss_penalty_s)
    saved = random.getstate()
    try:
        random.seed(seed)  # DEAP's tools draw from the module-level generator
        rng = random.Random(seed + 1)
        tb = _toolbox(config, rng)
        ind_cls = getattr(creator, _INDIVIDUAL)

        def evaluate(inds):
            fit, _, _ = plans_fitness_numpy(np.asarray(inds, dtype=np.intp), items, params, pen, dtype)
            for ind, f in zip(inds, fit.tolist(), strict=True):
                ind.fitness.values = (f,)

        pop = [ind_cls(random.sample(range(n), n)) for _ in range(config.pop_size)]
        evaluate(pop)
        pop.sort(key=lambda ind: ind.fitness.values[0])  # stable, as the JAX GA's tell
        history = np.empty(config.generations)
        best = ind_cls(pop[0])
        best.fitness.values = pop[0].fitness.values
        for g in range(config.generations):
            children = []
            for _ in range(config.pop_size - config.elite):
                w1, w2 = tb.select(pop, 2)
                child = ind_cls(w1)  # a list copy with a fresh fitness (clone's deepcopy costs 4x more)
                if random.random() < config.crossover_rate:
                    child, _ = tb.mate(child, ind_cls(w2))
                if random.random() < config.swap_rate:
                    tb.swap(child)
                if random.random() < config.inversion_rate:
                    tb.invert(child)
                children.append(child)
            evaluate(children)
            pop = sorted(pop[: config.elite] + children, key=lambda ind: ind.fitness.values[0])
            if pop[0].fitness.values[0] < best.fitness.values[0]:
                best = ind_cls(pop[0])
                best.fitness.values = pop[0].fitness.values
            history[g] = best.fitness.values[0]
    finally:
        random.setstate(saved)
    return np.asarray(best, dtype=np.int64), float(best.fitness.values[0]), history


def plan_beats(seed: int, layout_xy, params, config: GAConfig | None = None, dtype=np.float64) -> dict:
    """Plan K independent single beats with :func:`plan_beat` (beat k seeded ``seed * 1_000_003 + k``).

    Returns:
        dict with ``perm`` (K, N), ``fitness`` (K,), ``beat_time_s`` (K,), ``misses`` (K,),
        ``history`` (K, generations).
    """
    layout = np.asarray(layout_xy, dtype=dtype)
    out: dict[str, list] = {k: [] for k in ("perm", "fitness", "beat_time_s", "misses", "history")}
    for k, items in enumerate(layout):
        perm, fit, hist = plan_beat(int(seed) * 1_000_003 + k, items, params, config, dtype)
        _, bt, miss = plans_fitness_numpy(perm[None], items, params, 0.0, dtype)
        for name, val in zip(out, (perm, fit, bt[0], miss[0], hist), strict=True):
            out[name].append(val)
    return {k: np.asarray(v) for k, v in out.items()}
