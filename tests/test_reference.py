"""The reference simulator on hand-worked cases, and the JAX engine against it
(differential tests: same choices, same times to 1e-6, same lost items)."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from deltasort_jax.baselines import physics
from deltasort_jax.baselines.physics import (
    K_MT,
    MoveLaw,
    bow_length_scalar,
    move_duration_scalar,
    move_time_scalar,
)
from deltasort_jax.baselines.reference import (
    RefParams,
    simulate_beat_reference,
    simulate_reference,
    solve_intercept,
)
from deltasort_jax.model.layouts import random_beats, random_layouts
from deltasort_jax.model.scene import Scene, make_params

SCENE = Scene()
LAW = MoveLaw(SCENE.h_mm, SCENE.corner_radius_mm, SCENE.v_max_mm_s, SCENE.a_max_mm_s2)


def _t(d):
    """Move time over horizontal distance d (eqs. 2-3, 20; the baselines' closed forms,
    which tests/test_motion.py checks against the engine's)."""
    return move_duration_scalar(d, LAW)


def _ref_params(speed, slot=(0.0, 200.0), start=(0.0, 0.0), n_slots=1):
    p = RefParams.from_params(make_params(SCENE, "bottom_to_top", speed, dtype=np.float64))
    slots = tuple((slot[0] + 40.0 * i, slot[1]) for i in range(n_slots))
    return RefParams(**{**p.__dict__, "slots_mm": slots, "start_xy_mm": start})


# ---------------------------------------------------------------------------------
# the reference alone
# ---------------------------------------------------------------------------------
def test_reference_intercept__is_a_root_of_eq9():
    p = RefParams.from_params(make_params(SCENE, belt_speed_mm_s=SCENE.max_belt_speed_mm_s, dtype=np.float64))
    rng = np.random.default_rng(0)
    for _ in range(200):
        robot = tuple(rng.uniform(-400, 400, 2))
        item = (rng.uniform(-400, 400), rng.uniform(-375, -75))
        tau = solve_intercept(robot, item, p)
        d = math.hypot(item[0] - p.belt_speed_mm_s * tau - robot[0], item[1] - robot[1])
        assert abs(tau - _t(d)) < 1e-11


def test_reference__one_item_by_hand():
    """A single item at 7 mm/s: tau by plain fixed-point iteration (a contraction)."""
    v, item, slot = 7.0, (250.0, -200.0), (0.0, 200.0)
    p = _ref_params(v, slot)
    tau = 0.0
    for _ in range(60):
        tau = _t(math.hypot(item[0] - v * tau, item[1]))
    pick = (item[0] - v * tau, item[1])
    t_place = tau + SCENE.pick_dwell_s + _t(math.dist(pick, slot))
    res = simulate_beat_reference(np.array([item]), p, "fs")
    assert res.item.tolist() == [0]
    assert res.t_start[0] == 0.0
    assert res.t_pick[0] == pytest.approx(tau, abs=1e-11)
    np.testing.assert_allclose(res.pick_xy[0], pick, atol=1e-9)
    assert res.t_place[0] == pytest.approx(t_place, abs=1e-11)
    assert res.beat_time_s == pytest.approx(t_place + SCENE.place_dwell_s, abs=1e-11)
    assert res.misses == 0 and res.lost_items == []
    assert res.strokes_mm == pytest.approx(bow_length_scalar(math.hypot(*pick), 150.0, SCENE.corner_radius_mm)
                                           + bow_length_scalar(math.dist(pick, slot), 150.0, SCENE.corner_radius_mm))


def test_reference__static_belt_fs_picks_by_x_and_moves_take_T_of_S():
    p = _ref_params(0.0, n_slots=3)
    items = np.array([[-100.0, -300.0], [50.0, -100.0], [300.0, -200.0]])
    res = simulate_beat_reference(items[::-1], p, "fs")  # numbered upstream first
    assert res.item.tolist() == [2, 1, 0]
    robot, t = (0.0, 0.0), 0.0
    for i, j in enumerate(res.item):
        a = tuple(items[::-1][j])
        assert res.t_start[i] == pytest.approx(t, abs=1e-12)
        assert res.t_pick[i] - t == pytest.approx(_t(math.dist(robot, a)), abs=1e-12)
        t = res.t_place[i] + p.place_dwell_s
        robot = p.slots_mm[i]


def test_reference_greedy_nc__picks_the_least_two_move_path():
    p = _ref_params(0.0, slot=(-300.0, 100.0), n_slots=3)
    items = np.array([[-250.0, -100.0], [0.0, -80.0], [300.0, -300.0]])
    res = simulate_beat_reference(items, p, "greedy_nc")
    path = [bow_length_scalar(math.hypot(*a), 150, SCENE.corner_radius_mm) + bow_length_scalar(math.dist(a, (-300.0, 100.0)), 150, SCENE.corner_radius_mm)
            for a in items]
    assert res.item[0] == int(np.argmin(path))


def test_reference_greedy__risk_term_favours_items_past_zero():
    # item 1 is nearer, item 0 sits at x < 0 where f > 0: a large lambda takes item 0
    p = _ref_params(0.0, slot=(200.0, 100.0), n_slots=2)
    items = np.array([[-390.0, -100.0], [200.0, -100.0]])
    assert simulate_beat_reference(items, p, "greedy_nc").item[0] == 1
    assert simulate_beat_reference(items, RefParams(**{**p.__dict__, "lam": 0.0}), "greedy").item[0] == 1
    assert simulate_beat_reference(items, RefParams(**{**p.__dict__, "lam": 1e4}), "greedy").item[0] == 0


def test_reference__unreachable_item_is_lost_at_the_decision_time():
    v = 100.0
    p = _ref_params(v, n_slots=2)
    # item 0 at x_min + 5 mm cannot be met (the move takes > 0.05 s); item 1 can
    items = np.array([[-395.0, -200.0], [100.0, -200.0]])
    res = simulate_beat_reference(items, p, "fs")
    assert res.item.tolist() == [1, -1]
    assert res.lost_items == [(0, 0.0)]
    assert np.isnan(res.t_start[1])  # second slot stays empty, the clock unchanged
    assert res.t_end_s == pytest.approx(res.t_place[0] + p.place_dwell_s)


def test_reference__item_lost_while_robot_is_busy_is_lost_when_it_crossed_x_min():
    v = 100.0
    p = _ref_params(v, start=(-350.0, -200.0), n_slots=3)
    # order: items 1 and 2 first; item 0 (t_cross = 0.2 s), reachable from the start
    # point at t = 0, is past reach by the next decision
    items = np.array([[-380.0, -200.0], [300.0, -200.0], [350.0, -100.0]])
    res = simulate_beat_reference(items, p, "order", priority=np.array([2, 0, 1]))
    assert res.item.tolist() == [1, 2, -1]
    assert (items[0, 0] - SCENE.x_min_mm) > v * _t(math.dist((-350.0, -200.0), (SCENE.x_min_mm, -200.0)))
    (j, lt), = res.lost_items
    assert j == 0
    # found lost at slot 1's decision (t_start[1] > t_cross), so it is lost at t_cross
    assert res.t_start[1] > 0.2
    assert lt == pytest.approx(0.2, abs=1e-12)


def test_reference__continuous_waits_for_an_item_to_enter():
    v = 10.0
    p = _ref_params(v, n_slots=2)
    items = np.array([[300.0, -200.0], [450.0, -200.0]])  # item 1 enters at t = 5 s
    res = simulate_reference(items[None], p, "fs", mode="continuous").beats[0]
    assert res.item.tolist() == [0, 1]
    assert res.t_start[1] == 5.0  # exactly the entry time
    assert res.pick_xy[1][0] < SCENE.x_max_mm
    assert res.misses == 0


def test_reference__static_belt_items_outside_never_enter_and_are_lost_at_the_end():
    p = _ref_params(0.0, n_slots=2)
    items = np.array([[300.0, -200.0], [450.0, -200.0]])
    res = simulate_reference(items[None], p, "fs", mode="continuous").beats[0]
    assert res.item.tolist() == [0, -1]
    assert res.lost_items == [(1, res.t_end_s)]


def test_reference__continuous_beats_chain_on_one_clock():
    p = make_params(SCENE, "top_to_bottom", 7.0, dtype=np.float64)
    lay = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 3, stream=True, dtype=np.float64))
    run = simulate_reference(lay, p, "fs", mode="continuous")
    assert run.t_begin_s.tolist() == [0.0, run.beats[0].t_end_s, run.beats[1].t_end_s]
    np.testing.assert_allclose(run.beats[1].robot_xy, p.slots_mm[-1])


