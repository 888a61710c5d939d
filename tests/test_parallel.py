"""batch_apply: chunked, padded, sharded evaluation equals a plain vmap."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from deltasort_jax.engine.simulate import simulate_beat
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime.parallel import batch_apply, chunk_plan


def _beat_time(items_xy, params):
    return simulate_beat(items_xy, params, "greedy").beat_time_s


def test_batch_apply__equals_vmap_for_any_chunking():
    scene = Scene()
    params = make_params(scene, "top_to_bottom", 7.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(1), scene, 37))
    direct = np.asarray(jax.vmap(lambda xy: _beat_time(xy, params))(jnp.asarray(lay)))
    for chunk in (5, 16, 37, 100):
        got = batch_apply(_beat_time, (lay,), (params,), chunk_size=chunk)
        # XLA may round differently at another vector width: equal to 1e-12, not bitwise
        np.testing.assert_allclose(got, direct, rtol=1e-12)


def test_batch_apply__callback_sees_every_chunk_once_and_resumes():
    scene = Scene()
    params = make_params(scene, "bottom_to_top", 7.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(2), scene, 23))
    seen = []
    batch_apply(_beat_time, (lay,), (params,), chunk_size=8,
                on_chunk=lambda lo, hi, out: seen.append((lo, hi, out)))
    assert [(lo, hi) for lo, hi, _ in seen] == [(0, 8), (8, 16), (16, 23)]
    whole = np.concatenate([o for _, _, o in seen])
    tail = batch_apply(_beat_time, (lay,), (params,), chunk_size=8, start=16)
    np.testing.assert_array_equal(tail, whole[16:])


def test_chunk_plan__is_a_multiple_of_the_devices():
    assert chunk_plan(100, 30, 4) == 32
    assert chunk_plan(3, 30, 2) == 4
