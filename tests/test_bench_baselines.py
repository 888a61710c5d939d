"""The bench's fast baselines agree with the engine: the DEAP GA's population fitness,
the continuous-mode NumPy simulator, and the bench's options (validated before work)."""

from __future__ import annotations

import random

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.baselines import ga_deap
from deltasort_jax.baselines.numpy_continuous import simulate_continuous_runs_numpy
from deltasort_jax.engine.simulate import simulate_beat, simulate_run
from deltasort_jax.model.layouts import random_beats, random_layouts
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.planners.ga import GAConfig, ranks_of
from deltasort_jax.studies import bench

SCENE = Scene()


@jax.jit
def _order_batch(items_xy, params, ranks):
    return simulate_beat(items_xy, params, "order", priority=ranks, wait=False)


@pytest.mark.parametrize("speed", [7.0, 40.0])
def test_deap_fitness__equals_the_engines_plan_batch(speed):
    params = make_params(SCENE, "bottom_to_top", speed, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(41), SCENE, 2, dtype=np.float64))
    rng = np.random.default_rng(1)
    perms = np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(40)])
    ranks = jax.vmap(ranks_of)(jnp.asarray(perms, jnp.int32)).T
    for items in lay:
        fit, bt, miss = ga_deap.plans_fitness_numpy(perms, items, params, 100.0)
        res = _order_batch(items, params, ranks)
        np.testing.assert_allclose(bt, np.asarray(res.beat_time_s), rtol=1e-12)
        np.testing.assert_array_equal(miss, np.asarray(res.misses))
        np.testing.assert_allclose(fit, bt + 100.0 * miss)
    if speed > 20:
        assert miss.sum() > 0


def test_numpy_continuous__equals_the_engine():
    policy = "greedy"  # fs and greedy_nc share every line but the cost (tests/test_numpy_batch.py)
    runner = jax.jit(jax.vmap(lambda lay, p: simulate_run(lay, p, policy, "continuous"), in_axes=(0, None)))
    lay = np.asarray(random_layouts(jax.random.PRNGKey(42), SCENE, 6, 4, True, dtype=np.float64))
    for speed in (7.0, 30.0):  # 30 mm/s: items are lost and slots stay empty
        params = make_params(SCENE, "top_to_bottom", speed, dtype=np.float64)
        got = simulate_continuous_runs_numpy(lay, params, policy)
        eng = runner(lay, params)
        np.testing.assert_array_equal(got["items"], np.asarray(eng.events.item))
        np.testing.assert_allclose(got["beat_time_s"], np.asarray(eng.beat_time_s), rtol=1e-12)
        np.testing.assert_allclose(got["t_end_s"], np.asarray(eng.t_end_s), rtol=1e-12)
        np.testing.assert_array_equal(got["misses"], np.asarray(eng.misses))
        if speed > 20:
            assert got["misses"].sum() > 0


def test_numpy_continuous__keeps_float32_and_rejects_bad_input():
    lay = np.asarray(random_layouts(jax.random.PRNGKey(43), SCENE, 2, 2, True, dtype=np.float32))
    p32 = make_params(SCENE, dtype=np.float32)
    assert simulate_continuous_runs_numpy(lay, p32, "greedy_nc")["beat_time_s"].dtype == np.float32
    with pytest.raises(ValueError, match="policy"):
        simulate_continuous_runs_numpy(lay, p32, "order")
    with pytest.raises(ValueError, match="layouts"):
        simulate_continuous_runs_numpy(lay[0], p32, "fs")


def test_deap_ga__plans_replay_and_leave_the_random_state_alone():
    config = GAConfig(pop_size=12, generations=6)
    params = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(44), SCENE, 2, dtype=np.float64))
    random.seed(5)
    before = random.random()
    random.seed(5)
    a = ga_deap.plan_beats(3, lay, params, config)
    assert random.random() == before  # DEAP's draws did not touch the caller's stream
    b = ga_deap.plan_beats(3, lay, params, config)
    np.testing.assert_array_equal(a["perm"], b["perm"])  # reproducible from the seed
    assert a["history"].shape == (2, 6) and np.all(np.diff(a["history"], axis=1) <= 0)
    for k in range(2):
        assert sorted(a["perm"][k].tolist()) == list(range(SCENE.items_per_beat))
        res = _order_batch(lay[k], params, ranks_of(jnp.asarray(a["perm"][k], jnp.int32))[:, None])
        assert float(res.beat_time_s[0]) == pytest.approx(a["beat_time_s"][k], rel=1e-12)
        assert a["fitness"][k] == pytest.approx(a["beat_time_s"][k] + 100.0 * a["misses"][k], rel=1e-12)


def test_bench__options_checked_before_work_and_gpu_defaults():
    with pytest.raises(ValueError, match="mode"):
        bench.run_bench(SCENE, "ga", 4, mode="continuous")
    with pytest.raises(ValueError, match="mode"):
        bench.run_bench(SCENE, "greedy", 4, mode="stream")
    with pytest.raises(ValueError, match="beats"):
        bench.run_bench(SCENE, "greedy", 4, mode="continuous", beats=0)
    with pytest.raises(ValueError, match="python_beats"):
        bench.run_bench(SCENE, "ga", 4, python_beats=5)
    assert bench.default_batch("greedy", "single", "cpu") == 4096
    assert bench.default_batch("greedy", "single", "gpu") == 262_144
    assert bench.default_batch("fs", "continuous", "gpu") == 65_536
    assert bench.default_batch("ga", "single", "gpu") == 16_384
    info = bench.device_info()
    assert info["platform"] == jax.devices()[0].platform and isinstance(info["device_kind"], str)



def test_interleaved_best__times_each_function_round_robin():
    calls = []
    fns = {"a": lambda: calls.append("a"), "b": lambda: calls.append("b")}
    best, _ = bench.interleaved_best(fns, 3)
    assert calls == ["a", "b"] + ["a", "b"] * 3  # one untimed call each, then the rounds
    assert set(best) == {"a", "b"} and all(0 <= v < 1 for v in best.values())
    calls.clear()
    bench.interleaved_best(fns, 2, warm=("a",))  # "a" was already called: no untimed call
    assert calls == ["b"] + ["a", "b"] * 2