def test_reference__agrees_with_move_time_closed_form_switch():
    t_a = SCENE.v_max_mm_s / (K_MT * SCENE.a_max_mm_s2)
    s = SCENE.v_max_mm_s * t_a
    assert move_time_scalar(s, SCENE.v_max_mm_s, SCENE.a_max_mm_s2) == pytest.approx(2 * t_a)
    assert move_time_scalar(s * (1 - 1e-12), SCENE.v_max_mm_s, SCENE.a_max_mm_s2) == pytest.approx(2 * t_a)


# ---------------------------------------------------------------------------------
# the baselines' physics: its array and scalar forms, Newton against bracketing
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("radius", [0.0, 50.0, 100.0, 150.0])
def test_physics__array_and_scalar_forms_agree_to_the_last_bit(radius):
    law = LAW._replace(r=radius)
    rng = np.random.default_rng(21)
    d = np.r_[0.0, 2 * radius, np.nextafter(2 * radius, 0.0), rng.uniform(0.0, 1100.0, 2000),
              rng.uniform(0.0, 2 * radius + 1.0, 500)]
    s = physics.bow_length(d, law.h, law.r)
    np.testing.assert_array_equal(s, [bow_length_scalar(q, law.h, law.r) for q in d])
    np.testing.assert_array_equal(physics.move_time(s, law.v_max, law.a_max),
                                  [move_time_scalar(q, law.v_max, law.a_max) for q in s])
    np.testing.assert_array_equal(physics.move_time_slope(s, law.v_max, law.a_max),
                                  [physics.move_time_slope_scalar(q, law.v_max, law.a_max) for q in s])
    np.testing.assert_array_equal(physics.move_duration(d, law), [move_duration_scalar(q, law) for q in d])
    x = rng.uniform(-400.0, 400.0, 2000)
    np.testing.assert_array_equal(
        physics.risk_f(x, SCENE.x_min_mm, 1000.0, 0.2),
        [physics.risk_f_scalar(q, SCENE.x_min_mm, 1000.0, 0.2) for q in x],
    )
    # float32 in, float32 out (the benchmark's dtype)
    d32 = d.astype(np.float32)
    law32 = MoveLaw(*(np.float32(q) for q in law))
    for got in (physics.bow_length(d32, law32.h, law32.r), physics.bow_length_slope(d32, law32.h, law32.r),
                physics.move_duration(d32, law32), physics.risk_f(x.astype(np.float32), np.float32(-400.0),
                                                                  np.float32(1000.0), np.float32(0.2))):
        assert got.dtype == np.float32


