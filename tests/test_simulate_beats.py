"""simulate_beats (item-major batches of single beats) equals the vmapped one-beat engine,
on its fast reachability path and on its fallback; batch_apply runs it per device."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.engine.simulate import _EXACT_LANES, simulate_beat, simulate_beats, sure_reach_x
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.motion import reachable
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime.evaluate import broadcast_params, single_beats, stack_params
from deltasort_jax.runtime.parallel import batch_apply

SCENE = Scene()


def _vmapped(layouts, params, policy, priority):
    one = lambda xy, p, pr: simulate_beat(xy, p, policy, priority=pr, wait=False)  # noqa: E731
    return jax.jit(jax.vmap(one))(layouts, params, priority)


def _assert_same(got, want, rtol=1e-6):
    np.testing.assert_array_equal(np.asarray(got.events.item), np.asarray(want.events.item))
    np.testing.assert_array_equal(np.asarray(got.misses), np.asarray(want.misses))
    for name in ("beat_time_s", "strokes_mm"):
        np.testing.assert_allclose(np.asarray(getattr(got, name)), np.asarray(getattr(want, name)), rtol=rtol)
    for name in ("t_start", "t_pick", "pick_xy", "place_xy"):
        np.testing.assert_allclose(np.asarray(getattr(got.events, name)), np.asarray(getattr(want.events, name)),
                                   rtol=rtol, atol=1e-4)
    np.testing.assert_allclose(np.asarray(got.lost_t), np.asarray(want.lost_t), rtol=rtol)
    np.testing.assert_allclose(np.asarray(got.robot_xy), np.asarray(want.robot_xy), rtol=rtol)


@pytest.mark.parametrize("policy", ["greedy", "fs", "order"])
def test_simulate_beats__equals_the_vmapped_engine_with_per_beat_params(policy):
    # three belt speeds (the fast one loses items) and both placement orders, per beat
    b = 36
    layouts = np.asarray(random_beats(jax.random.PRNGKey(3), SCENE, b, dtype=jnp.float32))
    speeds = np.repeat([7.0, 20.0, 40.0], b // 3)
    orders = ["bottom_to_top", "top_to_bottom"] * (b // 2)
    params = stack_params([make_params(SCENE, o, v, dtype=np.float32) for o, v in zip(orders, speeds, strict=True)])
    rng = np.random.default_rng(0)
    priority = np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(b)]).astype(np.int32)
    got = jax.jit(lambda xy, p, pr: simulate_beats(xy, p, policy, priority=pr))(layouts, params, priority)
    want = _vmapped(layouts, params, policy, priority)
    assert int(np.sum(want.misses)) > 0  # the lost-item path is exercised
    _assert_same(got, want)


def test_simulate_beats__fallback_when_items_crowd_x_min():
    # every beat squeezed towards x_min, unsorted: the exact test of every lane runs
    b = 12
    layouts = np.array(random_beats(jax.random.PRNGKey(4), SCENE, b, dtype=jnp.float32))
    x = layouts[..., 0]
    layouts[..., 0] = SCENE.x_min_mm + 1.0 + (x - x.min()) * 0.05
    layouts = layouts[:, np.random.default_rng(1).permutation(SCENE.items_per_beat)]
    params = make_params(SCENE, "bottom_to_top", 20.0, dtype=np.float32)
    pb = broadcast_params(params, b)
    got = jax.jit(lambda xy, p: simulate_beats(xy, p, "greedy"))(layouts, params)
    want = _vmapped(layouts, pb, "greedy", np.broadcast_to(np.arange(SCENE.items_per_beat), (b, 60)))
    assert int(np.sum(want.misses)) > 0
    _assert_same(got, want)


def test_sure_reach_x__items_beyond_it_are_reachable_from_every_source():
    params = make_params(SCENE, "bottom_to_top", 30.0, dtype=np.float32)
    sources = np.concatenate([np.asarray(params.start_xy_mm)[None], np.asarray(params.slots_mm)])
    y_lo, y_hi = SCENE.belt_y_min_mm, SCENE.belt_y_max_mm
    sure = float(sure_reach_x(jnp.asarray(sources), y_lo, y_hi, params))
    assert SCENE.x_min_mm < sure < SCENE.x_max_mm
    y = np.linspace(y_lo, y_hi, 41, dtype=np.float32)
    for p in sources:
        ok = reachable(jnp.asarray(p), jnp.full(y.shape, np.nextafter(np.float32(sure), np.float32(1e9))), y, params)
        assert bool(jnp.all(ok))
    # and the band it leaves to the exact test is thin: a few mm at 30 mm/s
    assert sure - SCENE.x_min_mm < 30.0
    assert _EXACT_LANES % 16 == 0


def test_batch_apply_batched__equals_single_beats_padded_and_sharded():
    # 21 beats in chunks of 8 (the last one padded), each chunk cut over the devices
    n_dev = len(jax.local_devices())
    layouts = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 21, dtype=jnp.float32))
    params = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float32)
    fn = lambda lay, p: simulate_beats(lay, p, "greedy").beat_time_s  # noqa: E731
    two = batch_apply(fn, (layouts,), (params,), chunk_size=8, devices=n_dev, vectorize="batched")
    ref = single_beats(layouts, broadcast_params(params, 21), "greedy").beat_time_s
    np.testing.assert_allclose(two, ref, rtol=1e-6)


def test_batch_apply__refuses_an_unknown_vectorize():
    with pytest.raises(ValueError, match="vectorize"):
        batch_apply(lambda x: x, (np.zeros(3),), vectorize="items")
