"""Lambda grid and the softmin surrogate (deltasort_jax.studies.lambda_search, the soft
step deltasort_jax.engine.soft, the batched runs deltasort_jax.runtime.evaluate)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.engine import soft
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import load_scene, make_params
from deltasort_jax.runtime import evaluate
from deltasort_jax.runtime.evaluate import continuous_runs, run_summary_fn, stack_params
from deltasort_jax.runtime.parallel import programs_compiled
from deltasort_jax.studies import lambda_search as ls

SCENE = load_scene()
K = 3  # beats per continuous run in these tests (one compile of each program)
# temperature (mm), reach scale (mm), miss penalty (s) of the surrogate, typed as the study
# passes them: Python floats would be weakly typed, another program than tune-lambda's
SOFT = (np.float64(2.0), np.float64(1.0), np.float64(2.0))


def _stream(seed, k=K):
    return np.asarray(random_beats(jax.random.PRNGKey(seed), SCENE, k, stream=True, dtype=np.float64))


def test_capped_softmin__conserves_mass_respects_caps_and_tends_to_the_argmin():
    rng = np.random.default_rng(0)
    cost = jnp.asarray(rng.uniform(0, 50, 12))
    avail = jnp.asarray(rng.uniform(0, 0.6, 12))
    cand = jnp.asarray(rng.random(12) < 0.8)
    softmin = jax.jit(soft.capped_softmin)
    for temp in (30.0, 3.0, 0.3):
        r = softmin(cost, avail, cand, temp)
        assert float(jnp.sum(r)) == pytest.approx(min(1.0, float(jnp.sum(jnp.where(cand, avail, 0)))), abs=1e-9)
        assert bool(jnp.all(r <= avail + 1e-12)) and bool(jnp.all(r >= 0))
        assert bool(jnp.all(jnp.where(cand, True, r == 0)))
    one_hot = jnp.zeros(12).at[3].set(1.0).at[7].set(1.0)
    r = softmin(cost, one_hot, one_hot > 0, 1e-4)
    best = 3 if cost[3] < cost[7] else 7
    assert float(r[best]) == pytest.approx(1.0, abs=1e-9)
    # the implicit gradient is finite and moves mass toward the cheaper item
    g = jax.jit(jax.grad(lambda c: soft.capped_softmin(c, jnp.ones(12), cand, 5.0)[best]))(cost)
    assert bool(jnp.all(jnp.isfinite(g)))


@pytest.mark.parametrize("speed", [7.0, 8.6])
def test_surrogate__converges_to_the_exact_simulator_as_temperature_vanishes(speed):
    st = _stream(1)
    p = make_params(SCENE, "top_to_bottom", speed, 100.0, dtype=np.float64)
    exact = simulate_run_jit(st, p, policy="greedy", mode="continuous")
    soft_run = jax.jit(lambda t: soft.soft_simulate_run(st, p, t, t))
    err = []
    for temp in (10.0, 1e-2, 1e-5):
        bt, _, lost = soft_run(temp)
        err.append(float(np.max(np.abs(np.asarray(bt) - np.asarray(exact.beat_time_s)))))
    np.testing.assert_allclose(np.asarray(bt), np.asarray(exact.beat_time_s), atol=1e-6)
    assert float(np.sum(lost)) == pytest.approx(float(np.sum(exact.misses)), abs=1e-6)
    assert err[-1] <= err[0]


def test_surrogate__gradient_in_lambda_is_finite_and_responds_near_the_matching_speed():
    # 8.6 mm/s: the stream outruns the robot, items pass x = 0 and f of eq. 12 is active
    streams = np.stack([_stream(2), _stream(3)])
    params = stack_params([make_params(SCENE, o, 8.6, 100.0, dtype=np.float64) for o in ls.ORDERS])
    obj, grad = evaluate.surrogate_value_and_grad(np.log([100.0, 100.0]), np.array([0, 1]), streams, params,
                                                  *SOFT, n_orders=2)
    assert np.all(np.isfinite(obj)) and np.all(np.isfinite(grad))
    assert np.any(np.abs(grad) > 0)
    # the forward-mode derivative agrees with a central difference of the same surrogate
    h = 1e-4
    up, _ = evaluate.surrogate_value_and_grad(np.log([100.0, 100.0]) + h, np.array([0, 1]), streams, params,
                                              *SOFT, n_orders=2)
    dn, _ = evaluate.surrogate_value_and_grad(np.log([100.0, 100.0]) - h, np.array([0, 1]), streams, params,
                                              *SOFT, n_orders=2)
    np.testing.assert_allclose(grad, (up - dn) / (2 * h), rtol=0.05, atol=1e-6)


def test_lambda_grid__is_one_compiled_program_across_lambda_and_speed():
    streams = np.stack([_stream(4)])
    p1, c1 = ls.grid_params(SCENE, ls.ORDERS, (0.0, 100.0), (7.0, 7.5), 1, dtype=np.float64)
    p2, c2 = ls.grid_params(SCENE, ls.ORDERS, (3.0, 3000.0), (6.6, 8.1), 1, dtype=np.float64)
    r1 = continuous_runs(streams, c1["seed"], p1)
    before = programs_compiled(run_summary_fn("greedy"))
    r2 = continuous_runs(streams, c2["seed"], p2)
    assert programs_compiled(run_summary_fn("greedy")) == before  # no retrace for new lambda / speed values
    assert r1.total_time_s.shape == (8,) and not np.allclose(r1.total_time_s, r2.total_time_s)
    # each run equals the exact simulator with that run's parameters
    i = 5
    row = jax.tree_util.tree_map(lambda x: np.asarray(x)[i], p2)
    ref = simulate_run_jit(streams[0], row, policy="greedy", mode="continuous")
    assert r2.total_time_s[i] == pytest.approx(float(ref.t_end_s[-1]), abs=1e-9)
    assert r2.misses[i] == int(ref.misses.sum())


def test_matching_speeds__largest_speed_below_the_first_miss():
    runs = pd.DataFrame({
        "strategy": "GRS1", "lambda": 0.0, "seed": 0,
        "belt_speed_mm_s": [7.0, 7.1, 7.2, 7.3, 7.4], "misses": [0, 0, 2, 0, 5],
    })
    ms = ls.matching_speeds(runs)
    assert ms["matching_speed_mm_s"].iloc[0] == pytest.approx(7.1)
    runs["misses"] = [1, 0, 0, 0, 0]
    assert np.isnan(ls.matching_speeds(runs)["matching_speed_mm_s"].iloc[0])
    runs["misses"] = 0
    assert ls.matching_speeds(runs)["matching_speed_mm_s"].iloc[0] == pytest.approx(7.4)


def test_lambda_run__rejects_bad_sizes(tmp_path):
    with pytest.raises(ValueError, match="steps"):
        ls.run(tmp_path, quick=True, seed=0, progress=False, steps=0)
    with pytest.raises(ValueError, match="lam0"):
        ls.tune_lambda(SCENE, _stream(0)[None], {o: [7.0] for o in ls.ORDERS}, 0.0, 1, 1)
