"""simulate_beats (item-major batches of single beats) equals the vmapped one-beat engine,
on its fast reachability path and on its fallback; batch_apply runs it per device."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.engine.policies import POLICIES, register_policy
from deltasort_jax.engine.simulate import _EXACT_LANES, simulate_beat, simulate_beats, sure_reach_x
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.motion import reachable
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime.evaluate import single_beats, stack_params
from deltasort_jax.runtime.parallel import batch_apply

SCENE = Scene()


@functools.cache
def _vmapped(policy):
    one = lambda xy, p, pr: simulate_beat(xy, p, policy, priority=pr, wait=False)  # noqa: E731
    return jax.jit(jax.vmap(one))


@functools.cache
def _columns(policy):
    return jax.jit(lambda xy, p, pr: simulate_beats(xy, p, policy, priority=pr))


B = 24  # every test's batch: the programs compile once per policy for the whole file


def _per_beat_params(speeds, orders):
    return stack_params([make_params(SCENE, o, v, dtype=np.float32) for o, v in zip(orders, speeds, strict=True)])


def _identity(b):
    return np.broadcast_to(np.arange(SCENE.items_per_beat, dtype=np.int32), (b, SCENE.items_per_beat)).copy()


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


@pytest.mark.parametrize("policy", ["greedy", "order"])  # a float cost and an indexed one (FS runs as order)
def test_simulate_beats__equals_the_vmapped_engine_with_per_beat_params(policy):
    # three belt speeds (the fast one loses items) and both placement orders, per beat
    layouts = np.asarray(random_beats(jax.random.PRNGKey(3), SCENE, B, dtype=jnp.float32))
    params = _per_beat_params(np.repeat([7.0, 20.0, 40.0], B // 3), ["bottom_to_top", "top_to_bottom"] * (B // 2))
    rng = np.random.default_rng(0)
    priority = np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(B)]).astype(np.int32)
    want = _vmapped(policy)(layouts, params, priority)
    assert int(np.sum(want.misses)) > 0  # the lost-item path is exercised
    _assert_same(_columns(policy)(layouts, params, priority), want)


def test_simulate_beats__fallback_when_items_crowd_x_min():
    # every beat squeezed towards x_min, unsorted: the exact test of every lane runs
    layouts = np.array(random_beats(jax.random.PRNGKey(4), SCENE, B, dtype=jnp.float32))
    x = layouts[..., 0]
    layouts[..., 0] = SCENE.x_min_mm + 1.0 + (x - x.min()) * 0.05
    layouts = layouts[:, np.random.default_rng(1).permutation(SCENE.items_per_beat)]
    params = _per_beat_params(np.full(B, 20.0), ["bottom_to_top"] * B)
    want = _vmapped("greedy")(layouts, params, _identity(B))
    assert int(np.sum(want.misses)) > 0
    _assert_same(_columns("greedy")(layouts, params, _identity(B)), want)


def test_sure_reach_x__items_beyond_it_are_reachable_from_every_source():
    params = make_params(SCENE, "bottom_to_top", 30.0, dtype=np.float32)
    sources = np.concatenate([np.asarray(params.start_xy_mm)[None], np.asarray(params.slots_mm)])
    y_lo, y_hi = SCENE.belt_y_min_mm, SCENE.belt_y_max_mm
    sure = float(sure_reach_x(jnp.asarray(sources), y_lo, y_hi, params))
    assert SCENE.x_min_mm < sure < SCENE.x_max_mm
    # every source (rows) against items across the belt (columns) just beyond it
    y = np.linspace(y_lo, y_hi, 41, dtype=np.float32)[None, :]
    x = np.full(y.shape, np.nextafter(np.float32(sure), np.float32(1e9)))
    ok = reachable((sources[:, :1], sources[:, 1:]), x, y, params)
    assert ok.shape == (sources.shape[0], 41) and bool(jnp.all(ok))
    # and the band it leaves to the exact test is thin: a few mm at 30 mm/s
    assert sure - SCENE.x_min_mm < 30.0
    assert _EXACT_LANES % 16 == 0


def test_batch_apply_batched__equals_single_beats_padded_and_sharded():
    # 24 beats in chunks of 16 (the last one padded), each chunk cut over the devices
    n_dev = len(jax.local_devices())
    layouts = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, B, dtype=jnp.float32))
    params = _per_beat_params(np.full(B, 7.0), ["bottom_to_top"] * B)
    fn = lambda lay, p: simulate_beats(lay, p, "greedy").beat_time_s  # noqa: E731
    got = batch_apply(fn, (layouts, params), chunk_size=16, devices=n_dev, vectorize="batched")
    ref = _columns("greedy")(layouts, params, _identity(B)).beat_time_s
    np.testing.assert_allclose(got, ref, rtol=1e-6)


def test_batch_apply__refuses_an_unknown_vectorize():
    with pytest.raises(ValueError, match="vectorize"):
        batch_apply(lambda x: x, (np.zeros(3),), vectorize="items")


def test_single_beats__a_plugin_that_reduces_along_its_last_axis_runs_one_beat_per_lane():
    # a cost ranking the items by x with argsort (along the last axis): right only when the
    # last axis is the items, so a plugin runs vmapped unless it says item_major=True
    name = "rank_by_x_beats_test"
    if name not in POLICIES:
        register_policy(name, lambda view, params: jnp.argsort(jnp.argsort(view.x_mm)).astype(jnp.float32))
    assert not POLICIES[name].item_major and all(POLICIES[p].item_major for p in ("fs", "greedy", "order"))
    layouts = np.asarray(random_beats(jax.random.PRNGKey(6), SCENE, B, dtype=jnp.float32))
    params = _per_beat_params(np.full(B, 7.0), ["bottom_to_top"] * B)
    got = single_beats(layouts, params, name)
    want = single_beats(layouts, params, "fs")  # the most downstream first is FS
    np.testing.assert_array_equal(got.item, want.item)
    np.testing.assert_allclose(got.beat_time_s, want.beat_time_s, rtol=1e-6)


def test_an_item_major_plugin__runs_as_the_columns_and_equals_the_vmapped_engine():
    name = "upstream_first_beats_test"
    if name not in POLICIES:
        register_policy(name, lambda view, params: -view.x_mm, item_major=True)  # elementwise: opts in
    assert POLICIES[name].item_major
    layouts = np.asarray(random_beats(jax.random.PRNGKey(7), SCENE, B, dtype=jnp.float32))
    params = _per_beat_params(np.repeat([7.0, 40.0], B // 2), ["top_to_bottom"] * B)
    want = _vmapped(name)(layouts, params, _identity(B))
    assert int(np.sum(want.misses)) > 0  # upstream first at 40 mm/s loses items
    _assert_same(_columns(name)(layouts, params, _identity(B)), want)
