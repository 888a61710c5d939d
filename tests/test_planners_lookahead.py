"""The look-ahead planners (exact, dp, rollout, beam): brute force, the static optimum,
the rollout improvement property, the engine's invariants and reference, no recompiles
across speeds, bad input."""

from __future__ import annotations

import itertools

import jax
import numpy as np
import pytest

from deltasort_jax.baselines.reference import simulate_reference
from deltasort_jax.cli.main import main
from deltasort_jax.engine.simulate import simulate_run
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, load_scene, make_params
from deltasort_jax.planners import lookahead, plan_run
from deltasort_jax.planners.assignment import static_optimum

SPEEDS = (7.0, 150.0, 300.0)  # order hardly matters / items lost / FIFO far from optimal
# every test plans K beats of N items (the same programs are shared across tests)
N, K = 6, 6
CONFIGS = {  # one config per planner
    "exact": None,
    "dp": lookahead.DPConfig(window=N, shifts=3),  # the shifted windows too: still exact at W = N
    "rollout": lookahead.RolloutConfig(base="greedy_nc", width=3),
    "beam": lookahead.BeamConfig(beam=2, horizon=2, width=2, base="greedy"),
}


def _dropoff_scene(n: int) -> Scene:
    """The fixed_dropoff preset with n items per beat."""
    scene = load_scene("fixed_dropoff")
    slots = tuple((0.001 * i, 150.0) for i in range(n))
    return scene.replace(items_per_beat=n, item_density_per_m=n / 0.76,
                         slots_override_mm=(("bottom_to_top", slots), ("top_to_bottom", slots)))


def _box_scene(n: int) -> Scene:
    """The paper scene with an n-slot box (distinct slots) and n items per beat."""
    slots = tuple((40.0 * (i - (n - 1) / 2), 200.0) for i in range(n))
    return Scene().replace(items_per_beat=n, item_density_per_m=n / 0.2,
                           slots_override_mm=(("bottom_to_top", slots), ("top_to_bottom", slots)))


def _params(scene, speed):
    return make_params(scene, "bottom_to_top", speed, dtype=np.float64)


def _beats(scene, k, seed=0, stream=False):
    return np.asarray(random_beats(jax.random.PRNGKey(seed), scene, k, stream=stream, dtype=np.float64))


def _lexi(misses, times):
    """Lexicographic key (misses, time) as one float (misses dominate; times < 1e3 s)."""
    return np.asarray(misses) * 1e4 + np.asarray(times)


@jax.jit
def _all_orders(layout, pri, params):
    return jax.vmap(lambda xy: jax.vmap(lambda pr: simulate_run(xy[None], params, "order", priority=pr[None]))(pri))(
        layout)


def _brute_force(layout, params):
    """Best (misses, beat time) over every pick order of each beat (the engine's replays)."""
    n = layout.shape[1]
    perms = np.array(list(itertools.permutations(range(n))), np.int32)
    pri = np.argsort(perms, axis=1).astype(np.int32)  # rank of each item
    res = _all_orders(layout, pri, params)
    key = _lexi(res.misses[..., 0], res.beat_time_s[..., 0])
    best = key.argmin(axis=1)
    rows = np.arange(layout.shape[0])
    return np.asarray(res.misses[rows, best, 0]), np.asarray(res.beat_time_s[rows, best, 0])


@pytest.mark.parametrize("speed", SPEEDS)
def test_exact__equals_brute_force_over_all_orders(speed):
    scene = _dropoff_scene(N)
    params, layout = _params(scene, speed), _beats(scene, K, seed=int(speed))
    misses, times = _brute_force(layout, params)
    res = plan_run("exact", jax.random.PRNGKey(0), layout, params)
    np.testing.assert_array_equal(res.misses, misses)
    np.testing.assert_allclose(res.beat_time_s, times, rtol=1e-9)
    np.testing.assert_allclose(res.fitness, res.beat_time_s, rtol=1e-9)  # the DP's value is the replay's
    if speed == 300.0:
        assert misses.sum() > 0  # losses were exercised


def test_exact__equals_the_static_assignment_optimum_at_belt_speed_0():
    scene = _box_scene(N)
    params, layout = _params(scene, 0.0), _beats(scene, K, seed=3)
    opt, _ = static_optimum(layout, params)
    res = plan_run("exact", jax.random.PRNGKey(0), layout, params)
    np.testing.assert_allclose(res.beat_time_s, opt, rtol=1e-9)
    assert not res.misses.any()


