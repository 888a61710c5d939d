"""Genetic-algorithm planner (the paper's GES1 / GES2), vectorised over beats.

The paper's third strategy family plans the whole pick order of a beat with a
genetic algorithm (population 100, 300 iterations, "Numerical examples") and then
executes it. Here:

* **Encoding.** An individual is a permutation ``perm`` (N,) of the beat's items:
  ``perm[r]`` is the item to pick at rank ``r``. Slots are filled in the fixed
  placement order (``params.slots_mm``, Fig. 5), so the permutation is the plan.
* **Fitness** is the engine's own beat simulation, nothing else:
  :func:`deltasort_jax.engine.simulate.simulate_beat` with the ``order`` policy and
  ``priority = rank`` (``rank[perm[r]] = r``): at each slot the first item of the
  plan that is still available is picked, with the conveyor moving, interception
  (eq. 9) and lost items included. ``fitness = beat time + miss_penalty_s * misses``
  (minimised), so a plan that loses an item is penalised, never silently accepted.
* **Operators** (the paper does not name its operators; MODEL.md, "open"):
  tournament selection, order crossover (OX1, Davis) or partially mapped crossover
  (PMX, Goldberg-Lingle), swap and inversion mutation, elitism. All rates and sizes
  are fields of the frozen, hashable :class:`GAConfig` (static for ``jit``).
* **Shape** after evosax: :func:`init` / :func:`ask` / :func:`tell` with explicit keys
  and the small :class:`GAState`; generations run inside ``lax.scan``; one beat is
  planned by the pure :func:`plan_beat`, which is ``vmap``-ped over beats (and keys)
  in chunks of ``config.beat_batch`` beats by :func:`deltasort_jax.runtime.parallel.batch_apply`
  (one compiled program whatever the number of beats, sharded over all JAX devices:
  on a CPU expose the cores with ``jax_num_cpu_devices`` / ``deltasort --devices N``).
* **Cost.** ``pop_size + generations * (pop_size - elite)`` beat simulations per beat
  (29 500 at the paper's sizes), each a 60-step scan. A generation's children are
  simulated together as one plan batch of the beat (:func:`population_fitness`:
  ``priority`` (N, P), item-major, so the per-step reductions run across contiguous
  plans and the reachability test is one comparison with the beat's shared deadline
  table); the elites' fitness is carried over, single beats skip the simulator's
  waiting pass (``wait=False``: all items are inside the workspace at the beat's
  start), all random numbers of a generation come from one ``jax.random.bits`` call.

Entry points: :func:`plan_run` (a layout, ``single`` or ``continuous`` mode) and
:func:`bench_ga` (beats planned per second, beside the NumPy GA of
:mod:`deltasort_jax.baselines.ga_reference`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.simulate import MODES, simulate_beat

CROSSOVERS = ("ox1", "pmx")


# ---------------------------------------------------------------------------------
# configuration (static) and state (traced)
# ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GAConfig:
    """Sizes and rates of the GA. Frozen and hashable: a static ``jit`` argument.

    Attributes:
        pop_size: individuals per generation (paper: 100).
        generations: offspring generations after the initial population (paper: 300).
            Fitness evaluations per beat: ``pop_size + generations * (pop_size - elite)``.
        tournament_size: individuals drawn (with replacement) per tournament; the
            fittest wins.
        crossover: ``"pmx"`` (partially mapped, the default) or ``"ox1"`` (order
            crossover). PMX keeps genes at their positions, and a gene's position is
            (up to lost items) the slot it fills; on 32 beats at 7 mm/s (150
            generations) PMX planned beats 0.074 +- 0.003 s shorter than OX1.
        crossover_rate: probability that a child is a crossover of two parents
            (otherwise a copy of the first parent).
        swap_rate: probability that a child gets one swap of two random positions.
        inversion_rate: probability that a child gets a random segment reversed.
        elite: best individuals copied unchanged into the next generation (their
            fitness is carried over, not recomputed).
        seed_heuristics: seed the initial population with the FS order (identity; items
            are x-sorted) and the greedy (eq. 11) order; otherwise random, as in the paper.
        miss_penalty_s: seconds added to the beat time per lost item.
        beat_batch: beats planned at once (the ``batch_apply`` chunk; bounds memory).
        unroll: ``lax.scan`` unroll of the simulator's slot loop (speed only).
    """

    pop_size: int = 100
    generations: int = 300
    tournament_size: int = 3
    crossover: str = "pmx"
    crossover_rate: float = 0.9
    swap_rate: float = 0.3
    inversion_rate: float = 0.3
    elite: int = 2
    seed_heuristics: bool = False
    miss_penalty_s: float = 100.0
    beat_batch: int = 32
    unroll: int = 1

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> GAConfig:
        """Raise ``ValueError`` naming the first bad field and its allowed range."""
        _int_in("pop_size", self.pop_size, 2, 1_000_000)
        _int_in("generations", self.generations, 1, 1_000_000)
        _int_in("tournament_size", self.tournament_size, 1, self.pop_size)
        if self.crossover not in CROSSOVERS:
            raise ValueError(f"crossover must be one of {CROSSOVERS}, got {self.crossover!r}")
        for name in ("crossover_rate", "swap_rate", "inversion_rate"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
        _int_in("elite", self.elite, 0, self.pop_size - 1)
        if not isinstance(self.seed_heuristics, bool):
            raise ValueError(f"seed_heuristics must be a bool, got {self.seed_heuristics!r}")
        v = self.miss_penalty_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"miss_penalty_s must be a finite number >= 0 s, got {v!r}")
        _int_in("beat_batch", self.beat_batch, 1, 1_000_000)
        _int_in("unroll", self.unroll, 1, 1000)
        return self

    @property
    def evaluations_per_beat(self) -> int:
        return self.pop_size + self.generations * (self.pop_size - self.elite)


def _int_in(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


class GAState(NamedTuple):
    """What the generation ``lax.scan`` carries (P = pop_size, N = items per beat).

    Fields:
        population: (P, N) int32 permutations, sorted by fitness after :func:`tell`.
        fitness: (P,) fitness of ``population`` (s; +inf before evaluation).
        best_member: (N,) int32 best permutation seen so far.
        best_fitness: () its fitness, s.
        generation: () int32 number of :func:`tell` calls so far.
    """

    population: Any
    fitness: Any
    best_member: Any
    best_fitness: Any
    generation: Any


class GAResult(NamedTuple):
    """Plans for the K beats of a layout (N items per beat, G generations).

    Fields:
        perm: (K, N) item index per pick rank.
        priority: (K, N) rank of each item (replay with policy ``order``).
        fitness: (K,) best fitness, s (beat time + miss_penalty_s * misses).
        beat_time_s: (K,) beat time of the plan replayed by the simulator, s.
        misses: (K,) items the plan loses.
        history: (K, G) best-so-far fitness after each generation, s.
    """

    perm: Any
    priority: Any
    fitness: Any
    beat_time_s: Any
    misses: Any
    history: Any


# ---------------------------------------------------------------------------------
# permutation operators (one individual; vmap at the call site)
# ---------------------------------------------------------------------------------
def ranks_of(perm):
    """rank[perm[r]] = r: the ``priority`` array of the ``order`` policy. (N,) int32."""
    n = perm.shape[-1]
    return jnp.zeros(n, jnp.int32).at[perm].set(jnp.arange(n, dtype=jnp.int32))


def _ordered(a, b):
    return jnp.minimum(a, b), jnp.maximum(a, b)


def ox1(p1, p2, a, b):
    """Order crossover (OX1, Davis 1985).

    The child keeps ``p1[a..b]`` in place; the other positions, from ``b + 1`` on
    (wrapping), take the genes of ``p2`` read from ``b + 1`` on (wrapping) that are not
    in the kept segment, in that order.

    Args:
        p1, p2: (N,) permutations.
        a, b: () cut points in [0, N), either order (the segment is [min, max]).
    Returns:
        (N,) permutation.
    """
    n = p1.shape[0]
    a, b = _ordered(a, b)
    pos = jnp.arange(n)
    in_seg = (pos >= a) & (pos <= b)
    gene_kept = jnp.zeros(n, bool).at[p1].set(in_seg)
    order = (b + 1 + pos) % n  # positions from b + 1, wrapping
    p2r = p2[order]
    take = ~gene_kept[p2r]
    slot = jnp.cumsum(take) - 1  # rank among the genes taken from p2
    taken = jnp.zeros(n, p1.dtype).at[jnp.where(take, slot, n)].set(p2r, mode="drop")
    # the first N - L positions of `order` are exactly those outside [a, b]
    vals = jnp.where(pos < n - (b - a + 1), taken, p1[order])
    return jnp.zeros(n, p1.dtype).at[order].set(vals)


def pmx(p1, p2, a, b):
    """Partially mapped crossover (PMX, Goldberg & Lingle 1985).

    The child keeps ``p1[a..b]``; every other position ``i`` takes ``g = p2[i]``,
    mapped through the segment while it collides (``g <- p2[pos_in_p1(g)]`` while
    ``g`` is in ``p1[a..b]``). The chains are followed by pointer doubling.

    Args / Returns: as :func:`ox1`.
    """
    n = p1.shape[0]
    a, b = _ordered(a, b)
    pos = jnp.arange(n)
    in_seg = (pos >= a) & (pos <= b)
    pos1 = ranks_of(p1)  # position of each gene in p1
    step = jnp.where(in_seg[pos1], p2[pos1], pos).astype(p1.dtype)  # one mapping step; fixed outside
    for _ in range(max(1, math.ceil(math.log2(n)))):  # step^(2^k): chains are shorter than N
        step = step[step]
    return jnp.where(in_seg, p1, step[p2]).astype(p1.dtype)


def swap_mutation(perm, i, j):
    """Swap the genes at positions ``i`` and ``j`` (a no-op if equal)."""
    return perm.at[i].set(perm[j]).at[j].set(perm[i])


def inversion_mutation(perm, a, b):
    """Reverse the segment ``perm[min(a,b) .. max(a,b)]``."""
    a, b = _ordered(a, b)
    pos = jnp.arange(perm.shape[0])
    return perm[jnp.where((pos >= a) & (pos <= b), a + b - pos, pos)]


CROSSOVER_FNS = {"ox1": ox1, "pmx": pmx}


def _below(bits, n):
    """Integers uniform in [0, n) from uint32 bits (modulo bias < n / 2^32)."""
    return (bits % jnp.uint32(n)).astype(jnp.int32)


def _unit(bits):
    """Floats uniform in [0, 1) from uint32 bits (24-bit resolution)."""
    return (bits >> 8).astype(jnp.float32) * (1.0 / (1 << 24))


# ---------------------------------------------------------------------------------
# init / ask / tell (evosax shape)
# ---------------------------------------------------------------------------------
def init(key, n_items: int, config: GAConfig, seeds=None, dtype=jnp.float32) -> GAState:
    """Initial state: ``pop_size`` uniform random permutations (argsort of random
    bits), the first rows replaced by ``seeds`` (S, N) if given. Fitness (``dtype``)
    is +inf until :func:`tell`."""
    bits = jax.random.bits(key, (config.pop_size, n_items), jnp.uint32)
    pop = jnp.argsort(bits, axis=1, stable=True).astype(jnp.int32)
    if seeds is not None:
        pop = pop.at[: seeds.shape[0]].set(seeds.astype(jnp.int32))
    return GAState(
        population=pop,
        fitness=jnp.full(config.pop_size, jnp.inf, dtype),
        best_member=pop[0],
        best_fitness=jnp.array(jnp.inf, dtype),
        generation=jnp.array(0, jnp.int32),
    )


def ask(key, state: GAState, config: GAConfig):
    """The next population (P, N): the ``elite`` best of ``state`` (rows 0 .. elite-1,
    unchanged) and ``P - elite`` children.

    Each child: two tournament winners (``tournament_size`` draws each, with
    replacement, the fittest wins), crossover with probability ``crossover_rate``
    (else a copy of the first winner), then a swap with probability ``swap_rate`` and
    an inversion with probability ``inversion_rate``. All random numbers of a
    generation come from one ``jax.random.bits`` call (one PRNG kernel to compile).
    ``state`` must come from :func:`tell` (population sorted by fitness).
    """
    pop, fit = state.population, state.fitness
    npop, n = pop.shape
    n_child, ts = config.pop_size - config.elite, config.tournament_size
    bits = jax.random.bits(key, (n_child, 2 * ts + 9), jnp.uint32)
    draws = _below(bits[:, : 2 * ts], npop).reshape(n_child, 2, ts)
    winners = jnp.take_along_axis(draws, jnp.argmin(fit[draws], axis=2)[..., None], axis=2)[..., 0]
    p1, p2 = pop[winners[:, 0]], pop[winners[:, 1]]
    cut = _below(bits[:, 2 * ts: 2 * ts + 6], n)
    u = _unit(bits[:, 2 * ts + 6:])
    cross = jax.vmap(CROSSOVER_FNS[config.crossover])(p1, p2, cut[:, 0], cut[:, 1])
    child = jnp.where((u[:, 0] < config.crossover_rate)[:, None], cross, p1)
    swapped = jax.vmap(swap_mutation)(child, cut[:, 2], cut[:, 3])
    child = jnp.where((u[:, 1] < config.swap_rate)[:, None], swapped, child)
    inverted = jax.vmap(inversion_mutation)(child, cut[:, 4], cut[:, 5])
    child = jnp.where((u[:, 2] < config.inversion_rate)[:, None], inverted, child)
    return jnp.concatenate([pop[: config.elite], child], axis=0)


def tell(population, fitness, state: GAState, config: GAConfig) -> GAState:
    """Take the evaluated population: sort it by fitness (NaN -> +inf, stable) and
    update the best member seen so far."""
    fitness = jnp.where(jnp.isnan(fitness), jnp.inf, fitness)
    order = jnp.argsort(fitness, stable=True)
    pop, fit = population[order], fitness[order]
    better = fit[0] < state.best_fitness
    return GAState(
        population=pop,
        fitness=fit,
        best_member=jnp.where(better, pop[0], state.best_member),
        best_fitness=jnp.where(better, fit[0], state.best_fitness).astype(fit.dtype),
        generation=state.generation + 1,
    )


# ---------------------------------------------------------------------------------
# fitness and planning of one beat
# ---------------------------------------------------------------------------------
def plan_fitness(perm, items_xy, params, config: GAConfig, t0=0.0, robot_xy=None, wait: bool = True):
    """Fitness of one plan: the simulated beat time plus ``miss_penalty_s`` per lost item.

    Args:
        perm: (N,) item index per pick rank.
        items_xy: (N, 2) items at t = 0 of the run's clock, mm.
        wait: static; ``False`` skips the simulator's waiting pass (valid when every
            item is inside the workspace at ``t0``: single beats).
    Returns:
        () fitness in s (the params' float dtype).
    """
    res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=ranks_of(perm),
                        unroll=config.unroll, wait=wait)
    return _fitness(res, config)


def _fitness(res, config: GAConfig):
    """Beat time plus ``miss_penalty_s`` per lost item, of a simulated plan (batch)."""
    return res.beat_time_s + config.miss_penalty_s * res.misses.astype(res.beat_time_s.dtype)


def population_fitness(population, items_xy, params, config: GAConfig, t0=0.0, robot_xy=None,
                       wait: bool = True):
    """:func:`plan_fitness` of every plan of a population (P, N) -> (P,), in one
    plan-batched simulation of the beat (:func:`deltasort_jax.engine.simulate.simulate_beat`
    with ``priority`` (N, P): the plans share the beat's tables and the per-step
    reductions run across contiguous plans). The same numbers as ``vmap(plan_fitness)``,
    up to the rounding of the reachability test (:class:`deltasort_jax.engine.simulate.BeatTables`).
    """
    ranks = jax.vmap(ranks_of)(population).T  # (N, P): item-major
    res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=ranks,
                        unroll=config.unroll, wait=wait)
    return _fitness(res, config)


def heuristic_seeds(items_xy, params, t0=0.0, robot_xy=None, wait: bool = True):
    """(2, N) seed plans: the FS order (identity: items are numbered by x ascending)
    and the greedy (eq. 11) pick sequence, its lost items appended by index."""
    n = items_xy.shape[0]
    res = simulate_beat(items_xy, params, "greedy", t0, robot_xy, wait=wait)
    item = res.events.item  # (N,) per slot, -1 where the slot stayed empty
    rank = jnp.arange(n, 2 * n)  # items never picked go after all picked ones
    rank = rank.at[jnp.where(item >= 0, item, n)].set(jnp.arange(n), mode="drop")
    return jnp.stack([jnp.arange(n), jnp.argsort(rank)]).astype(jnp.int32)


def plan_beat(key, items_xy, params, config: GAConfig, t0=0.0, robot_xy=None, wait: bool = True):
    """Plan one beat with the GA. Pure; ``config`` static; vmap it over beats / keys.

    Args:
        key: PRNG key.
        items_xy: (N, 2) item positions at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        config: :class:`GAConfig`.
        t0: () when the beat starts, s.
        robot_xy: (2,) robot position at t0 (default ``params.start_xy_mm``).
        wait: static; ``False`` when every item is inside the workspace at ``t0`` (single
            beats): the simulator then skips its waiting pass (faster, same result).
    Returns:
        perm (N,) int32 item index per pick rank, best_fitness () s, and
        history (generations,) best-so-far fitness after each generation, s.
    """
    n = items_xy.shape[0]
    keys = jax.random.split(key, config.generations + 1)  # [init, generation 1 .. G]
    fitness_of = lambda pop: population_fitness(pop, items_xy, params, config, t0, robot_xy, wait)
    seeds = heuristic_seeds(items_xy, params, t0, robot_xy, wait) if config.seed_heuristics else None
    state = init(keys[0], n, config, seeds, params.belt_speed_mm_s.dtype)
    state = tell(state.population, fitness_of(state.population), state, config)
    elite = config.elite

    def generation(state, k):
        pop = ask(k, state, config)
        # the elites are unchanged: carry their fitness, evaluate the children only
        fit = jnp.concatenate([state.fitness[:elite], fitness_of(pop[elite:])])
        state = tell(pop, fit, state, config)
        return state, state.best_fitness

    state, history = jax.lax.scan(generation, state, keys[1:])
    return state.best_member, state.best_fitness, history


# ---------------------------------------------------------------------------------
# a whole layout
# ---------------------------------------------------------------------------------
def check_config(config) -> GAConfig:
    if config is None:
        return GAConfig()
    if not isinstance(config, GAConfig):
        raise ValueError(f"config must be a GAConfig, got {type(config).__name__}")
    return config.validate()


def plan_and_replay(key, items_xy, params, config: GAConfig, t0=0.0, robot_xy=None, wait: bool = True):
    """Plan one beat (:func:`plan_beat`) and replay the plan with the ``order`` policy.

    Returns:
        (:class:`GAResult` of one beat (no leading axis), the replay's
        :class:`deltasort_jax.engine.simulate.BeatResult`).
    """
    perm, fit, hist = plan_beat(key, items_xy, params, config, t0, robot_xy, wait)
    pri = ranks_of(perm)
    res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=pri, unroll=config.unroll, wait=wait)
    return GAResult(perm, pri, fit, res.beat_time_s, res.misses, hist), res


@functools.cache
def _single_beat_fn(config: GAConfig):
    """Per-beat function (key, items (N, 2), params) -> GAResult, for batch_apply
    (cached per config, so its compiled program is reused)."""

    def fn(key, items_xy, params):
        return plan_and_replay(key, items_xy, params, config, wait=False)[0]

    return fn


@functools.cache
def _one_beat_fn(config: GAConfig):
    """Jitted :func:`plan_beat` of one single beat (for latency measurements)."""
    return jax.jit(lambda key, items_xy, params: plan_beat(key, items_xy, params, config, wait=False))


@functools.partial(jax.jit, static_argnames=("config",))
def _plan_continuous(keys, layout_xy, params, config: GAConfig) -> GAResult:
    # each beat planned once at its start (t0 = previous beat's end, robot where it
    # ended), then executed; one clock for the stream (Table 4)
    def one_beat(carry, inp):
        t, robot = carry
        out, res = plan_and_replay(inp[0], inp[1], params, config, t, robot)
        return (res.t_end_s, res.robot_xy), out

    dtype = params.belt_speed_mm_s.dtype
    init_carry = (jnp.zeros((), dtype), jnp.asarray(params.start_xy_mm, dtype))
    return jax.lax.scan(one_beat, init_carry, (keys, layout_xy))[1]


@jax.jit
def _beat_keys(key, k_beats):
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(k_beats)


def plan_run(key, layout_xy, params, config: GAConfig = GAConfig(), mode: str = "single",
             devices: int | None = None) -> GAResult:
    """Plan every beat of a layout with the GA and replay the plans.

    Args:
        key: PRNG key; beat k uses ``fold_in(key, k)``, whatever the chunking or the
            number of devices (the programs differ with the chunk's batch size, so in
            float32 a plan can differ in the last bits of a fitness and hence, rarely,
            in a tie between two near-equal plans; the tests check exact equality in
            float64 with a fixed chunk).
        layout_xy: (K, N, 2) items of K beats at t = 0, mm (x ascending per beat).
        params: :class:`deltasort_jax.model.scene.Params` (unbatched); its dtype is used.
        config: :class:`GAConfig` (``None`` = defaults).
        mode: ``single`` -- beats independent, each from t = 0 at ``start_xy_mm``,
            planned ``config.beat_batch`` at a time (vmapped chunks, sharded over
            ``devices``, default all, by :func:`deltasort_jax.runtime.parallel.batch_apply`;
            one compile whatever K); ``continuous`` -- a ``lax.scan`` over beats, each
            planned at its start (t0 = previous beat's end, robot at its end point).
    Returns:
        :class:`GAResult` of numpy arrays; ``beat_time_s`` and ``misses`` come from
        replaying ``priority`` with the ``order`` policy.
    """
    from ..runtime.parallel import batch_apply

    config = check_config(config)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    shape = np.shape(layout_xy)
    n_slots = np.shape(params.slots_mm)[0]
    if len(shape) != 3 or shape[2] != 2 or shape[0] < 1:
        raise ValueError(f"layout_xy must have shape (beats >= 1, items_per_beat, 2), got {shape}")
    if shape[1] != n_slots:
        raise ValueError(f"items per beat ({shape[1]}) must equal the number of slots ({n_slots})")
    if np.ndim(params.belt_speed_mm_s) != 0:
        raise ValueError("params must be unbatched (scalar fields); vmap plan_beat to sweep them")
    dtype = np.asarray(params.belt_speed_mm_s).dtype
    layout = np.asarray(layout_xy, dtype)
    keys = _beat_keys(key, jnp.arange(shape[0]))
    if mode == "single":
        x_max = float(np.asarray(params.x_max_mm))
        if np.any(layout[..., 0] > x_max):
            raise ValueError(f"in single mode every item must lie inside the workspace at the beat's "
                             f"start, x <= x_max_mm = {x_max}; got x up to {layout[..., 0].max()}")
        return GAResult(*batch_apply(_single_beat_fn(config), (keys, layout), (params,),
                                     chunk_size=config.beat_batch, devices=devices))
    out = _plan_continuous(keys, jnp.asarray(layout), params, config)
    return GAResult(*(np.asarray(a) for a in out))


# ---------------------------------------------------------------------------------
# the static-belt optimum (a lower bound for every planner at speed 0)
# ---------------------------------------------------------------------------------
def static_assignment_bound(layout_xy, params) -> np.ndarray:
    """Exact best beat time of each beat on a static belt (speed 0), by linear assignment.

    With the belt at rest the robot starts the pick for slot ``i`` at slot ``i - 1``
    (``start_xy`` for ``i = 0``) whichever item it takes, so a plan's beat time is the
    sum of ``C[i, j] = T(B_{i-1} -> A_j) + pick_dwell + T(A_j -> B_i) + place_dwell``
    over its (slot, item) pairs, and the optimum is a linear assignment problem
    (``scipy.optimize.linear_sum_assignment``). Move durations are the engine's
    (:func:`deltasort_jax.model.motion.move_duration`), in float64.

    Args:
        layout_xy: (K, N, 2) items, mm.
        params: :class:`deltasort_jax.model.scene.Params` (its belt speed is ignored).
    Returns:
        (K,) optimal beat times, s (float64).
    """
    from scipy.optimize import linear_sum_assignment

    from ..model.motion import move_duration

    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    layout = np.asarray(layout_xy, dtype=np.float64)
    slots = p.slots_mm
    prev = np.concatenate([p.start_xy_mm[None, :], slots[:-1]], axis=0)  # B_{i-1}
    d_pick = np.linalg.norm(prev[None, :, None, :] - layout[:, None, :, :], axis=-1)  # (K, slot, item)
    d_place = np.linalg.norm(slots[None, :, None, :] - layout[:, None, :, :], axis=-1)
    with jax.enable_x64(True):
        cost = np.asarray(move_duration(jnp.asarray(d_pick, jnp.float64), p)
                          + move_duration(jnp.asarray(d_place, jnp.float64), p), dtype=np.float64)
    cost = cost + float(p.pick_dwell_s) + float(p.place_dwell_s)
    out = np.empty(layout.shape[0])
    for k in range(layout.shape[0]):
        rows, cols = linear_sum_assignment(cost[k])
        out[k] = cost[k][rows, cols].sum()
    return out


# ---------------------------------------------------------------------------------
# benchmark
# ---------------------------------------------------------------------------------
def bench_ga(scene, batch: int, config: GAConfig = GAConfig(), seed: int = 0, order: str = "bottom_to_top",
             speed: float = 7.0, numpy_beats: int = 2, numpy_vectorized: bool = True,
             dtype=np.float32) -> dict:
    """Beats planned per second by the JAX GA, beside the NumPy GA on the same beats.

    Everything runs in this call on the same random single beats (``seed``): the JAX
    GA on ``batch`` beats (after compilation; float32), the latency of planning one
    beat (compiled separately), and :mod:`deltasort_jax.baselines.ga_reference` with the same
    population, generations and operators on the first ``numpy_beats`` of them
    (float64; the straightforward one-simulation-per-child form, and with
    ``numpy_vectorized`` also the population-vectorised NumPy form). ``dtype`` is the
    JAX side's float type (float32 by default).

    Returns:
        dict: ``policy`` "ga", ``batch``, ``devices``, ``pop_size``, ``generations``,
        ``compile_s``, ``beats_per_s``, ``seconds_per_beat`` (batch wall time / batch),
        ``single_beat_latency_s``, ``numpy_beats_per_s``, ``numpy_seconds_per_beat``,
        ``ratio`` (= beats_per_s / numpy_beats_per_s), ``mean_beat_time_s`` (JAX GA),
        ``numpy_mean_beat_time_s`` and ``jax_mean_beat_time_s_common`` (both on the
        common beats), ``fs_mean_beat_time_s``, ``greedy_mean_beat_time_s``,
        ``gain_pct`` (P of Table 2: (BT_FS - BT_GA) / BT_FS * 100) with ``gain_ci95_pct``
        (mean per-beat gain +- 1.96 SE), ``sd_beat_time_s``, misses, and, with
        ``numpy_vectorized``, ``numpy_vectorized_seconds_per_beat`` and
        ``ratio_vs_numpy_vectorized``.
    """
    from ..baselines import ga_reference
    from ..engine.simulate import simulate_run_jit
    from ..model.layouts import random_beats
    from ..model.scene import make_params

    config = check_config(config)
    _int_in("batch", batch, 1, 10_000_000)
    _int_in("numpy_beats", numpy_beats, 0, batch)
    params = make_params(scene, order, speed, dtype=dtype)
    layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, batch, dtype=dtype))
    key = jax.random.PRNGKey(seed)
    out: dict[str, Any] = {
        "policy": "ga", "order": order, "belt_speed_mm_s": speed, "batch": batch,
        "devices": len(jax.devices()), "platform": jax.devices()[0].platform, "dtype": np.dtype(dtype).name,
        "pop_size": config.pop_size, "generations": config.generations, "crossover": config.crossover,
        "evaluations_per_beat": config.evaluations_per_beat, "beat_batch": config.beat_batch,
    }

    # compile (and run one chunk), then the whole batch with the compiled program
    chunk = min(config.beat_batch, batch)
    t0 = time.perf_counter()
    plan_run(key, layouts[:chunk], params, config)
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = plan_run(key, layouts, params, config)
    wall = time.perf_counter() - t0
    out["compile_s"] = max(t_first - wall / -(-batch // chunk), 0.0)
    out["beats_per_s"] = batch / wall
    out["seconds_per_beat"] = wall / batch
    out["mean_beat_time_s"] = float(np.mean(res.beat_time_s))
    out["misses"] = int(np.sum(res.misses))

    # latency of planning one beat (its own compiled program, batch 1)
    one = _one_beat_fn(config)
    jax.block_until_ready(one(key, layouts[0], params))
    lat = []
    for i in range(2):
        t0 = time.perf_counter()
        jax.block_until_ready(one(jax.random.fold_in(key, 1 + i), layouts[0], params))
        lat.append(time.perf_counter() - t0)
    out["single_beat_latency_s"] = min(lat)

    fs = simulate_run_jit(layouts, params, policy="fs").beat_time_s
    greedy = simulate_run_jit(layouts, params, policy="greedy").beat_time_s
    out["fs_mean_beat_time_s"] = float(np.mean(fs))
    out["greedy_mean_beat_time_s"] = float(np.mean(greedy))
    out["gain_pct"] = (out["fs_mean_beat_time_s"] - out["mean_beat_time_s"]) / out["fs_mean_beat_time_s"] * 100
    per_beat = (np.asarray(fs, np.float64) - res.beat_time_s) / np.asarray(fs, np.float64) * 100
    half = 1.96 * per_beat.std(ddof=1) / np.sqrt(batch) if batch > 1 else float("nan")
    out["gain_ci95_pct"] = [float(per_beat.mean() - half), float(per_beat.mean() + half)]
    out["sd_beat_time_s"] = float(np.std(res.beat_time_s, ddof=1)) if batch > 1 else 0.0

    if numpy_beats:
        common = np.asarray(layouts[:numpy_beats], dtype=np.float64)
        t0 = time.perf_counter()
        ref = ga_reference.plan_beats(seed, common, params, config)
        t_np = time.perf_counter() - t0
        out["numpy_beats"] = numpy_beats
        out["numpy_beats_per_s"] = numpy_beats / t_np
        out["numpy_seconds_per_beat"] = t_np / numpy_beats
        out["ratio"] = out["beats_per_s"] / out["numpy_beats_per_s"]
        out["numpy_mean_beat_time_s"] = float(np.mean(ref["beat_time_s"]))
        out["jax_mean_beat_time_s_common"] = float(np.mean(res.beat_time_s[:numpy_beats]))
        out["fs_mean_beat_time_s_common"] = float(np.mean(fs[:numpy_beats]))
        if numpy_vectorized:
            t0 = time.perf_counter()
            vec = ga_reference.plan_beats(seed, common, params, config, vectorized=True)
            t_vec = time.perf_counter() - t0
            out["numpy_vectorized_seconds_per_beat"] = t_vec / numpy_beats
            out["numpy_vectorized_mean_beat_time_s"] = float(np.mean(vec["beat_time_s"]))
            out["ratio_vs_numpy_vectorized"] = out["beats_per_s"] * t_vec / numpy_beats
    out["paper_st_ges1_s"] = 21.26
    return out


def static_gap(scene, n_beats: int = 100, config: GAConfig = GAConfig(), seed: int = 0,
               order: str = "bottom_to_top") -> dict:
    """The GA's gap to the exact optimum on a static belt (speed 0), beside FS and greedy.

    Draws ``n_beats`` random single beats (``seed``), plans them with the GA (float64)
    and compares every planner with :func:`static_assignment_bound`.

    Returns:
        dict with the mean beat times (``bound_s``, ``ga_s``, ``fs_s``, ``greedy_nc_s``,
        ``greedy_s``), the GA's mean / max gap to the optimum in % (``ga_gap_pct``,
        ``ga_gap_max_pct``), FS's (``fs_gap_pct``), the share of beats the GA solved
        to 1e-6 s (``ga_optimal_share``), and the smallest slack of any planner over the
        bound (``min_slack_s``, >= 0 up to rounding: nobody beats the optimum).
    """
    from ..engine.simulate import simulate_run_jit
    from ..model.layouts import random_beats
    from ..model.scene import make_params

    config = check_config(config)
    _int_in("n_beats", n_beats, 1, 10_000_000)
    with jax.enable_x64(True):
        params = make_params(scene, order, 0.0, dtype=np.float64)
        layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, n_beats, dtype=jnp.float64))
        bound = static_assignment_bound(layouts, params)
        t0 = time.perf_counter()
        res = plan_run(jax.random.PRNGKey(seed), layouts, params, config)
        wall = time.perf_counter() - t0
        bt = {"ga": np.asarray(res.beat_time_s, np.float64)}
        for policy in ("fs", "greedy_nc", "greedy"):
            bt[policy] = np.asarray(simulate_run_jit(layouts, params, policy=policy).beat_time_s)
    gap = (bt["ga"] - bound) / bound * 100
    out = {"n_beats": n_beats, "order": order, "pop_size": config.pop_size,
           "generations": config.generations, "seed_heuristics": config.seed_heuristics,
           "bound_s": float(bound.mean())}
    out.update({f"{k}_s": float(v.mean()) for k, v in bt.items()})
    out["ga_gap_pct"] = float(gap.mean())
    out["ga_gap_max_pct"] = float(gap.max())
    out["fs_gap_pct"] = float(((bt["fs"] - bound) / bound * 100).mean())
    out["greedy_gap_pct"] = float(((bt["greedy"] - bound) / bound * 100).mean())
    out["ga_optimal_share"] = float(np.mean(bt["ga"] - bound < 1e-6))
    out["min_slack_s"] = float(min((v - bound).min() for v in bt.values()))
    out["ga_wall_s"] = wall
    return out