@pytest.mark.parametrize("speed", [0.0, 7.0, 60.0, "max"])
def test_physics__newton_intercept_matches_bracketing(speed):
    v = SCENE.max_belt_speed_mm_s if speed == "max" else speed
    rng = np.random.default_rng(22)
    n = 300
    p = rng.uniform(-400.0, 400.0, (n, 2))
    a = np.c_[rng.uniform(-400.0, 400.0, n), rng.uniform(-375.0, -75.0, n)]
    a[: n // 4] = p[: n // 4] + rng.normal(0.0, 3.0, (n // 4, 2))  # near the kinks of T(S(d))
    exact = np.array([physics.intercept_time_exact(*p[i], *a[i], v, LAW) for i in range(n)])
    newton = physics.intercept_time(p[:, 0], p[:, 1], a[:, 0], a[:, 1], v, LAW)
    scalar = np.array([physics.intercept_time_scalar(*p[i], *a[i], v, LAW) for i in range(n)])
    assert np.max(np.abs(newton - exact)) < 1e-9
    assert np.max(np.abs(scalar - exact)) < 1e-9
    # the pick point lies where the item is when the robot gets there (eq. 9)
    d = np.hypot(a[:, 0] - v * exact - p[:, 0], a[:, 1] - p[:, 1])
    assert np.max(np.abs(physics.move_duration(d, LAW) - exact)) < 1e-11


# ---------------------------------------------------------------------------------
# differential: the JAX engine (float64) against the reference
# ---------------------------------------------------------------------------------
def _random_params(engine, rng, speeds):
    """float64 Params per run: random order, lambda, a_max, corner radius."""
    out = []
    for v in speeds:
        out.append(make_params(
            SCENE, str(rng.choice(["bottom_to_top", "top_to_bottom"])), float(v),
            lam=float(rng.uniform(0.0, 400.0)), dtype=np.float64,
            a_max_mm_s2=float(rng.uniform(6e4, 1.6e5)), corner_radius_mm=float(rng.choice([0.0, 25.0, 50.0, 150.0])),
        ))
    return engine.stack_params(out)


def _assert_same_run(eng, ref, rtol=1e-6):
    e = eng.events
    np.testing.assert_array_equal(np.asarray(e.item), ref.item)
    for name in ("t_start", "t_pick", "t_place", "pick_path", "place_path"):
        np.testing.assert_allclose(np.asarray(getattr(e, name)), getattr(ref, name), rtol=rtol, atol=1e-9,
                                   equal_nan=True, err_msg=name)
    np.testing.assert_allclose(np.asarray(e.pick_xy), ref.pick_xy, atol=1e-6, equal_nan=True)
    lost_e, lost_r = np.asarray(eng.lost_t), ref.lost_t
    np.testing.assert_array_equal(np.isfinite(lost_e), np.isfinite(lost_r))  # same lost items
    np.testing.assert_allclose(lost_e[np.isfinite(lost_e)], lost_r[np.isfinite(lost_r)], rtol=rtol, atol=1e-9)
    np.testing.assert_allclose(np.asarray(eng.beat_time_s), ref.beat_time_s, rtol=rtol, atol=1e-9)
    np.testing.assert_array_equal(np.asarray(eng.misses), ref.misses)


@pytest.mark.parametrize("policy", ["fs", "greedy_nc", "greedy", "order"])
def test_engine__matches_reference_on_200_single_beats(policy, engine, check_invariants):
    n_runs = 200
    rng = np.random.default_rng({"fs": 1, "greedy_nc": 2, "greedy": 3, "order": 4}[policy])
    # mostly the paper's speeds; a quarter fast enough that items are missed
    speeds = np.where(rng.uniform(size=n_runs) < 0.75, rng.uniform(5.0, 9.0, n_runs),
                      rng.uniform(20.0, 60.0, n_runs))
    params = _random_params(engine, rng, speeds)
    lay = np.asarray(random_beats(jax.random.PRNGKey(11), SCENE, n_runs, dtype=np.float64))[:, None]
    prio = np.stack([rng.permutation(SCENE.items_per_beat) for _ in range(n_runs)])[:, None]
    eng = engine.batch(lay, params, prio, policy=policy, mode="single")
    eng = jax.tree.map(np.asarray, eng)
    total_misses = 0
    for i in range(n_runs):
        p_i = engine.params_row(params, i)
        ref = simulate_reference(lay[i], p_i, policy, "single", prio[i])
        _assert_same_run(engine.run_row(eng, i), ref)
        if i < 5:  # the reference itself keeps the invariants
            check_invariants(ref, lay[i], p_i, "single", SCENE)
        total_misses += int(ref.misses.sum())
    assert total_misses > 0  # the fast runs exercised losses


@pytest.mark.parametrize("policy", ["fs", "greedy_nc", "greedy", "order"])
def test_engine__matches_reference_on_continuous_streams(policy, engine, check_invariants):
    speeds = np.array([3.0, 3.0, 10.0, 11.0, 12.0, 12.0])  # waits at 3 mm/s, misses at 10-12
    n_beats = 5
    rng = np.random.default_rng({"fs": 5, "greedy_nc": 6, "greedy": 7, "order": 8}[policy])
    params = _random_params(engine, rng, speeds)
    params = params._replace(a_max_mm_s2=np.full(len(speeds), SCENE.a_max_mm_s2))
    lay = np.asarray(random_layouts(jax.random.PRNGKey(12), SCENE, len(speeds), n_beats, True, dtype=np.float64))
    prio = np.stack([[rng.permutation(SCENE.items_per_beat) for _ in range(n_beats)] for _ in speeds])
    eng = jax.tree.map(np.asarray, engine.batch(lay, params, prio, policy=policy, mode="continuous"))
    waited = missed = 0
    for i in range(len(speeds)):
        p_i = engine.params_row(params, i)
        ref = simulate_reference(lay[i], p_i, policy, "continuous", prio[i])
        _assert_same_run(engine.run_row(eng, i), ref)
        check_invariants(ref, lay[i], p_i, "continuous", SCENE)
        np.testing.assert_allclose(eng.t_begin_s[i], ref.t_begin_s, rtol=1e-6)
        free = ref.t_place + float(params.place_dwell_s[i])
        waited += int(np.sum(ref.t_start[:, 1:] > free[:, :-1] + 1e-9))
        missed += int(ref.misses.sum())
    assert waited > 0 and missed > 0  # both regimes were exercised


def test_engine__matches_reference_on_a_static_belt_with_items_that_never_enter(engine):
    p = make_params(SCENE, "bottom_to_top", 0.0, dtype=np.float64)
    lay = np.asarray(random_layouts(jax.random.PRNGKey(13), SCENE, 6, 5, True, dtype=np.float64))
    prio = np.broadcast_to(np.arange(SCENE.items_per_beat), lay.shape[:3])
    eng = engine.batch(lay, engine.stack_params([p] * 6), prio, policy="greedy", mode="continuous")
    for i in range(2):
        ref = simulate_reference(lay[i], p, "greedy", "continuous")
        _assert_same_run(engine.run_row(eng, i), ref)
        # beat 1 keeps its items inside x_max; those beyond never arrive
        assert ref.misses[0] == 0 and ref.misses[1] > 0 and np.all(ref.misses[2:] == 60)
