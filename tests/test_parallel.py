"""batch_apply: chunked, padded, sharded evaluation equals a plain vmap; its ladder of
chunk widths shares compiled programs between batch sizes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.engine.simulate import simulate_beat
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime.parallel import (
    batch_apply,
    chunk_ladder,
    chunk_plan,
    concurrent_map,
    concurrent_workers,
    programs_compiled,
)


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


def test_chunk_ladder__powers_of_two_times_the_devices_up_to_the_chunk_size():
    assert chunk_ladder(256, 1) == (1, 2, 4, 8, 16, 32, 64, 128, 256)
    assert chunk_ladder(30, 4) == (4, 8, 16, 32)
    assert chunk_ladder(100, 2, min_chunk=16) == (16, 32, 64, 100)
    assert chunk_ladder(256, 2, min_chunk=256) == (256,)
    assert [chunk_plan(t, 256, 1) for t in (1, 3, 5, 100, 256, 1000)] == [1, 4, 8, 128, 256, 256]


def _xy_norm(xy, scale):
    return jnp.sqrt(jnp.sum(xy**2)) * scale


def test_batch_apply__sizes_on_one_rung_share_a_program_and_padding_changes_nothing():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(40, 2))
    scale = np.float64(2.0)
    full = batch_apply(_xy_norm, (xy[:8],), (scale,), chunk_size=32)  # rung 8, no padding
    n = programs_compiled(_xy_norm)
    for b in (5, 6, 7):  # the same rung, padded: no new program, the same values
        np.testing.assert_array_equal(batch_apply(_xy_norm, (xy[:b],), (scale,), chunk_size=32), full[:b])
    assert programs_compiled(_xy_norm) == n
    seen = []
    out = batch_apply(_xy_norm, (xy,), (scale,), chunk_size=16, min_chunk=16, progress=seen.append)
    np.testing.assert_allclose(out, np.sqrt(np.sum(xy**2, axis=1)) * scale, rtol=1e-15)
    assert seen == [16, 16, 8]


def test_batch_apply__sequential_map_equals_the_unbatched_function():
    scene = Scene()
    params = make_params(scene, "top_to_bottom", 7.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(3), scene, 5))
    one = jax.jit(_beat_time)
    direct = np.array([float(one(x, params)) for x in lay])
    got = batch_apply(_beat_time, (lay,), (params,), chunk_size=4, vectorize=False, devices=1)
    np.testing.assert_array_equal(got, direct)


def _square(v):
    return v * v


def _square_sum(job):
    """A job with a compiled program per chunk width (batch_apply of one function)."""
    n, scale = job
    x = np.arange(n, dtype=np.float64) * scale
    return float(batch_apply(_square, (x,), chunk_size=4).sum())


def test_concurrent_map__equals_the_loop_in_order_and_raises_the_first_error(monkeypatch):
    jobs = [(n, s) for n in (3, 5, 8) for s in (0.5, 2.0)]
    seen = []
    out = concurrent_map(_square_sum, jobs, workers=2, on_result=lambda i, r: seen.append((i, r)))
    loop = [_square_sum(j) for j in jobs]
    assert out == loop
    assert seen == list(enumerate(loop))  # in the jobs' order, each once
    assert concurrent_map(_square_sum, jobs, workers=1) == loop

    def fails(job):
        if job == 2:
            raise RuntimeError("job 2 failed")
        return job

    with pytest.raises(RuntimeError, match="job 2 failed"):
        concurrent_map(fails, range(5), workers=2)
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        concurrent_map(fails, range(2), workers=0)
    monkeypatch.setenv("DELTASORT_JOBS", "1")
    assert concurrent_workers() == 1
    monkeypatch.setenv("DELTASORT_JOBS", "two")
    with pytest.raises(ValueError, match="DELTASORT_JOBS must be an integer >= 1, got 'two'"):
        concurrent_workers()


def test_cli__a_bad_deltasort_jobs_is_an_error_before_anything_runs(monkeypatch, capsys):
    from deltasort_jax.cli.main import main

    monkeypatch.setenv("DELTASORT_JOBS", "0")
    assert main(["scene"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "deltasort: error: DELTASORT_JOBS must be an integer >= 1, got '0'"
