"""The GA's fast paths: the pointer form of the fitness (single beats) equals the full
simulation, falls back to it where it would not be exact, and the row-batched PMX makes
the same children as the per-individual one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.engine.simulate import simulate_beat
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.planners import ga
from deltasort_jax.planners.ga.operators import inverse_rows, inversion_rows, pmx_rows
from deltasort_jax.planners.ga.planner import pointer_fitness, pointer_form_exact

SCENE = Scene()
CFG = ga.GAConfig(pop_size=40, generations=1, fitness="pointer")  # the default form


@jax.jit
def _scan_fitness(pop, items, params):
    res = simulate_beat(items, params, "order", priority=jax.vmap(ga.ranks_of)(pop).T, wait=False)
    return res.beat_time_s + 100.0 * res.misses.astype(res.beat_time_s.dtype)


_pointer = jax.jit(lambda pop, items, params: pointer_fitness(pop, items, params, CFG.params))
_population = jax.jit(lambda pop, items, params: ga.population_fitness(pop, items, params, CFG.sizes, CFG.params,
                                                                       wait=False))


def _pops(n_plans, seed):
    rng = np.random.default_rng(seed)
    return jnp.asarray(np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(n_plans)]), jnp.int32)


@pytest.mark.parametrize(("order", "speed"), [("bottom_to_top", 7.0), ("top_to_bottom", 40.0)])
def test_pointer_fitness__equals_the_full_simulation(order, speed):
    pops = _pops(200, 3)
    # bit for bit, float32 included: the pointer form computes the moves with the
    # engine's own expressions (written by hand, XLA fused them differently: 5 % of the
    # plans ended 1-2 ulp apart, which steered the GA's search elsewhere)
    for dtype in (np.float64, np.float32):
        params = make_params(SCENE, order, speed, dtype=dtype)
        assert bool(pointer_form_exact(params))
        items = jnp.asarray(random_beats(jax.random.PRNGKey(int(speed)), SCENE, 1, dtype=dtype))[0]
        want = np.asarray(_scan_fitness(pops, items, params))
        got = np.asarray(_pointer(pops, items, params))
        np.testing.assert_array_equal(got, want)
        # population_fitness takes the pointer form here
        np.testing.assert_array_equal(np.asarray(_population(pops, items, params)), got)
        if speed > 20:
            assert want.max() > 100.0  # plans that lose items are penalised in both forms


def test_population_fitness__falls_back_where_the_pointer_form_is_not_exact(monkeypatch):
    from deltasort_jax.planners.ga import planner

    params = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    # no dwell and a low bow: a slot can follow the previous one faster than the deadlines move
    f64 = lambda v: np.asarray(v, np.float64)  # noqa: E731
    fast = params._replace(pick_dwell_s=f64(0.0), place_dwell_s=f64(0.0), h_mm=f64(1.0), corner_radius_mm=f64(0.5))
    assert not bool(pointer_form_exact(fast)) and bool(pointer_form_exact(params))
    pops = _pops(12, 4)
    items = jnp.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 1, dtype=np.float64))[0]
    # the pointer form agrees with the full one on random plans even where its condition
    # fails (the condition is sufficient, not necessary), so mark which form ran: a
    # pointer form one second off
    real = planner.pointer_fitness
    monkeypatch.setattr(planner, "pointer_fitness", lambda *a, **k: real(*a, **k) + 1.0)
    fitness = jax.jit(lambda pop, items, params: planner.population_fitness(pop, items, params, CFG.sizes,
                                                                            CFG.params, wait=False))
    for p, offset in ((fast, 0.0), (params, 1.0)):
        np.testing.assert_array_equal(np.asarray(fitness(pops, items, p)),
                                      np.asarray(_scan_fitness(pops, items, p)) + offset)


def test_pmx_rows__same_children_as_pmx():
    n, c = SCENE.items_per_beat, 64
    p1, p2 = _pops(c, 6), _pops(c, 7)
    cuts = jax.random.randint(jax.random.PRNGKey(8), (c, 2), 0, n)
    want = jax.jit(jax.vmap(ga.pmx))(p1, p2, cuts[:, 0], cuts[:, 1])
    got = jax.jit(pmx_rows)(p1, p2, cuts[:, 0], cuts[:, 1])
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_pmx_rows__given_the_parents_ranks_and_the_row_operators():
    n, c = SCENE.items_per_beat, 64
    p1, p2 = _pops(c, 9), _pops(c, 10)
    cuts = jax.random.randint(jax.random.PRNGKey(11), (c, 4), 0, n)
    want = jax.vmap(ga.pmx)(p1, p2, cuts[:, 0], cuts[:, 1])
    ranks = jax.vmap(ga.ranks_of)(p1)
    np.testing.assert_array_equal(np.asarray(inverse_rows(p1)), np.asarray(ranks))
    np.testing.assert_array_equal(np.asarray(pmx_rows(p1, p2, cuts[:, 0], cuts[:, 1], ranks)), np.asarray(want))
    np.testing.assert_array_equal(np.asarray(inversion_rows(p1, cuts[:, 2], cuts[:, 3])),
                                  np.asarray(jax.vmap(ga.inversion_mutation)(p1, cuts[:, 2], cuts[:, 3])))


def test_plan_beat__the_pointer_and_the_full_fitness_plan_the_same_beats():
    sizes = dict(pop_size=24, generations=15)
    params = make_params(SCENE, "top_to_bottom", 7.0, dtype=np.float32)
    items = jnp.asarray(random_beats(jax.random.PRNGKey(12), SCENE, 4, dtype=np.float32))
    keys = jax.random.split(jax.random.PRNGKey(13), 4)
    out = {}
    for form in ("pointer", "full"):
        cfg = ga.GAConfig(fitness=form, **sizes)
        fn = jax.jit(jax.vmap(lambda k, xy, cfg=cfg: ga.plan_beat(k, xy, params, cfg.sizes, cfg.params, wait=False)))
        out[form] = [np.asarray(a) for a in fn(keys, items)]
    for got, want in zip(out["pointer"], out["full"], strict=True):  # plans, best fitness, history
        np.testing.assert_array_equal(got, want)