@pytest.mark.parametrize("speed", SPEEDS)
def test_dp__with_a_full_window_equals_exact(speed):
    scene = _dropoff_scene(N)
    params, layout = _params(scene, speed), _beats(scene, K, seed=10 + int(speed))
    ex = plan_run("exact", jax.random.PRNGKey(0), layout, params)
    full = plan_run("dp", jax.random.PRNGKey(0), layout, params, CONFIGS["dp"])
    np.testing.assert_array_equal(full.misses, ex.misses)
    np.testing.assert_allclose(full.beat_time_s, ex.beat_time_s, rtol=1e-9)


def test_rollout__is_never_worse_than_its_base_with_the_full_horizon():
    base = CONFIGS["rollout"].base
    assert CONFIGS["rollout"].horizon is None  # to the end of the beat
    scene = _dropoff_scene(N)
    for speed in SPEEDS:
        params, layout = _params(scene, speed), _beats(scene, K, seed=20 + int(speed))
        own = jax.tree.map(np.asarray, simulate_run(layout, params, base))
        roll = plan_run("rollout", jax.random.PRNGKey(0), layout, params, CONFIGS["rollout"])
        assert np.all(_lexi(roll.misses, roll.beat_time_s) <= _lexi(own.misses, own.beat_time_s) + 1e-9), speed


@pytest.mark.parametrize("name", list(CONFIGS))
def test_planners__events_keep_the_invariants_and_match_the_reference(name, check_invariants):
    config = CONFIGS[name]
    scene = _box_scene(N)
    runs = [("single", 60.0, False)]
    if name in ("exact", "rollout"):  # continuous mode (waits, look-ahead): the shared driver; two planners
        runs.append(("continuous", 30.0, True))
    for mode, speed, stream in runs:
        params, layout = _params(scene, speed), _beats(scene, K, seed=5, stream=stream)
        res = plan_run(name, jax.random.PRNGKey(0), layout, params, config, mode=mode)
        eng = jax.tree.map(np.asarray, simulate_run(layout, params, "order", mode, priority=res.priority))
        np.testing.assert_allclose(eng.beat_time_s, res.beat_time_s, rtol=1e-12)
        check_invariants(eng, layout, params, mode, scene)
        ref = simulate_reference(layout, params, "order", mode, res.priority)
        np.testing.assert_allclose(eng.beat_time_s, ref.beat_time_s, rtol=1e-9)
        np.testing.assert_array_equal(eng.misses, ref.misses)
        np.testing.assert_array_equal(np.asarray(eng.events.item), ref.item)


def test_planners__sweeping_the_speed_does_not_recompile(monkeypatch):
    traces = []
    real = lookahead.common.decision_state

    def counted(*args, **kwargs):
        traces.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(lookahead.common, "decision_state", counted)
    scene = _dropoff_scene(N)
    layout = _beats(scene, K, seed=1)
    jax.eval_shape(lambda: lookahead.dp.plan_beat(None, layout[0], _params(scene, 7.0), CONFIGS["dp"],
                                                  lookahead.LookaheadParams(), t0=0.0, robot_xy=None, wait=False))
    assert traces  # the counter sees traces
    configs = {name: CONFIGS[name] for name in ("exact", "dp", "rollout")}
    for name, cfg in configs.items():  # compiled here or by the tests above (same sizes)
        plan_run(name, jax.random.PRNGKey(0), layout, _params(scene, 100.0), cfg)
    n_traced = len(traces)
    for speed in (7.0, 250.0):
        for name, cfg in configs.items():
            plan_run(name, jax.random.PRNGKey(0), layout, _params(scene, speed), cfg)
    # the look-ahead distance is traced too
    plan_run("exact", jax.random.PRNGKey(0), layout, _params(scene, 7.0), lookahead.ExactConfig(lookahead_mm=9.0))
    assert len(traces) == n_traced


@pytest.mark.parametrize("argv, message", [
    (["--policy", "dp", "--window", "0"], "window must be an integer in [1, 20]"),
    (["--policy", "dp", "--tail", "-1"], "tail must be an integer in [0, 20]"),
    (["--policy", "dp", "--tail-horizon", "0"], "tail_horizon must be an integer in [1, 1000]"),
    (["--policy", "dp", "--shifts", "0"], "shifts must be an integer in [1, 20]"),
    (["--policy", "dp", "--window", "13"], "window (--window) must be an integer in [1, items_per_beat = 12]"),
    (["--policy", "rollout", "--width", "-1"], "width must be an integer"),
    (["--policy", "rollout", "--horizon", "13"], "horizon (--horizon) must be an integer in [1, items_per_beat"),
    (["--policy", "beam", "--beam", "0"], "beam must be an integer in [1, 64]"),
    (["--policy", "rollout", "--base", "nope"], "base must be one of the policies"),
])
def test_cli__bad_planner_options_exit_2_naming_them(argv, message, capsys):
    assert main(["simulate", "--scene", "fixed_dropoff", "--beats", "1", *argv]) == 2
    assert message in capsys.readouterr().err


