"""Tests of the GA planner (deltasort_jax.planners.ga), the planner interface
(deltasort_jax.planners) and the GA's NumPy baseline (ga_reference).

Small populations and few generations keep the compiled programs few and fast: one
single-mode program (chunks of 8 beats, whatever the number of beats), one
continuous-mode program, and the small operator kernels; the test that sweeping the
GA's traced numbers does not recompile reuses them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deltasort_jax.baselines import ga_reference as ref
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.planners import (
    PLANNERS,
    Plan,
    Planner,
    PlanResult,
    configure,
    ga,
    get_planner,
    plan_and_replay,
    plan_run,
    register_planner,
    resolve_params,
    single_beat_kernel,
)
from deltasort_jax.planners.assignment import static_optimum
from deltasort_jax.runtime.parallel import batch_apply
from deltasort_jax.runtime.sweeps import source_hash
from deltasort_jax.studies.bench import bench_ga

SCENE = Scene()
SMALL = ga.GAConfig(pop_size=16, generations=8, seed_heuristics=True, beat_batch=8, unroll=1)
K = 8


def _params(speed=7.0, order="bottom_to_top", dtype=np.float64):
    return make_params(SCENE, order, speed, dtype=dtype)


def _layout(n_beats=K, seed=0, stream=False):
    return np.asarray(random_beats(jax.random.PRNGKey(seed), SCENE, n_beats, stream=stream, dtype=jnp.float64))


def _sim(layout, params, policy, priority=None):
    """simulate_run_jit in single mode on chunks of K beats (one compiled shape)."""
    layout = np.asarray(layout)
    n_beats = layout.shape[0]
    idx = np.minimum(np.arange(-(-n_beats // K) * K), n_beats - 1)
    pri = None if priority is None else np.asarray(priority)[idx]
    outs = [simulate_run_jit(layout[idx[i:i + K]], params, None if pri is None else pri[i:i + K],
                             policy=policy, mode="single") for i in range(0, len(idx), K)]
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs)[:n_beats], *outs)


def _is_perm(a, n):
    a = np.asarray(a)
    return a.shape[-1] == n and np.array_equal(np.sort(a, axis=-1), np.broadcast_to(np.arange(n), a.shape))


def test_population_fitness__equals_plan_fitness_per_plan():
    params, items = _params(9.0), _layout(1)[0]
    rng = np.random.default_rng(2)
    pop = np.stack([rng.permutation(items.shape[0]) for _ in range(10)]).astype(np.int32)
    cfg = ga.GAConfig(pop_size=10, generations=1)
    got = jax.jit(lambda pp: ga.population_fitness(pp, items, params, cfg.sizes, cfg.params, wait=False))(pop)
    want = jax.jit(jax.vmap(lambda pr: ga.plan_fitness(pr, items, params, cfg.sizes, cfg.params,
                                                       wait=False)))(pop)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-12)


@pytest.fixture(scope="module")
def planned():
    """The small GA on K single beats at 7 mm/s (float64)."""
    params, layout = _params(), _layout()
    return params, layout, plan_run("ga", jax.random.PRNGKey(1), layout, params, SMALL)


# ---------------------------------------------------------------------------------
# operators
# ---------------------------------------------------------------------------------
# Eiben & Smith, "Introduction to Evolutionary Computing", OX1 and PMX figures
# (1-based genes there, 0-based here): segment = positions 3..6.
P1 = np.array([1, 2, 3, 4, 5, 6, 7, 8, 9]) - 1
P2 = np.array([9, 3, 7, 8, 2, 6, 5, 1, 4]) - 1


def test_ox1__known_example():
    want = np.array([3, 8, 2, 4, 5, 6, 7, 1, 9]) - 1
    np.testing.assert_array_equal(ga.ox1(jnp.asarray(P1), jnp.asarray(P2), 3, 6), want)
    np.testing.assert_array_equal(ga.ox1(jnp.asarray(P1), jnp.asarray(P2), 6, 3), want)  # cut order
    np.testing.assert_array_equal(ref.ox1(None, P1, P2, (3, 6)), want)


def test_pmx__known_example():
    want = np.array([9, 3, 2, 4, 5, 6, 7, 1, 8]) - 1
    np.testing.assert_array_equal(ga.pmx(jnp.asarray(P1), jnp.asarray(P2), 3, 6), want)
    np.testing.assert_array_equal(ref.pmx(None, P1, P2, (3, 6)), want)


def test_inversion_and_swap__known_examples():
    perm = jnp.arange(6)
    np.testing.assert_array_equal(ga.inversion_mutation(perm, 4, 1), [0, 4, 3, 2, 1, 5])
    np.testing.assert_array_equal(ga.swap_mutation(perm, 0, 5), [5, 1, 2, 3, 4, 0])
    np.testing.assert_array_equal(ga.swap_mutation(perm, 2, 2), perm)


_OPS = {
    name: jax.jit(jax.vmap(fn))
    for name, fn in (("ox1", ga.ox1), ("pmx", ga.pmx),
                     ("inv", lambda p1, p2, a, b: ga.inversion_mutation(p1, a, b)),
                     ("swap", lambda p1, p2, a, b: ga.swap_mutation(p1, a, b)))
}


@given(n=st.sampled_from([2, 3, 9, 60]), seed=st.integers(0, 2**31 - 1))
def test_operators__produce_valid_permutations_equal_to_the_numpy_ones(n, seed):
    rng = np.random.default_rng(seed)
    batch = 32
    p1 = np.stack([rng.permutation(n) for _ in range(batch)]).astype(np.int32)
    p2 = np.stack([rng.permutation(n) for _ in range(batch)]).astype(np.int32)
    a, b = rng.integers(0, n, batch), rng.integers(0, n, batch)
    out = {name: np.asarray(op(p1, p2, a, b)) for name, op in _OPS.items()}
    for name, child in out.items():
        assert _is_perm(child, n), name
    for k in range(batch):
        cuts = (min(a[k], b[k]), max(a[k], b[k]))
        lo, hi = cuts
        np.testing.assert_array_equal(out["ox1"][k], ref.ox1(None, p1[k], p2[k], cuts))
        np.testing.assert_array_equal(out["pmx"][k], ref.pmx(None, p1[k], p2[k], cuts))
        np.testing.assert_array_equal(out["inv"][k], ref.inversion_mutation(None, p1[k], cuts))
        # both crossovers keep the first parent's segment in place
        np.testing.assert_array_equal(out["ox1"][k][lo:hi + 1], p1[k][lo:hi + 1])
        np.testing.assert_array_equal(out["pmx"][k][lo:hi + 1], p1[k][lo:hi + 1])
        # OX1: from b + 1 on (wrapping), the other genes come in p2's order read from b + 1
        rest = [g for g in np.roll(p2[k], -(hi + 1)) if g not in set(p1[k][lo:hi + 1])]
        assert list(np.roll(out["ox1"][k], -(hi + 1))[: n - (hi - lo + 1)]) == rest


@pytest.mark.parametrize("crossover", ga.CROSSOVERS)
def test_ask_tell__children_are_permutations_and_elites_survive(crossover):
    cfg = ga.GAConfig(pop_size=12, generations=3, elite=3, crossover=crossover, crossover_rate=1.0,
                      swap_rate=0.5, inversion_rate=0.5)
    n = 20
    weights = jnp.linspace(1.0, 2.0, n)
    fitness = jax.vmap(lambda perm: jnp.sum(weights[perm] * jnp.arange(n)))  # cheap stand-in

    @jax.jit
    def step(key, state):
        pop = ga.ask(key, state, cfg.sizes, cfg.params)
        return pop, ga.tell(pop, fitness(pop), state)

    state = ga.init(jax.random.PRNGKey(0), n, cfg.sizes, dtype=jnp.float64)
    state = ga.tell(state.population, fitness(state.population), state)
    assert np.all(np.diff(np.asarray(state.fitness)) >= 0)  # tell sorts
    best = []
    for g in range(4):
        pop, new = step(jax.random.PRNGKey(10 + g), state)
        assert pop.shape == (cfg.pop_size, n) and _is_perm(pop, n)
        np.testing.assert_array_equal(pop[: cfg.elite], state.population[: cfg.elite])
        assert not np.array_equal(pop[cfg.elite:], state.population[cfg.elite:])
        state = new
        best.append(float(state.best_fitness))
    assert best == sorted(best, reverse=True)
    assert int(state.generation) == 5


def test_ask_tell__run_in_a_scan_from_init_with_the_ranks_carried():
    # tell keeps the state's structure (the ranks are recomputed when the caller has
    # none), so an evosax-style scan of ask / tell starts from init
    cfg = ga.GAConfig(pop_size=8, elite=2, tournament_size=2)
    n = 7
    fitness = jax.vmap(lambda perm: jnp.sum(perm * jnp.arange(n, dtype=jnp.float64)))

    def step(state, key):
        pop = ga.ask(key, state, cfg.sizes, cfg.params)
        return ga.tell(pop, fitness(pop), state), None

    state0 = ga.init(jax.random.PRNGKey(1), n, cfg.sizes, dtype=jnp.float64)
    state, _ = jax.lax.scan(step, state0, jax.random.split(jax.random.PRNGKey(2), 5))
    assert int(state.generation) == 5 and _is_perm(state.population, n)
    np.testing.assert_array_equal(state.ranks, jax.vmap(ga.ranks_of)(state.population))


def test_heuristic_seeds__fewer_items_than_slots():
    scene = Scene(items_per_beat=3)  # 60 slots, 3 items
    params = make_params(scene, dtype=np.float64)
    items = jnp.asarray(random_beats(jax.random.PRNGKey(3), scene, 1, dtype=np.float64))[0]
    seeds = np.asarray(ga.heuristic_seeds(items, params, wait=False))
    assert seeds.shape == (2, 3) and _is_perm(seeds, 3)
    # plan_run wants as many items as slots; the GA's own init / plan_beat take fewer
    cfg = ga.GAConfig(pop_size=6, seed_heuristics=True)
    state = ga.init(jax.random.PRNGKey(4), 3, cfg.sizes, jnp.asarray(seeds), jnp.float64)
    np.testing.assert_array_equal(state.population[:2], seeds)
    with pytest.raises(ValueError, match="seeds must be"):
        ga.init(jax.random.PRNGKey(4), 4, cfg.sizes, jnp.asarray(seeds), jnp.float64)


def test_tell__nan_fitness_counts_as_worst():
    cfg = ga.GAConfig(pop_size=4, elite=1, tournament_size=2)
    state = ga.init(jax.random.PRNGKey(0), 5, cfg.sizes, dtype=jnp.float64)
    state = ga.tell(state.population, jnp.array([jnp.nan, 3.0, 1.0, 2.0]), state)
    np.testing.assert_array_equal(state.fitness, [1.0, 2.0, 3.0, np.inf])
    assert float(state.best_fitness) == 1.0


# ---------------------------------------------------------------------------------
# configuration
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("field, value", [
    ("pop_size", 1), ("pop_size", 2.5), ("generations", 0), ("tournament_size", 0),
    ("tournament_size", 101), ("crossover", "cx"), ("crossover_rate", 1.5), ("swap_rate", -0.1),
    ("inversion_rate", True), ("elite", 100), ("elite", -1), ("seed_heuristics", 1),
    ("miss_penalty_s", -1.0), ("miss_penalty_s", float("inf")), ("beat_batch", 0), ("unroll", 0),
])
def test_gaconfig__bad_field_raises_value_error_naming_it(field, value):
    with pytest.raises(ValueError, match=field):
        ga.GAConfig(**{field: value})


def test_gaconfig__is_hashable_and_defaults_are_the_papers():
    cfg = ga.GAConfig()
    assert (cfg.pop_size, cfg.generations) == (100, 300)
    assert hash(cfg) == hash(ga.GAConfig()) and cfg == ga.GAConfig()


def test_plan_run__rejects_bad_mode_layout_and_config():
    params, layout = _params(), _layout(2)
    with pytest.raises(ValueError, match="mode"):
        plan_run("ga", jax.random.PRNGKey(0), layout, params, SMALL, mode="batch")
    with pytest.raises(ValueError, match="items per beat"):
        plan_run("ga", jax.random.PRNGKey(0), layout[:, :10], params, SMALL)
    with pytest.raises(ValueError, match="layout_xy"):
        plan_run("ga", jax.random.PRNGKey(0), layout[0], params, SMALL)
    with pytest.raises(ValueError, match="config"):
        plan_run("ga", jax.random.PRNGKey(0), layout, params, {"pop_size": 10})


# ---------------------------------------------------------------------------------
# planning single beats
# ---------------------------------------------------------------------------------
def test_plan_run__plans_are_permutations_and_priority_their_ranks(planned):
    _, _, res = planned
    n = SCENE.items_per_beat
    perm = res.aux["perm"]
    assert perm.shape == (K, n) and res.aux["history"].shape == (K, SMALL.generations)
    assert _is_perm(perm, n)
    for k in range(K):
        np.testing.assert_array_equal(res.priority[k][perm[k]], np.arange(n))


def test_plan_run__replay_gives_the_reported_beat_time(planned):
    params, layout, res = planned
    replay = _sim(layout, params, "order", res.priority)
    np.testing.assert_allclose(replay.beat_time_s, res.beat_time_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(replay.misses, res.misses)
    # the GA's own fitness of its best plan is the same simulation
    np.testing.assert_allclose(res.fitness, res.beat_time_s + SMALL.miss_penalty_s * res.misses, atol=1e-9)


def test_plan_run__history_is_best_so_far_and_monotone(planned):
    _, _, res = planned
    assert np.all(np.diff(res.aux["history"], axis=1) <= 0)
    np.testing.assert_array_equal(res.aux["history"][:, -1], res.fitness)


def test_plan_run__seeded_ga_is_never_worse_than_its_seeds(planned):
    params, layout, res = planned
    for policy in ("fs", "greedy"):
        seed = _sim(layout, params, policy)
        seed_fitness = np.asarray(seed.beat_time_s) + SMALL.miss_penalty_s * np.asarray(seed.misses)
        assert np.all(res.fitness <= seed_fitness + 1e-9), policy


def test_heuristic_seeds__replay_fs_and_greedy_exactly():
    params, layout = _params(), _layout(K, seed=5)
    seeds = jax.jit(jax.vmap(lambda xy, p: ga.heuristic_seeds(xy, p, wait=False), (0, None)))(layout, params)
    assert _is_perm(seeds, SCENE.items_per_beat)
    for row, policy in enumerate(("fs", "greedy")):
        replay = _sim(layout, params, "order", jax.vmap(ga.ranks_of)(seeds[:, row]))
        direct = _sim(layout, params, policy)
        np.testing.assert_allclose(replay.beat_time_s, direct.beat_time_s, atol=1e-9)
        np.testing.assert_array_equal(replay.events.item, direct.events.item)


def test_plan_run__same_key_same_plans_other_key_other_plans(planned):
    params, layout, res = planned
    cache = single_beat_kernel("ga", SMALL)
    again = plan_run("ga", jax.random.PRNGKey(1), layout, params, SMALL)
    for a, b in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)
    other = plan_run("ga", jax.random.PRNGKey(2), layout, params, SMALL)
    assert not np.array_equal(other.aux["perm"], res.aux["perm"])
    # a beat's plan does not depend on the other beats of the batch (chunking, padding)
    more = np.concatenate([layout, _layout(3, seed=9)])
    longer = plan_run("ga", jax.random.PRNGKey(1), more, params, SMALL)
    np.testing.assert_array_equal(longer.aux["perm"][:K], res.aux["perm"])
    assert longer.aux["perm"].shape == (K + 3, SCENE.items_per_beat)
    assert single_beat_kernel("ga", SMALL) is cache


def test_plan_run__lost_items_are_penalised_not_accepted():
    # at 60 mm/s a random plan loses items; the fitness counts every miss
    params, layout = _params(speed=60.0), _layout()
    cfg = SMALL
    res = plan_run("ga", jax.random.PRNGKey(3), layout, params, cfg)
    replay = _sim(layout, params, "order", res.priority)
    np.testing.assert_array_equal(replay.misses, res.misses)
    np.testing.assert_allclose(res.fitness, np.asarray(replay.beat_time_s) + cfg.miss_penalty_s * res.misses,
                               atol=1e-9)
    fs = _sim(layout, params, "fs")
    assert np.any(fs.misses > 0)
    assert np.all(res.misses <= np.asarray(fs.misses))  # seeded with FS: never more misses


# ---------------------------------------------------------------------------------
# the static-belt optimum
# ---------------------------------------------------------------------------------
def test_no_planner_beats_the_assignment_bound_on_a_static_belt():
    params = _params(speed=0.0)
    layout = _layout(100, seed=11)
    bound, _ = static_optimum(layout, params)
    for policy in ("fs", "greedy_nc", "greedy"):
        bt = _sim(layout, params, policy).beat_time_s
        assert np.all(bt >= bound - 1e-9), policy
    res = plan_run("ga", jax.random.PRNGKey(4), layout[:16], params, SMALL)
    assert np.all(res.beat_time_s >= bound[:16] - 1e-9)
    assert np.all(res.misses == 0)
    # and the bound is attained: the optimal assignment replayed as a plan
    from scipy.optimize import linear_sum_assignment

    from deltasort_jax.model.motion import move_duration

    slots = np.asarray(params.slots_mm)
    prev = np.concatenate([np.asarray(params.start_xy_mm)[None], slots[:-1]])
    items = layout[0]
    cost = (np.asarray(move_duration(np.linalg.norm(prev[:, None] - items[None], axis=-1), params))
            + np.asarray(move_duration(np.linalg.norm(slots[:, None] - items[None], axis=-1), params))
            + float(params.pick_dwell_s) + float(params.place_dwell_s))
    _, item_of_slot = linear_sum_assignment(cost)
    opt = _sim(layout[:1], params, "order", ga.ranks_of(jnp.asarray(item_of_slot))[None])
    assert float(opt.beat_time_s[0]) == pytest.approx(bound[0], abs=1e-9)


# ---------------------------------------------------------------------------------
# continuous mode
# ---------------------------------------------------------------------------------
def test_plan_run__continuous_mode_plans_each_beat_at_its_start_and_replays():
    params = _params()
    layout = _layout(3, seed=7, stream=True)
    cfg = SMALL
    res = plan_run("ga", jax.random.PRNGKey(5), layout, params, cfg, mode="continuous")
    assert _is_perm(res.aux["perm"], SCENE.items_per_beat)
    replay = simulate_run_jit(layout, params, res.priority, policy="order", mode="continuous")
    np.testing.assert_allclose(replay.beat_time_s, res.beat_time_s, atol=1e-9)
    np.testing.assert_allclose(res.fitness, res.beat_time_s + cfg.miss_penalty_s * res.misses, atol=1e-9)
    # in a stream a beat's time depends on when and where it starts, so the GA's own
    # fitness equals the continuous replay only if it planned from the previous beat's end
    assert np.all(res.aux["history"][:, -1] == res.fitness)
    # beat 0 starts at t = 0 from the start point, like a single beat: the same plan
    single = plan_run("ga", jax.random.PRNGKey(5), np.repeat(layout[:1], K, axis=0), params, cfg)
    np.testing.assert_array_equal(single.aux["perm"][0], res.aux["perm"][0])
    assert single.fitness[0] == pytest.approx(res.fitness[0], abs=1e-9)


# ---------------------------------------------------------------------------------
# the NumPy baseline
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [0.0, 7.0, 60.0])
def test_reference_simulator__matches_the_engine_in_single_beats(speed):
    params, layout = _params(speed), _layout(K, seed=2)
    p = ref.NpParams.of(params)
    rng = np.random.default_rng(0)
    # int32 like the planners' priorities: the order replay's program is already compiled
    pri = np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(K)]).astype(np.int32)
    for policy in ("order", "fs", "greedy"):
        eng = _sim(layout, params, policy, pri if policy == "order" else None)
        for k in range(K):
            bt, miss, items, _, _ = ref.simulate_beat_np(layout[k], p, policy, pri[k])
            assert bt == pytest.approx(float(eng.beat_time_s[k]), abs=1e-9)
            assert miss == int(eng.misses[k])
            np.testing.assert_array_equal(items, eng.events.item[k])
    bt, miss = ref.simulate_population_np(layout[0], p, pri)  # P plans of one beat at once
    single = np.array([ref.simulate_beat_np(layout[0], p, "order", q)[:2] for q in pri])
    np.testing.assert_allclose(bt, single[:, 0], atol=1e-9)
    np.testing.assert_array_equal(miss, single[:, 1])


def test_reference_simulator__matches_the_engine_in_a_stream():
    params, layout = _params(), _layout(3, seed=2, stream=True)
    p = ref.NpParams.of(params)
    eng = simulate_run_jit(layout, params, policy="order", mode="continuous")
    t0, robot = 0.0, None
    for k in range(3):
        bt, miss, items, t0, robot = ref.simulate_beat_np(layout[k], p, "order", np.arange(60), t0, robot)
        assert bt == pytest.approx(float(eng.beat_time_s[k]), abs=1e-9)
        np.testing.assert_array_equal(items, eng.events.item[k])


def test_reference_ga__plans_replay_and_vectorized_form_is_identical():
    params, layout = _params(), _layout(2, seed=3)
    cfg = ga.GAConfig(pop_size=8, generations=4, seed_heuristics=True)
    loop = ref.plan_beats(0, layout, params, cfg)
    vec = ref.plan_beats(0, layout, params, cfg, vectorized=True)
    for name in loop:
        np.testing.assert_allclose(loop[name], vec[name], atol=1e-9)
    assert _is_perm(loop["perm"], SCENE.items_per_beat)
    assert np.all(np.diff(loop["history"], axis=1) <= 0)
    replay = _sim(layout, params, "order", np.stack([ref.ranks_of(q) for q in loop["perm"]]).astype(np.int32))
    np.testing.assert_allclose(replay.beat_time_s, loop["beat_time_s"], atol=1e-9)
    fs = _sim(layout, params, "fs")
    assert np.all(loop["fitness"] <= np.asarray(fs.beat_time_s) + 1e-9)  # seeded


def test_bench_ga__reports_the_contract_keys():
    # float64 and the shared small config: the single-mode program is already compiled
    out = bench_ga(SCENE, K, SMALL, numpy_beats=1, numpy_vectorized=False, dtype=np.float64)
    for key in ("policy", "batch", "devices", "pop_size", "generations", "compile_s", "beats_per_s",
                "seconds_per_beat", "single_beat_latency_s", "numpy_beats_per_s", "numpy_seconds_per_beat",
                "ratio", "mean_beat_time_s", "numpy_mean_beat_time_s", "fs_mean_beat_time_s"):
        assert key in out, key
    assert out["policy"] == "ga" and out["batch"] == K and out["pop_size"] == SMALL.pop_size
    assert out["ratio"] == pytest.approx(out["beats_per_s"] / out["numpy_beats_per_s"])
    assert out["seconds_per_beat"] == pytest.approx(1.0 / out["beats_per_s"])


# ---------------------------------------------------------------------------------
# static sizes vs traced numbers
# ---------------------------------------------------------------------------------
def test_gaconfig__splits_into_static_sizes_and_traced_params():
    cfg = ga.GAConfig(pop_size=20, crossover_rate=0.5, swap_rate=0.1, inversion_rate=0.2, miss_penalty_s=7.0)
    assert cfg.params == ga.GAParams(0.5, 0.1, 0.2, 7.0)
    assert cfg.sizes == ga.GASizes(pop_size=20)
    assert not hasattr(cfg.sizes, "swap_rate")  # the programs cannot read a rate from their key
    assert ga.GAConfig(swap_rate=0.9, miss_penalty_s=1.0).sizes == ga.GAConfig().sizes
    assert ga.GAConfig().params == ga.DEFAULT_PARAMS
    assert cfg.evaluations_per_beat == cfg.sizes.evaluations_per_beat == 20 + 300 * 18


@pytest.mark.parametrize("field, value", [
    ("crossover_rate", 1.5), ("swap_rate", -0.1), ("inversion_rate", True), ("miss_penalty_s", float("nan")),
    ("miss_penalty_s", -1.0),
])
def test_gaparams__bad_number_raises_value_error_naming_it(field, value):
    bad = ga.DEFAULT_PARAMS._replace(**{field: value})
    with pytest.raises(ValueError, match=field):
        ga.check_params(bad)
    with pytest.raises(ValueError, match=field):  # before anything compiles
        plan_run("ga", jax.random.PRNGKey(0), _layout(1), _params(), SMALL, planner_params=bad)


def test_sweeping_rates_and_miss_penalty_does_not_recompile(monkeypatch):
    # count the traces of the GA's fitness: any (re)trace of a GA program calls it
    traces = []
    real = ga.planner.population_fitness

    def counted(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(ga.planner, "population_fitness", counted)
    params, layout = _params(60.0), _layout()  # at 60 mm/s plans lose items: the penalty matters
    stream = _layout(3, seed=7, stream=True)
    jax.eval_shape(lambda: ga.plan_beat(jax.random.PRNGKey(0), layout[0], params, SMALL.sizes, SMALL.params))
    assert traces  # the counter sees traces (eval_shape traces without compiling)
    key = jax.random.PRNGKey(8)
    sweep = [ga.GAParams(0.9, 0.3, 0.3, 100.0), ga.GAParams(0.0, 0.0, 0.0, 100.0),
             ga.GAParams(1.0, 1.0, 1.0, 3.0), ga.GAParams(0.5, 0.7, 0.1, 0.0)]
    # the first calls compile the single and continuous programs of SMALL (if not yet)
    first = plan_run("ga", key, layout, params, SMALL, planner_params=sweep[0])
    plan_run("ga", key, stream, params, SMALL, "continuous", planner_params=sweep[0])
    n_traced = len(traces)
    results = [plan_run("ga", key, layout, params, SMALL, planner_params=p) for p in sweep[1:]]
    results += [plan_run("ga", key, stream, params, SMALL, "continuous", planner_params=p) for p in sweep[1:]]
    # a config that differs only in its numbers shares the programs too
    results.append(plan_run("ga", key, layout, params, dataclasses.replace(SMALL, swap_rate=0.8,
                                                                            miss_penalty_s=5.0)))
    assert len(traces) == n_traced
    # ... and the numbers are live: other rates, other plans; the penalty is the one given
    assert not np.array_equal(results[0].aux["perm"], first.aux["perm"])
    for res, p in zip(results[:3], sweep[1:], strict=True):
        np.testing.assert_allclose(res.fitness, res.beat_time_s + p.miss_penalty_s * res.misses, atol=1e-9)
    assert np.any(first.misses > 0)


def test_ga_params_default_to_the_configs_and_match_explicit_ones():
    params, layout = _params(), _layout()
    res = plan_run("ga", jax.random.PRNGKey(1), layout, params, SMALL, planner_params=SMALL.params)
    again = plan_run("ga", jax.random.PRNGKey(1), layout, params, SMALL)
    for a, b in zip(jax.tree_util.tree_leaves(res), jax.tree_util.tree_leaves(again), strict=True):
        np.testing.assert_array_equal(a, b)


# ---------------------------------------------------------------------------------
# the planner interface
# ---------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _FixedConfig:
    beat_batch: int = 8
    unroll: int = 1


def _index_order(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait):
    """A planner that picks in index order (= x order at the beat's start: FS)."""
    n = items_xy.shape[0]
    return Plan(jnp.arange(n, dtype=jnp.int32), jnp.zeros((), params.belt_speed_mm_s.dtype), {})


INDEX_ORDER = Planner("index_order", _index_order, _FixedConfig, _FixedConfig(), "picks in index order")


def test_registry__ga_is_registered_and_lookups_fail_clearly():
    assert get_planner("ga") is PLANNERS["ga"] and get_planner(PLANNERS["ga"]) is PLANNERS["ga"]
    assert PLANNERS["ga"].config_type is ga.GAConfig and PLANNERS["ga"].default_config == ga.GAConfig()
    assert get_planner(INDEX_ORDER) is INDEX_ORDER  # an unregistered planner works by object
    with pytest.raises(ValueError, match="planner must be one of"):
        get_planner("nope")
    with pytest.raises(ValueError, match="already taken"):
        register_planner(PLANNERS["ga"])
    with pytest.raises(ValueError, match="already a registered policy"):
        register_planner(dataclasses.replace(INDEX_ORDER, name="greedy"))
    with pytest.raises(ValueError, match="name"):
        register_planner(dataclasses.replace(INDEX_ORDER, name="Bad Name"))
    with pytest.raises(ValueError, match="beat_batch"):
        register_planner(Planner("no_sizes", _index_order, dict, {}, ""))
    assert configure("ga", pop_size=20, generations=None) == ga.GAConfig(pop_size=20)
    assert len(source_hash(PLANNERS["ga"].modules)) == 64  # its modules exist (sweep cache keys)


def test_plan_run__a_custom_planner_is_replayed_by_the_engine():
    params = _params()
    layout = _layout(K, seed=6)
    res = plan_run(INDEX_ORDER, jax.random.PRNGKey(0), layout, params)
    assert isinstance(res, PlanResult) and res.priority.shape == (K, SCENE.items_per_beat)
    fs = _sim(layout, params, "fs")
    np.testing.assert_allclose(res.beat_time_s, fs.beat_time_s, atol=1e-9)
    np.testing.assert_array_equal(res.misses, fs.misses)
    np.testing.assert_allclose(res.strokes_mm, fs.strokes_mm, atol=1e-6)
    stream = _layout(3, seed=7, stream=True)
    cont = plan_run(INDEX_ORDER, jax.random.PRNGKey(0), stream, params, mode="continuous")
    want = simulate_run_jit(stream, params, cont.priority, policy="order", mode="continuous")
    np.testing.assert_allclose(cont.beat_time_s, want.beat_time_s, atol=1e-9)
    wrong = dataclasses.replace(INDEX_ORDER, plan_beat=lambda *a, **k: Plan(jnp.zeros(3, jnp.int32), 0.0, {}))
    with pytest.raises(ValueError, match="index_order.*priority"):
        plan_run(wrong, jax.random.PRNGKey(0), layout, params)


def test_single_beat_kernel__is_plan_run_per_example(planned):
    # the per-beat function the sweeps batch themselves (batch_apply, shared params + GA numbers)
    params, layout, res = planned
    keys = np.asarray(jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(1), i))(np.arange(K)))
    out = batch_apply(single_beat_kernel("ga", SMALL), (keys, layout),
                      (params, resolve_params("ga", SMALL, np.float64)), chunk_size=SMALL.beat_batch)
    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(res), strict=True):
        np.testing.assert_array_equal(a, b)
    # plan_and_replay is that per-beat function with the planner's static part and numbers
    one = jax.eval_shape(lambda: plan_and_replay("ga", keys[0], layout[0], params, SMALL.sizes, SMALL.params,
                                                 wait=False))[0]
    assert one.priority.shape == (SCENE.items_per_beat,) and one.misses.dtype == jnp.int32
