"""The GA planner (the paper's GES1 / GES2): init / ask / tell and the planning of one beat.

* **Fitness** is the engine's own beat simulation, nothing else:
  :func:`deltasort_jax.engine.simulate.simulate_beat` with the ``order`` policy and
  ``priority = rank`` (``rank[perm[r]] = r``): at each slot the first item of the
  plan that is still available is picked, with the conveyor moving, interception
  (eq. 9) and lost items included. ``fitness = beat time + miss_penalty_s * misses``
  (minimised), so a plan that loses an item is penalised, never silently accepted.
* **Shape** after evosax: :func:`init` / :func:`ask` / :func:`tell` with explicit keys,
  the static :class:`~deltasort_jax.planners.ga.config.GASizes` and the traced
  :class:`~deltasort_jax.planners.ga.config.GAParams`, and the small :class:`GAState`;
  generations run inside ``lax.scan``; one beat is planned by the pure
  :func:`plan_beat`. :func:`plan` is the same as a
  :class:`deltasort_jax.planners.base.Planner` (priority ranks + aux), through which
  :func:`deltasort_jax.planners.base.plan_run` plans whole layouts.
* **Cost.** ``pop_size + generations * (pop_size - elite)`` beat simulations per beat
  (29 500 at the paper's sizes), each a 60-step scan. For single beats where
  :func:`pointer_form_exact` holds (the paper's scene) a generation's children are
  simulated in the pointer form (:func:`pointer_fitness`: each plan tests only the item
  it points at, O(1) per plan and slot). Otherwise they are
  simulated together as one plan batch of the beat (:func:`population_fitness`:
  ``priority`` (N, P), item-major, so the per-step reductions run across contiguous
  plans and the reachability test is one comparison with the beat's shared deadline
  table); the elites' fitness is carried over, single beats skip the simulator's
  waiting pass (``wait=False``: all items are inside the workspace at the beat's
  start), all random numbers of a generation come from one ``jax.random.bits`` call.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ...engine.simulate import _moves, beat_tables, simulate_beat
from ...model.motion import contraction_slope, move_duration
from ..base import Plan
from .config import GAParams, GASizes
from .operators import CROSSOVER_ROWS, inverse_rows, inversion_rows, ranks_of, swap_mutation, tournament


class GAState(NamedTuple):
    """What the generation ``lax.scan`` carries (P = pop_size, N = items per beat).

    Fields:
        population: (P, N) int32 permutations, sorted by fitness after :func:`tell`.
        fitness: (P,) fitness of ``population`` (s; +inf before evaluation).
        best_member: (N,) int32 best permutation seen so far.
        best_fitness: () its fitness, s.
        generation: () int32 number of :func:`tell` calls so far.
        ranks: (P, N) int32 ``ranks_of`` of each row of ``population`` (the order
            policy's priorities, and PMX's gene positions), kept with the rows.
    """

    population: Any
    fitness: Any
    best_member: Any
    best_fitness: Any
    generation: Any
    ranks: Any


def _below(bits, n):
    """Integers uniform in [0, n) from uint32 bits (modulo bias < n / 2^32)."""
    return (bits % jnp.uint32(n)).astype(jnp.int32)


def _unit(bits):
    """Floats uniform in [0, 1) from uint32 bits (24-bit resolution)."""
    return (bits >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


# ---------------------------------------------------------------------------------
# init / ask / tell (evosax shape)
# ---------------------------------------------------------------------------------
def init(key, n_items: int, config: GASizes, seeds=None, dtype=jnp.float32) -> GAState:
    """Initial state: ``pop_size`` uniform random permutations (argsort of random
    bits), the first rows replaced by ``seeds`` (S, N) if given: permutations of
    ``0 .. N - 1`` (the operators' gathers assume it; :func:`heuristic_seeds` gives
    such), S <= ``pop_size``. Fitness (``dtype``) is +inf until :func:`tell`."""
    bits = jax.random.bits(key, (config.pop_size, n_items), jnp.uint32)
    pop = jnp.argsort(bits, axis=1, stable=True).astype(jnp.int32)
    if seeds is not None:
        if seeds.ndim != 2 or seeds.shape[1] != n_items or seeds.shape[0] > config.pop_size:
            raise ValueError(f"seeds must be (S, {n_items}) permutations with S <= pop_size = {config.pop_size}, "
                             f"got shape {tuple(seeds.shape)}")
        pop = pop.at[: seeds.shape[0]].set(seeds.astype(jnp.int32))
    return GAState(
        population=pop,
        fitness=jnp.full(config.pop_size, jnp.inf, dtype),
        best_member=pop[0],
        best_fitness=jnp.array(jnp.inf, dtype),
        generation=jnp.array(0, jnp.int32),
        ranks=inverse_rows(pop),
    )


def ask(key, state: GAState, config: GASizes, ga_params: GAParams):
    """The next population (P, N): the ``elite`` best of ``state`` (rows 0 .. elite-1,
    unchanged) and ``P - elite`` children.

    Each child: two tournament winners (``tournament_size`` draws each, with
    replacement, the fittest wins), crossover with probability ``crossover_rate``
    (else a copy of the first winner), then a swap with probability ``swap_rate`` and
    an inversion with probability ``inversion_rate`` (the rates of ``ga_params``,
    traced, compared at float32 precision). All random numbers of a generation come
    from one ``jax.random.bits`` call (one PRNG kernel to compile). ``state`` must come
    from :func:`tell` (population sorted by fitness).
    """
    pop, fit = state.population, state.fitness
    npop, n = pop.shape
    n_child, ts = config.pop_size - config.elite, config.tournament_size
    bits = jax.random.bits(key, (n_child, 2 * ts + 9), jnp.uint32)
    winners = tournament(_below(bits[:, : 2 * ts], npop).reshape(n_child, 2, ts), fit)
    p1, p2 = pop[winners[:, 0]], pop[winners[:, 1]]
    pos1 = state.ranks[winners[:, 0]]
    cut = _below(bits[:, 2 * ts: 2 * ts + 6], n)
    u = _unit(bits[:, 2 * ts + 6:])
    rate = lambda r: jnp.asarray(r, u.dtype)
    cross = CROSSOVER_ROWS[config.crossover](p1, p2, cut[:, 0], cut[:, 1], pos1)
    child = jnp.where((u[:, 0] < rate(ga_params.crossover_rate))[:, None], cross, p1)
    swapped = jax.vmap(swap_mutation)(child, cut[:, 2], cut[:, 3])
    child = jnp.where((u[:, 1] < rate(ga_params.swap_rate))[:, None], swapped, child)
    inverted = inversion_rows(child, cut[:, 4], cut[:, 5])
    child = jnp.where((u[:, 2] < rate(ga_params.inversion_rate))[:, None], inverted, child)
    return jnp.concatenate([pop[: config.elite], child], axis=0)


def tell(population, fitness, state: GAState, ranks=None) -> GAState:
    """Take the evaluated population: sort it by fitness (NaN -> +inf, stable) and
    update the best member seen so far. ``ranks`` (P, N): ``ranks_of`` of each row of
    ``population`` if the caller has them (sorted alike), else computed."""
    fitness = jnp.where(jnp.isnan(fitness), jnp.inf, fitness)
    order = jnp.argsort(fitness, stable=True)
    pop, fit = population[order], fitness[order]
    ranks = inverse_rows(pop) if ranks is None else ranks[order]
    better = fit[0] < state.best_fitness
    return GAState(
        population=pop,
        fitness=fit,
        best_member=jnp.where(better, pop[0], state.best_member),
        best_fitness=jnp.where(better, fit[0], state.best_fitness).astype(fit.dtype),
        generation=state.generation + 1,
        ranks=ranks,
    )


# ---------------------------------------------------------------------------------
# fitness and planning of one beat
# ---------------------------------------------------------------------------------
def _fitness(res, ga_params: GAParams):
    """Beat time plus ``miss_penalty_s`` per lost item, of a simulated plan (batch)."""
    dtype = res.beat_time_s.dtype
    return res.beat_time_s + jnp.asarray(ga_params.miss_penalty_s, dtype) * res.misses.astype(dtype)


def plan_fitness(perm, items_xy, params, config: GASizes, ga_params: GAParams, t0=0.0, robot_xy=None,
                 wait: bool = True):
    """Fitness of one plan: the simulated beat time plus ``miss_penalty_s`` per lost item.

    Args:
        perm: (N,) item index per pick rank.
        items_xy: (N, 2) items at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        config: :class:`GASizes` (its ``unroll``).
        ga_params: :class:`GAParams` (its ``miss_penalty_s``).
        t0: () when the beat starts, s.
        robot_xy: (2,) robot position at t0, mm (default ``params.start_xy_mm``).
        wait: static; ``False`` skips the simulator's waiting pass (valid when every
            item is inside the workspace at ``t0``: single beats).
    Returns:
        () fitness in s (the params' float dtype).
    """
    res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=ranks_of(perm),
                        unroll=config.unroll, wait=wait)
    return _fitness(res, ga_params)


def population_fitness(population, items_xy, params, config: GASizes, ga_params: GAParams, t0=0.0,
                       robot_xy=None, wait: bool = True, ranks=None):
    """:func:`plan_fitness` of every plan of a population (P, N) -> (P,).

    With ``config.fitness == "pointer"`` (the default), single beats (``wait`` False)
    where :func:`pointer_form_exact` holds (the paper's scene): :func:`pointer_fitness`,
    O(1) per plan and slot, the same values bit for bit. Otherwise one
    plan-batched simulation of the beat (:func:`deltasort_jax.engine.simulate.simulate_beat`
    with ``priority`` (N, P): the plans share the beat's tables and the per-step
    reductions run across contiguous plans). The same numbers as ``vmap(plan_fitness)``,
    up to the rounding of the reachability test (:class:`deltasort_jax.engine.simulate.BeatTables`)
    and, in float32, of XLA's fused multiply-adds (1-2 ulp of the beat time, tested).
    ``ranks`` (P, N): ``ranks_of`` of each row if the caller has them (else computed).
    """
    def full(population):
        priority = (inverse_rows(population) if ranks is None else ranks).T  # (N, P): item-major
        res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=priority,
                            unroll=config.unroll, wait=wait)
        return _fitness(res, ga_params)

    if wait or config.fitness == "full":
        return full(population)
    # single beats: the pointer form where it is exact (a condition on the parameters
    # only, so a real branch when they are shared by the beats of a batch)
    return jax.lax.cond(pointer_form_exact(params, robot_xy),
                        lambda pop: pointer_fitness(pop, items_xy, params, ga_params, t0, robot_xy), full,
                        population)


def pointer_form_exact(params, robot_xy=None, margin_s: float = 1e-3):
    """Whether :func:`pointer_fitness` equals the full simulation for these parameters
    (a traced () bool; it depends on the parameters and the start point only).

    The ``order`` policy picks the first item of the plan that is neither placed nor
    lost; the engine marks an item lost at the first slot where the decision time is
    past its deadline from where the robot stands (``t >= deadline[src, j]``,
    :func:`deltasort_jax.model.motion.meet_deadline`). The pointer form tests only the
    item the plan points at, when it points at it. The two agree if an item that missed
    its deadline at an earlier slot ``a`` also misses it at the later slot ``b``: the
    deadlines differ by at most ``L |P_a - P_b|`` (``L``:
    :func:`deltasort_jax.model.motion.contraction_slope`, ``|dT(S(d))/dd| <= L``), and the
    clock advanced by at least ``(b - a) dt_min``, ``dt_min`` = both dwells and two
    moves of zero length; so ``L |P_a - P_b| + margin_s <= (b - a) dt_min`` for every
    pair of places the robot leaves from suffices (``margin_s`` covers the rounding of
    the float32 deadlines, ~1e-5 s). The paper's scene passes with 0.23 s to spare.
    The condition is sufficient, not necessary: where it fails (no dwells, a 1 mm
    bow) the two forms still agreed on 6,000 random plans (float64, 7-300 mm/s), as
    they would if the move time is subadditive along the robot's path; without a
    proof of that, :func:`population_fitness` falls back to the full simulation there.
    """
    dtype = params.belt_speed_mm_s.dtype
    start = params.start_xy_mm if robot_xy is None else robot_xy
    src = jnp.concatenate([jnp.asarray(start, dtype)[None, :], params.slots_mm[:-1].astype(dtype)])
    gap = jnp.sqrt(jnp.sum((src[:, None, :] - src[None, :, :]) ** 2, axis=-1))
    steps = jnp.abs(jnp.arange(src.shape[0])[:, None] - jnp.arange(src.shape[0])[None, :]).astype(dtype)
    lip = contraction_slope(params.v_max_mm_s, params.a_max_mm_s2, params.h_mm)
    dt_min = params.pick_dwell_s + params.place_dwell_s + 2.0 * move_duration(jnp.zeros((), dtype), params)
    ok = (lip * gap + margin_s <= steps * dt_min) | (steps == 0)
    return jnp.all(ok)


def pointer_fitness(population, items_xy, params, ga_params: GAParams, t0=0.0, robot_xy=None):
    """:func:`population_fitness` of a single beat (every item inside the workspace at
    ``t0``, no waiting) in O(1) per plan and slot instead of a pass over the items.

    Each plan keeps a pointer to its next rank: at slot ``i`` the pointed-at item is
    taken if the clock is before its deadline from where the robot stands (row ``i`` of
    :func:`deltasort_jax.engine.simulate.beat_tables`' deadline table, as the engine's
    plan batch), else it is lost and the pointer moves on (a short ``while_loop``);
    then eq. 9 (:func:`deltasort_jax.model.motion.intercept_time`, its fixed steps
    unrolled as in the engine: they cost less than the ``early_exit`` loop's
    iterations, 29 vs 42 ms per beat, and give the same values, since a step from a
    fixed point returns it), the dwells and the move to the slot, in the engine's
    operations and order. Valid where :func:`pointer_form_exact` holds
    (:func:`population_fitness` checks it and falls back to the full simulation);
    equal to it bit for bit there (tested).

    Args:
        population: (P, N) int32 permutations.
        items_xy: (N, 2) items at t = 0 of the run's clock, mm.
        params: unbatched :class:`deltasort_jax.model.scene.Params`.
        ga_params: :class:`GAParams` (its ``miss_penalty_s``).
        t0: () when the beat starts, s.
        robot_xy: (2,) robot position at t0 (default ``params.start_xy_mm``).
    Returns:
        (P,) fitness, s.
    """
    dtype = params.belt_speed_mm_s.dtype
    items_xy = jnp.asarray(items_xy, dtype)
    npl, n = population.shape
    x0, y0 = items_xy[:, 0], items_xy[:, 1]
    robot = jnp.asarray(params.start_xy_mm if robot_xy is None else robot_xy, dtype)
    deadline = beat_tables(x0, y0, params, robot).deadline  # (M + 1, N): row i for slot i (M slots)
    sources = jnp.concatenate([robot[None, :], params.slots_mm[:-1].astype(dtype)])
    t0 = jnp.asarray(t0, dtype)
    flat = population.reshape(-1)
    row0 = jnp.arange(npl, dtype=jnp.int32) * n

    def step(carry, xs):
        t, ptr, filled = carry
        slot_xy, src_xy, drow = xs

        def look(p):  # the pointed-at item, and whether it is lost (cannot be met any more)
            j = flat[row0 + jnp.minimum(p, n - 1)]
            return j, (p < n) & ~(t < drow[j])

        def skip(state):
            p, _, lost = state
            p = p + lost
            return (p, *look(p))

        ptr, j, _ = jax.lax.while_loop(lambda state: jnp.any(state[2]), skip, (ptr, *look(ptr)))
        has = ptr < n
        # the engine's own two moves (the same expressions, so the same float32
        # rounding as the full simulation: written out by hand, XLA fused the pick
        # point into the distance and 5 % of plans ended 1-2 ulp apart)
        _, _, _, _, t_place = _moves(src_xy[:, None], x0[j], y0[j], t, slot_xy[:, None], params)
        t_free = t_place + params.place_dwell_s
        return (jnp.where(has, t_free, t), ptr + has, filled + has.astype(jnp.int32)), None

    init = (jnp.full(npl, t0, dtype), jnp.zeros(npl, jnp.int32), jnp.zeros(npl, jnp.int32))
    (t, _, filled), _ = jax.lax.scan(step, init, (params.slots_mm.astype(dtype), sources, deadline[:-1]))
    misses = (n - filled).astype(dtype)
    return (t - t0) + jnp.asarray(ga_params.miss_penalty_s, dtype) * misses


def heuristic_seeds(items_xy, params, t0=0.0, robot_xy=None, wait: bool = True):
    """(2, N) seed plans: the FS order (identity: items are numbered by x ascending)
    and the greedy (eq. 11) pick sequence, its lost items appended by index."""
    n = items_xy.shape[0]
    res = simulate_beat(items_xy, params, "greedy", t0, robot_xy, wait=wait)
    item = res.events.item  # (M,) per slot, -1 where the slot stayed empty
    m = item.shape[0]  # M slots (may differ from the N items)
    rank = jnp.arange(m, m + n)  # items never picked go after all picked ones
    rank = rank.at[jnp.where(item >= 0, item, n)].set(jnp.arange(m), mode="drop")
    return jnp.stack([jnp.arange(n), jnp.argsort(rank)]).astype(jnp.int32)


def plan_beat(key, items_xy, params, config: GASizes, ga_params: GAParams, t0=0.0, robot_xy=None,
              wait: bool = True):
    """Plan one beat with the GA. Pure; ``config`` static, ``ga_params`` traced; vmap it
    over beats / keys (or over ``ga_params``).

    Args:
        key: PRNG key.
        items_xy: (N, 2) item positions at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        config: :class:`GASizes` (a :class:`GAConfig` also works: only its sizes are read).
        ga_params: :class:`GAParams` (rates and miss penalty).
        t0: () when the beat starts, s.
        robot_xy: (2,) robot position at t0, mm (default ``params.start_xy_mm``).
        wait: static; ``False`` when every item is inside the workspace at ``t0`` (single
            beats): the simulator then skips its waiting pass (faster, same result).
    Returns:
        perm (N,) int32 item index per pick rank, best_fitness () s, and
        history (generations,) best-so-far fitness after each generation, s.
    """
    n = items_xy.shape[0]
    keys = jax.random.split(key, config.generations + 1)  # [init, generation 1 .. G]
    fitness_of = lambda pop, ranks: population_fitness(pop, items_xy, params, config, ga_params, t0, robot_xy,
                                                       wait, ranks)
    seeds = heuristic_seeds(items_xy, params, t0, robot_xy, wait) if config.seed_heuristics else None
    state = init(keys[0], n, config, seeds, params.belt_speed_mm_s.dtype)
    state = tell(state.population, fitness_of(state.population, state.ranks), state, state.ranks)
    elite = config.elite

    def generation(state, k):
        pop = ask(k, state, config, ga_params)
        # the elites are unchanged: carry their fitness and ranks, evaluate the children
        # only; their ranks serve the fitness and the next generation's PMX alike
        child_ranks = inverse_rows(pop[elite:])
        fit = jnp.concatenate([state.fitness[:elite], fitness_of(pop[elite:], child_ranks)])
        state = tell(pop, fit, state, jnp.concatenate([state.ranks[:elite], child_ranks]))
        return state, state.best_fitness

    state, history = jax.lax.scan(generation, state, keys[1:])
    return state.best_member, state.best_fitness, history


def plan(key, items_xy, params, config: GASizes, ga_params: GAParams, *, t0=0.0, robot_xy=None,
         wait: bool = True) -> Plan:
    """:func:`plan_beat` in the :class:`deltasort_jax.planners.base.Planner` form.

    Returns:
        :class:`~deltasort_jax.planners.base.Plan`: ``priority`` (N,) int32 rank of each
        item, ``fitness`` () s, ``aux`` ``{"perm": (N,) int32, "history": (generations,) s}``.
    """
    perm, fitness, history = plan_beat(key, items_xy, params, config, ga_params, t0, robot_xy, wait)
    return Plan(ranks_of(perm), fitness, {"perm": perm, "history": history})