def test_cli__exact_refuses_more_than_20_items(capsys):
    assert main(["simulate", "--policy", "exact", "--beats", "1"]) == 2
    assert "at most 20 items per beat" in capsys.readouterr().err
    with pytest.raises(ValueError, match="at most 20 items"):
        plan_run("exact", jax.random.PRNGKey(0), _beats(Scene(), 1), _params(Scene(), 7.0))


def _first_pick_reference(layout_xy, params, window: int, tail: int, shifts: int = 1):
    """dp's first decision at a beat's start by enumeration (fixed drop-off, FIFO base, the
    completions reaching the beat's end): window s holds the items ranked s .. s + window - 1
    by x (s < ``shifts``); for each k the best set of k of them is the forced order of k
    window items with the earliest free time after its k-th place; the layers ``count,
    count - 1, ...`` (``tail`` of them) are completed by FIFO (the rest ranked by x) in the
    event-by-event reference and the best (misses, end) wins, a smaller set only by more
    than 1e-6; then the best window the same way, a shifted one only by more than 1e-6.
    Returns (first pick, window 0's count layer's first pick, the chosen window), or None if
    an item is lost at t = 0."""
    n = layout_xy.shape[0]
    fifo = [int(i) for i in np.argsort(layout_xy[:, 0], kind="stable")]
    dwell = float(np.asarray(params.place_dwell_s))
    choices = []  # per window: (misses, end with margins, first pick, count layer's first pick)
    for s in range(shifts):
        win = fifo[s:s + window]
        best = {}  # k -> (V, forced order, outcome)
        for k in range(1, len(win) + 1):
            for seq in itertools.permutations(win, k):
                rest = [i for i in fifo if i not in seq]
                pri = np.empty(n, np.int32)
                pri[list(seq) + rest] = np.arange(n)
                ref = simulate_reference(layout_xy[None], params, "order", "single", pri[None]).beats[0]
                if np.any(ref.lost_t == 0.0):
                    return None
                if list(ref.item[:k]) != list(seq):
                    continue  # the forced order is not feasible
                v = float(ref.t_place[k - 1]) + dwell
                if k not in best or v < best[k][0]:
                    best[k] = (v, seq, (ref.misses, ref.t_end_s))
        if not best:
            continue
        count = max(best)
        layers = [k for k in range(count, count - tail, -1) if k in best]
        scores = [(best[k][2][0], best[k][2][1] * (1.0 if k == count else 1 + 1e-6)) for k in layers]
        i = int(np.argmin([m * 1e4 + t for m, t in scores]))
        choices.append((scores[i][0], scores[i][1] * (1.0 if s == 0 else 1 + 1e-6), best[layers[i]][1][0],
                        best[count][1][0]))
    j = int(np.argmin([m * 1e4 + t for m, t, _, _ in choices]))
    return choices[j][2], choices[0][3], j


@pytest.mark.parametrize("shifts", [1, 3])
def test_dp__the_tail_choice_equals_an_enumeration_of_the_layers_completions(shifts):
    n, window, tail = 6, 4, 3
    scene = _dropoff_scene(n)
    config = lookahead.DPConfig(window=window, tail=tail, tail_horizon=n, shifts=shifts)
    checked = switched = shifted = 0
    for speed in (150.0, 300.0):
        params, layout = _params(scene, speed), _beats(scene, 10, seed=40 + int(speed))
        res = plan_run("dp", jax.random.PRNGKey(0), layout, params, config)
        for b in range(layout.shape[0]):
            ref = _first_pick_reference(layout[b], params, window, tail, shifts)
            if ref is None:
                continue
            first, count_first, window_chosen = ref
            assert int(np.argmin(res.priority[b])) == first, (speed, b)
            checked += 1
            switched += first != count_first
            shifted += window_chosen > 0
    assert checked >= 12 and switched >= 1  # the completions changed some first pick
    assert shifted >= (1 if shifts > 1 else 0)  # and a shifted window won somewhere
