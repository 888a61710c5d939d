"""Optimal and bounding beat times (deltasort_jax.planners.assignment, the batched
evaluator deltasort_jax.runtime.evaluate, the study deltasort_jax.studies.bounds)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import load_scene, make_params
from deltasort_jax.planners import assignment
from deltasort_jax.runtime import evaluate
from deltasort_jax.studies import bounds

SCENE = load_scene()
N = SCENE.items_per_beat


def _beats(seed, k, scene=SCENE):
    return np.asarray(random_beats(jax.random.PRNGKey(seed), scene, k, dtype=np.float64))


def _params(k, order, speed, scene=SCENE, **kw):
    return evaluate.stack_params([make_params(scene, order, speed, dtype=np.float64, **kw)] * k)


def _random_plans(rng, k, n_plans):
    """(n_plans * k, N) random pick orders (ranks) for the ``order`` policy."""
    return np.stack([rng.permutation(N) for _ in range(n_plans * k)]).astype(np.int32)


def _policy_times(lay, params, rng, n_plans=8):
    """Beat times (no lost item) of FS, GRS-NC, GRS and random plans on the same beats."""
    k = len(lay)
    out = [evaluate.fs_beats(lay, params).beat_time_s,
           evaluate.single_beats(lay, params._replace(lam=np.zeros_like(params.lam)), "greedy").beat_time_s,
           evaluate.single_beats(lay, params, "greedy").beat_time_s]
    rep = lambda x: np.concatenate([x] * n_plans)
    res = evaluate.single_beats(rep(lay), jax.tree_util.tree_map(rep, params), "order",
                              _random_plans(rng, k, n_plans))
    assert (res.misses == 0).all()
    out += list(res.beat_time_s.reshape(n_plans, k))
    return np.stack(out)


@pytest.mark.parametrize("order", ["bottom_to_top", "top_to_bottom"])
def test_static_optimum__replays_exactly_and_no_policy_beats_it(order):
    rng = np.random.default_rng(0)
    lay = _beats(1, 6)
    params = _params(6, order, 0.0, a_max_mm_s2=rng.uniform(3e4, 1.4e5))
    opt, pri = assignment.static_optimum(lay, params)
    replay = evaluate.single_beats(lay, params, "order", pri)
    np.testing.assert_allclose(replay.beat_time_s, opt, atol=1e-9)
    assert (replay.misses == 0).all()
    times = _policy_times(lay, params, rng)
    assert np.all(times >= opt[None] - 1e-9)
    # the optimum is strictly better than FS on a random beat (the bound is not vacuous)
    assert np.all(opt < times[0])


def test_fs_beats__make_the_fs_policy_choices():
    lay = _beats(2, 8)
    for speed in (0.0, 7.0, 25.0):
        params = _params(8, "top_to_bottom", speed)
        a = evaluate.fs_beats(lay, params)
        b = evaluate.single_beats(lay, params, "fs")
        np.testing.assert_array_equal(a.item, b.item)
        np.testing.assert_array_equal(a.beat_time_s, b.beat_time_s)


@pytest.mark.parametrize("speed", [7.0, 15.0])
def test_moving_lower_bound__never_beaten_and_achievable_schedule_replays(speed):
    rng = np.random.default_rng(3)
    lay = _beats(4, 4)
    params = _params(4, "bottom_to_top", speed)
    fs = evaluate.fs_beats(lay, params)
    ach, pri = assignment.achievable_schedule(lay, params, fs.t_start_s, rounds=2)
    replay = evaluate.single_beats(lay, params, "order", pri)
    np.testing.assert_allclose(replay.beat_time_s, ach, atol=1e-9)
    assert (replay.misses == 0).all()
    times = _policy_times(lay, params, rng)
    lb = assignment.lower_bound(lay, params, np.minimum(ach, times.min(0)))
    assert np.all(lb <= times.min(0))
    assert np.all(lb <= ach)
    # and it is a useful bound: within a few percent of the best schedule found
    assert np.all(lb >= 0.95 * np.minimum(ach, times.min(0)))


def test_lower_bound__holds_without_an_upper_bound():
    lay = _beats(5, 3)
    params = _params(3, "top_to_bottom", 20.0)
    lb_inf = assignment.lower_bound(lay, params, np.full(3, np.inf))
    assert np.all(lb_inf <= evaluate.fs_beats(lay, params).beat_time_s)


def test_lower_bound__equals_the_static_optimum_on_a_static_belt():
    lay = _beats(6, 3)
    params = _params(3, "bottom_to_top", 0.0)
    opt, _ = assignment.static_optimum(lay, params)
    lb = assignment.lower_bound(lay, params, opt + 0.5)
    np.testing.assert_allclose(lb, opt, atol=1e-6)


def test_interval_min__is_below_the_dense_minimum():
    lay = _beats(7, 1)[0]
    p = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    rng = np.random.default_rng(1)
    lo = rng.uniform(-350.0, 300.0, (N, N))
    hi = lo + rng.uniform(0.0, 100.0, (N, N))
    coarse = np.asarray(jax.jit(lambda a, b: assignment.interval_min(lay, p, a, b, 5))(lo, hi))

    @jax.jit
    def dense_min(lo, hi):
        px = lo[..., None] + (hi - lo)[..., None] * np.linspace(0.0, 1.0, 401)
        py = np.broadcast_to(lay[None, :, 1, None], px.shape)
        return assignment.two_move_time(px, py, p).min(-1)

    dense = np.asarray(dense_min(lo, hi))
    assert np.all(coarse <= dense + 1e-12)
    assert np.all(dense - coarse < 0.02)


def test_bounds_run__rejects_bad_sizes(tmp_path):
    with pytest.raises(ValueError, match="beats"):
        bounds.run(tmp_path, quick=True, seed=0, progress=False, beats=0)
    with pytest.raises(ValueError, match="rounds"):
        assignment.achievable_schedule(_beats(0, 1), _params(1, "bottom_to_top", 7.0), np.zeros((1, N)),
                                       rounds=0)
