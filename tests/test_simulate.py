"""The JAX engine: invariants on random scenes (Hypothesis), determinism, jit/vmap
equivalences, no retracing for new parameter values, and policy behaviour."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from deltasort_jax.engine import simulate
from deltasort_jax.engine.simulate import simulate_beat, simulate_run, simulate_run_jit
from deltasort_jax.model.layouts import random_beats, random_layouts
from deltasort_jax.model.scene import ORDERS, Scene, make_params

SCENE = Scene()
N = SCENE.items_per_beat
# batch shapes shared with tests/test_reference.py: one compile per policy and mode
SINGLE_RUNS, STREAMS, STREAM_BEATS = 200, 6, 5
POLICIES = ("fs", "greedy_nc", "greedy", "order")


def _check_all_rows(res, n_items):
    """Cheap array invariants on every run and beat of a batched result."""
    ev = jax.tree.map(np.asarray, res.events)
    item = ev.item.reshape(-1, n_items)
    filled = item >= 0
    srt = np.sort(np.where(filled, item, -1 - np.arange(n_items)), axis=1)
    assert np.all(np.diff(srt, axis=1) != 0)  # no item placed twice
    lost = np.isfinite(np.asarray(res.lost_t).reshape(-1, n_items))
    assert np.all(filled.sum(1) + lost.sum(1) == n_items)  # taken + lost = N
    ts, tp, tl = (a.reshape(-1, n_items) for a in (ev.t_start, ev.t_pick, ev.t_place))
    assert np.all((ts <= tp) | ~filled) and np.all((tp <= tl) | ~filled)


def _params_strategy(max_speed):
    return st.fixed_dictionaries({
        # a static belt, the paper's speeds, and fast belts that miss items (speeds
        # of 1e-200 mm/s would put the first arrival 1e200 s away, beyond float64)
        "speed": st.one_of(st.just(0.0), st.floats(0.5, 9.0), st.floats(9.0, max_speed)),
        "order": st.sampled_from(ORDERS),
        "lam": st.floats(0.0, 500.0),
        "corner_radius_mm": st.sampled_from([0.0, 20.0, 50.0, 150.0]),
        "pick_dwell_s": st.floats(0.0, 0.1),
        "place_dwell_s": st.floats(0.0, 0.1),
        "a_max_mm_s2": st.floats(5e4, 2e5),
        "start_xy_mm": st.tuples(st.floats(-400.0, 400.0), st.floats(-400.0, 400.0)),
        "seed": st.integers(0, 2**31 - 1),
    })


def _make(d):
    return make_params(SCENE, d["order"], d["speed"], d["lam"], dtype=np.float64,
                       **{k: d[k] for k in ("corner_radius_mm", "pick_dwell_s", "place_dwell_s",
                                            "a_max_mm_s2", "start_xy_mm")})


@pytest.mark.parametrize("policy", POLICIES)
@settings(max_examples=6)
@given(d=_params_strategy(60.0))
def test_engine__single_beats_keep_the_invariants(policy, d, engine, check_invariants):
    p = _make(d)
    params = engine.stack_params([p] * SINGLE_RUNS)
    lay = np.asarray(random_beats(jax.random.PRNGKey(d["seed"]), SCENE, SINGLE_RUNS, dtype=np.float64))[:, None]
    rng = np.random.default_rng(d["seed"])
    prio = np.stack([rng.permutation(N) for _ in range(SINGLE_RUNS)])[:, None]
    res = engine.batch(lay, params, prio, policy=policy, mode="single")
    _check_all_rows(res, N)
    for i in range(3):
        check_invariants(engine.run_row(res, i), lay[i], p, "single", SCENE)


@pytest.mark.parametrize("policy", POLICIES)
@settings(max_examples=4)
@given(d=_params_strategy(14.0))
def test_engine__continuous_streams_keep_the_invariants(policy, d, engine, check_invariants):
    p = _make(d)
    params = engine.stack_params([p] * STREAMS)
    lay = np.asarray(random_layouts(jax.random.PRNGKey(d["seed"]), SCENE, STREAMS, STREAM_BEATS, True,
                                    dtype=np.float64))
    rng = np.random.default_rng(d["seed"])
    prio = np.stack([[rng.permutation(N) for _ in range(STREAM_BEATS)] for _ in range(STREAMS)])
    res = engine.batch(lay, params, prio, policy=policy, mode="continuous")
    _check_all_rows(res, N)
    for i in range(2):
        check_invariants(engine.run_row(res, i), lay[i], p, "continuous", SCENE)


# ---------------------------------------------------------------------------------
# policies
# ---------------------------------------------------------------------------------
def _single_batch(engine, policy, speed, lam, seed=21):
    p = make_params(SCENE, "bottom_to_top", speed, lam, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), SCENE, SINGLE_RUNS, dtype=np.float64))[:, None]
    prio = np.broadcast_to(np.arange(N), (SINGLE_RUNS, 1, N))
    return lay, engine.batch(lay, engine.stack_params([p] * SINGLE_RUNS), prio, policy=policy, mode="single")


def test_greedy__equals_greedy_nc_while_every_item_stays_at_x_ge_0(engine):
    # eq. 12: f = 0 for x >= 0, so lambda cannot matter before an item passes x = 0
    lay, nc = _single_batch(engine, "greedy_nc", 5.0, 0.0)
    _, gr = _single_batch(engine, "greedy", 5.0, 1000.0)
    assert np.all(lay[..., 0].min(axis=-1) - 5.0 * np.asarray(nc.t_end_s) >= 0.0)
    np.testing.assert_array_equal(np.asarray(gr.events.item), np.asarray(nc.events.item))


def test_greedy__risk_term_changes_choices_once_items_pass_x_0(engine):
    _, nc = _single_batch(engine, "greedy_nc", 9.0, 0.0)
    _, gr = _single_batch(engine, "greedy", 9.0, 1000.0)
    differ = (np.asarray(gr.events.item) != np.asarray(nc.events.item)).any(axis=(1, 2))
    assert differ.sum() > 0


def test_fs__picks_in_x_order_on_a_static_belt(engine):
    _, res = _single_batch(engine, "fs", 0.0, 0.0)
    np.testing.assert_array_equal(np.asarray(res.events.item)[:, 0], np.broadcast_to(np.arange(N), (SINGLE_RUNS, N)))


def test_order__follows_the_plan_and_skips_lost_items(engine):
    p = make_params(SCENE, "top_to_bottom", 40.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(4), SCENE, SINGLE_RUNS, dtype=np.float64))[:, None]
    rng = np.random.default_rng(0)
    plans = np.stack([rng.permutation(N) for _ in range(SINGLE_RUNS)])[:, None]
    res = engine.batch(lay, engine.stack_params([p] * SINGLE_RUNS), plans, policy="order", mode="single")
    items = np.asarray(res.events.item)[:, 0]
    assert np.isfinite(np.asarray(res.lost_t)).sum() > 0
    for plan, item in zip(plans[:, 0], items, strict=True):
        placed = item[item >= 0]
        assert np.all(np.diff(plan[placed]) > 0)  # placed items keep the plan's order


# ---------------------------------------------------------------------------------
# determinism and equivalences
# ---------------------------------------------------------------------------------
def test_random_beats__same_key_bit_identical_layout_and_results():
    key = jax.random.PRNGKey(7)
    a = random_beats(key, SCENE, 4, dtype=np.float64)
    b = random_beats(key, SCENE, 4, dtype=np.float64)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    p = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    ra = jax.tree.map(np.asarray, simulate_run_jit(a, p, policy="greedy", mode="single"))
    rb = jax.tree.map(np.asarray, simulate_run_jit(b, p, policy="greedy", mode="single"))
    jax.tree.map(np.testing.assert_array_equal, ra, rb)


def test_random_beats__other_key_gives_other_layout():
    a = np.asarray(random_beats(jax.random.PRNGKey(7), SCENE, 4, dtype=np.float64))
    b = np.asarray(random_beats(jax.random.PRNGKey(8), SCENE, 4, dtype=np.float64))
    assert not np.any(a == b)


def test_simulate_run__jit_equals_no_jit():
    p = make_params(SCENE, "top_to_bottom", 9.0, dtype=np.float64)
    lay = random_beats(jax.random.PRNGKey(3), SCENE, 3, stream=True, dtype=np.float64)
    eager = jax.tree.map(np.asarray, simulate_run(lay, p, "greedy", "continuous"))
    jitted = jax.tree.map(np.asarray, simulate_run_jit(lay, p, policy="greedy", mode="continuous"))
    np.testing.assert_array_equal(eager.events.item, jitted.events.item)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12), eager, jitted)


def test_simulate_run__vmap_over_beats_equals_a_python_loop():
    p = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    lay = random_beats(jax.random.PRNGKey(9), SCENE, 4, dtype=np.float64)
    batched = jax.tree.map(np.asarray, simulate_run_jit(lay, p, policy="greedy", mode="single"))
    beat = jax.jit(lambda xy, p: simulate_beat(xy, p, "greedy"))
    for k in range(4):
        one = jax.tree.map(np.asarray, beat(lay[k], p))
        np.testing.assert_array_equal(one.events.item, batched.events.item[k])
        jax.tree.map(lambda a, b, k=k: np.testing.assert_allclose(a, b[k], rtol=1e-12, atol=1e-12), one, batched)


def test_simulate_run_jit__new_speed_lambda_a_max_do_not_retrace(monkeypatch):
    # a scene of its own (14 items) so that no other test has compiled these shapes
    scene = Scene(items_per_beat=14, box_rows=2, box_cols=7).validate()
    traces = []
    real = simulate.simulate_run

    def counting(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(simulate, "simulate_run", counting)
    lay = random_beats(jax.random.PRNGKey(0), scene, 3, dtype=np.float64)
    times = []
    for speed, lam, a_max in [(7.0, 100.0, 1e5), (8.5, 0.0, 6e4), (3.0, 250.0, 2e5), (20.0, 5.0, 1.5e5)]:
        p = make_params(scene, "bottom_to_top", speed, lam, dtype=np.float64, a_max_mm_s2=a_max)
        times.append(np.asarray(simulate_run_jit(lay, p, policy="greedy", mode="single").beat_time_s))
        assert len(traces) == 1
    assert len({t.tobytes() for t in times}) == 4  # the new values were used


def test_continuous__beat_starts_where_and_when_the_previous_ended():
    p = make_params(SCENE, "bottom_to_top", 7.0, dtype=np.float64)
    lay = random_beats(jax.random.PRNGKey(3), SCENE, 3, stream=True, dtype=np.float64)
    res = jax.tree.map(np.asarray, simulate_run_jit(lay, p, policy="greedy", mode="continuous"))
    np.testing.assert_array_equal(res.t_begin_s[1:], res.t_end_s[:-1])
    assert res.t_begin_s[0] == 0.0
    last = [np.flatnonzero(res.events.item[k] >= 0)[-1] for k in range(3)]
    for k in range(2):
        np.testing.assert_array_equal(res.robot_xy[k], np.asarray(p.slots_mm)[last[k]])
        # the first pick of the next beat leaves from there
        first = res.events.pick_path[k + 1][0]
        d = np.hypot(*(res.events.pick_xy[k + 1][0] - res.robot_xy[k]))
        radius = SCENE.corner_radius_mm
        assert first == pytest.approx(d + 300.0 - (4 - np.pi) * min(radius, d / 2), abs=1e-9)


@pytest.mark.parametrize("policy", POLICIES)
@pytest.mark.parametrize("wait", [False, True])
def test_simulate_beat__a_plan_batch_equals_a_vmap_over_the_plans(policy, wait):
    """priority (N, P) simulates P plans of one beat at once (plan axes trailing); it
    gives what vmapping the one-plan simulation over the plans gives."""
    p = make_params(SCENE, "bottom_to_top", 9.0, 100.0, dtype=np.float64)
    items = np.asarray(random_beats(jax.random.PRNGKey(4), SCENE, 1, dtype=np.float64))[0]
    rng = np.random.default_rng(4)
    prio = np.stack([rng.permutation(N) for _ in range(12)])  # (P, N)
    t0, robot = (3.0, np.array([50.0, 120.0])) if wait else (0.0, None)
    one = jax.jit(jax.vmap(lambda pr: simulate_beat(items, p, policy, t0, robot, priority=pr, wait=wait)))(prio)
    many = jax.jit(lambda pr: simulate_beat(items, p, policy, t0, robot, priority=pr, wait=wait))(prio.T)
    np.testing.assert_array_equal(np.asarray(many.events.item).T, np.asarray(one.events.item))
    np.testing.assert_array_equal(np.asarray(many.misses), np.asarray(one.misses))
    np.testing.assert_allclose(np.asarray(many.beat_time_s), np.asarray(one.beat_time_s), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(many.lost_t).T, np.asarray(one.lost_t), rtol=1e-12)
    np.testing.assert_allclose(np.moveaxis(np.asarray(many.events.pick_xy), -1, 0),
                               np.asarray(one.events.pick_xy), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(np.asarray(many.robot_xy).T, np.asarray(one.robot_xy), rtol=1e-12)
    if policy == "order":  # the plans differ, so do the beats
        assert len(set(np.asarray(one.beat_time_s).round(9))) > 1
