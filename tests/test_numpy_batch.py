"""The vectorized NumPy baseline of ``deltasort bench`` against the JAX engine."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from deltasort_jax.baselines.numpy_batch import simulate_single_beats_numpy
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params

SCENE = Scene()
RUNS = 200  # the batch shape of tests/test_reference.py: the engine is compiled once


@pytest.mark.parametrize("policy", ["fs", "greedy_nc", "greedy"])
@pytest.mark.parametrize(("order", "speed", "lam"), [("bottom_to_top", 7.0, 100.0), ("top_to_bottom", 9.0, 400.0),
                                                     ("bottom_to_top", 40.0, 50.0)])
def test_numpy_batch__matches_the_engine_in_float64(policy, order, speed, lam, engine):
    p = make_params(SCENE, order, speed, lam, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(31), SCENE, RUNS, dtype=np.float64))
    got = simulate_single_beats_numpy(lay, p, policy)
    prio = np.broadcast_to(np.arange(SCENE.items_per_beat), (RUNS, 1, SCENE.items_per_beat))
    eng = engine.batch(lay[:, None], engine.stack_params([p] * RUNS), prio, policy=policy, mode="single")
    assert got["beat_time_s"].shape == (RUNS,) and got["items"].shape == (RUNS, SCENE.items_per_beat)
    np.testing.assert_array_equal(got["items"], np.asarray(eng.events.item)[:, 0])
    np.testing.assert_allclose(got["beat_time_s"], np.asarray(eng.beat_time_s)[:, 0], rtol=1e-12)
    np.testing.assert_array_equal(got["misses"], np.asarray(eng.misses)[:, 0])
    if speed > 20:
        assert got["misses"].sum() > 0


def test_numpy_batch__keeps_float32_and_stays_close_to_float64():
    lay64 = np.asarray(random_beats(jax.random.PRNGKey(32), SCENE, 50, dtype=np.float64))
    p64 = make_params(SCENE, "top_to_bottom", 7.0, dtype=np.float64)
    p32 = make_params(SCENE, "top_to_bottom", 7.0, dtype=np.float32)
    r64 = simulate_single_beats_numpy(lay64, p64, "greedy")
    r32 = simulate_single_beats_numpy(lay64.astype(np.float32), p32, "greedy")
    assert r32["beat_time_s"].dtype == np.float32 and r64["beat_time_s"].dtype == np.float64
    np.testing.assert_allclose(r32["beat_time_s"], r64["beat_time_s"], rtol=1e-4)
    assert (r32["items"] == r64["items"]).all(axis=1).mean() >= 0.9  # rare near-ties may flip


def test_numpy_batch__rejects_bad_policy_and_shapes():
    p = make_params(SCENE, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(33), SCENE, 2, dtype=np.float64))
    with pytest.raises(ValueError, match="policy"):
        simulate_single_beats_numpy(lay, p, "order")
    with pytest.raises(ValueError, match="slots_mm"):
        simulate_single_beats_numpy(lay[:, :59], p, "fs")
    with pytest.raises(ValueError, match="layouts"):
        simulate_single_beats_numpy(lay[0], p, "fs")
