"""The line reference (baselines/line_reference.py, docs/line.md): invariants of every sharing
rule, hand-worked choices, K = 1 against the one-robot reference, and the input checks."""

from __future__ import annotations

import math
import types

import jax
import numpy as np
import pytest

from deltasort_jax.baselines.line_reference import (
    LINE_EVENT_COLUMNS,
    default_pick_cycle_s,
    line_events_reference,
    quota_owners,
    simulate_line_reference,
)
from deltasort_jax.baselines.physics import MoveLaw, move_duration_scalar
from deltasort_jax.baselines.reference import RefParams, simulate_reference
from deltasort_jax.engine.events import EVENT_COLUMNS, events_frame
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import load_scene, make_params

SCENE = load_scene("paper")
BASE3 = [0.0, -800.0, -1600.0]
RULES = {  # name -> (sharing, its keyword arguments)
    "free": ("free", {}),
    "every_nth": ("every_nth", {}),
    "every_nth_fallback": ("every_nth", {"fallback": True}),
    "quota": ("quota", {"quota": [0.5, 0.3, 0.2]}),
    "lanes": ("lanes", {"lanes_y_mm": [-275.0, -175.0]}),
    "let_pass": ("let_pass", {"scene": SCENE}),
    "even_flow": ("even_flow", {}),
}


def _params(speed, **over):
    return make_params(SCENE, "bottom_to_top", speed, dtype=np.float64, **over)


def _stream(seed, n=60, length=1500.0):
    """n items uniform over ``length`` mm upstream of x_max (x sorted), y over the item band."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(SCENE.x_max_mm, SCENE.x_max_mm + length, n))
    y = rng.uniform(SCENE.belt_y_min_mm, SCENE.belt_y_max_mm, n)
    return np.stack([x, y], axis=1)


def _check_invariants(res, items_x0, items_y0, params, base, box_change=0.0):
    """What every line run satisfies, whatever the rule."""
    p = RefParams.from_params(params)
    v, n = p.belt_speed_mm_s, len(items_x0)
    picked = res.robot >= 0
    # every item picked by exactly one robot or lost exactly once
    assert np.array_equal(picked, ~np.isfinite(res.lost_t))
    assert np.all(res.cause[picked] == "") and np.all(res.cause[~picked] == "passed")
    assert np.all(res.box[~picked] == -1) and np.all(res.slot[~picked] == -1)
    assert np.all(np.isnan(res.t_pick[~picked])) and np.all(res.miss_robot[picked] == -1)
    assert res.picked + res.missed == n == res.items
    assert res.picked_per_robot.sum() == res.picked
    for r, b in enumerate(base):
        mine = np.flatnonzero(res.robot == r)
        mine = mine[np.lexsort((res.slot[mine], res.box[mine]))]  # fill order
        # decisions in non-decreasing time; no overlap of picks
        ts, tp, tl = res.t_start[mine], res.t_pick[mine], res.t_place[mine]
        assert np.all(np.diff(ts) >= 0)
        gap = ts[1:] - (tl[:-1] + p.place_dwell_s)
        assert np.all(gap >= -1e-12)
        full = np.diff(res.box[mine]) > 0
        assert np.all(gap[full] >= box_change - 1e-12)
        assert np.all(tp >= ts) and np.all(tl - tp >= p.pick_dwell_s)
        # each pick inside its own window at the item's true position
        px = res.pick_x[mine]
        np.testing.assert_allclose(px, items_x0[mine] - v * tp, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(res.pick_y[mine], items_y0[mine])
        assert np.all(px > p.x_min_mm + b) and np.all(px <= p.x_max_mm + b + 1e-9)
        # places at its own box's slots
        slots = np.asarray(p.slots_mm)[res.slot[mine]]
        np.testing.assert_allclose(res.place_x[mine], slots[:, 0] + b, atol=1e-9)
        np.testing.assert_array_equal(res.place_y[mine], slots[:, 1])
        busy = (tl + p.place_dwell_s - ts).sum()
        assert res.busy_s[r] == pytest.approx(busy, abs=1e-9)
        assert res.t_end[r] == pytest.approx((tl + p.place_dwell_s).max(initial=0.0), abs=1e-12)
    assert np.all(res.lost_t[~picked] >= 0)
    assert 0 <= res.utilisation_per_robot.max() <= 1


def _check_window(res, items, params, base, box_change=0.0, loss_robot=None):
    _check_invariants(res, items[:, 0], items[:, 1], params, base, box_change)
    p = RefParams.from_params(params)
    for r in range(len(base)):  # boxes fill slot after slot, box after box
        mine = np.flatnonzero(res.robot == r)
        mine = mine[np.argsort(res.t_start[mine], kind="stable")]
        k = np.arange(len(mine))
        np.testing.assert_array_equal(res.box[mine], k // res.items_per_box)
        np.testing.assert_array_equal(res.slot[mine], k % res.items_per_box)
    lost = np.flatnonzero(res.robot < 0)
    lr = np.full(len(items), len(base) - 1) if loss_robot is None else loss_robot
    np.testing.assert_array_equal(res.miss_robot[lost], lr[lost])
    expect = (items[lost, 0] - np.asarray(base)[lr[lost]] - p.x_min_mm) / p.belt_speed_mm_s
    np.testing.assert_allclose(res.lost_t[lost], np.maximum(expect, 0.0), rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------------------------
# scope beat
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("policy", ["fs", "greedy"])
def test_line_beat__one_robot_is_the_continuous_reference(policy):
    """K = 1, base 0: simulate_reference(..., mode="continuous") item for item, misses
    included (20 mm/s loses items of beats 1 and 2), and the same event log row for row."""
    lay = np.asarray(random_beats(jax.random.PRNGKey(3), SCENE, 3, stream=True))
    params = _params(20.0)
    run = simulate_reference(lay, params, policy, mode="continuous")
    res = simulate_line_reference(lay, params, base_x_mm=[0.0], scope="beat", policies=(policy,))
    assert res.sharing_ignored and res.missed == int(run.misses.sum()) > 0
    k, n, _ = lay.shape
    for b, beat in enumerate(run.beats):
        filled = beat.item >= 0
        g = b * n + beat.item[filled]
        np.testing.assert_array_equal(res.slot[g], np.flatnonzero(filled))
        assert np.all(res.box[g] == b) and np.all(res.robot[g] == 0)
        for name in ("t_start", "t_pick", "t_place", "pick_path", "place_path"):
            np.testing.assert_array_equal(getattr(res, name)[g], getattr(beat, name)[filled])
        np.testing.assert_array_equal(res.pick_x[g], beat.pick_xy[filled, 0])
        np.testing.assert_array_equal(res.place_y[g], beat.place_xy[filled, 1])
        np.testing.assert_array_equal(res.lost_t[b * n:(b + 1) * n], beat.lost_t)
    # the engine's event table of the same run, built from the one-robot reference
    ev_one = events_frame(types.SimpleNamespace(events=run, lost_t=run.lost_t), policy, "bottom_to_top")
    ev_line = line_events_reference(res)
    assert list(ev_line.columns) == list(EVENT_COLUMNS) + ["robot"] == list(LINE_EVENT_COLUMNS)
    assert (ev_line["robot"] == 0).all()
    ev_line = ev_line.drop(columns="robot")
    assert ev_line.astype(str).equals(ev_one.astype(str))


def test_line_beat__shifted_robot_sees_the_beats_in_its_frame():
    """One robot at b = -800 on the beats shifted by -800 does what the robot at 0 does."""
    lay = np.asarray(random_beats(jax.random.PRNGKey(4), SCENE, 2, stream=True))
    params = _params(15.0)
    ref = simulate_line_reference(lay, params, base_x_mm=[0.0], scope="beat", policies="greedy")
    res = simulate_line_reference(lay - np.array([800.0, 0.0]), params, base_x_mm=[-800.0], scope="beat",
                                  policies="greedy")
    np.testing.assert_array_equal(res.robot, ref.robot)
    np.testing.assert_allclose(res.t_pick, ref.t_pick, rtol=1e-9)
    np.testing.assert_allclose(res.pick_x, ref.pick_x - 800.0, atol=1e-6)


def test_line_beat__three_robots_take_whole_beats_first_free_first():
    lay = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 6, stream=True))
    params = _params(20.0)
    res = simulate_line_reference(lay, params, base_x_mm=BASE3, scope="beat", policies=("greedy", "fs", "greedy"),
                                  box_change_s=0.5)
    k, n, _ = lay.shape
    _check_invariants(res, lay[..., 0].ravel(), lay[..., 1].ravel(), params, BASE3, box_change=0.5)
    assert res.beat_robot.tolist()[:3] == [0, 1, 2]  # all free at 0: upstream first
    assert set(res.beat_robot.tolist()) == {0, 1, 2}
    boxes = [0, 0, 0]
    for b, r in enumerate(res.beat_robot):
        sl = slice(b * n, (b + 1) * n)
        got = res.robot[sl]
        assert np.all((got == r) | (got == -1)) and np.all(res.miss_robot[sl][got < 0] == r)
        assert np.all(res.box[sl][got >= 0] == boxes[r]) and np.all(res.miss_box[sl][got < 0] == boxes[r])
        boxes[r] += 1
    clocks = [0.0] * 3  # replay: each beat opens on the robot free first, ties upstream
    for b, r in enumerate(res.beat_robot):
        assert r == int(np.argmin(clocks)) and res.beat_t0[b] == clocks[r]
        sl = slice(b * n, (b + 1) * n)
        ends = res.t_place[sl][res.robot[sl] >= 0] + SCENE.place_dwell_s
        clocks[r] = ends.max(initial=res.beat_t0[b]) + 0.5


# ---------------------------------------------------------------------------------
# scope window: invariants of every rule
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("speed", [60.0, 150.0])
@pytest.mark.parametrize("rule", list(RULES))
def test_line_window__invariants_of_every_rule(rule, speed):
    """100 items over 1 m, 3 robots, boxes of 12 and 0.2 s box changes: at 150 mm/s every
    rule loses items."""
    sharing, kw = RULES[rule]
    items = _stream(7, n=100, length=1000.0)
    params = _params(speed)
    res = simulate_line_reference(items, params, base_x_mm=BASE3, scope="window", sharing=sharing,
                                  policies="greedy", items_per_box=12, box_change_s=0.2, **kw)
    n = len(items)
    owner = None
    if sharing == "every_nth" and not kw.get("fallback"):
        owner = np.arange(n) % 3
        assert np.all(res.robot[res.robot >= 0] == owner[res.robot >= 0])
    if sharing == "lanes":
        owner = np.searchsorted(kw["lanes_y_mm"], items[:, 1], side="right")
        lo = np.array([-np.inf] + kw["lanes_y_mm"])[res.robot[res.robot >= 0]]
        hi = np.array(kw["lanes_y_mm"] + [np.inf])[res.robot[res.robot >= 0]]
        y = items[res.robot >= 0, 1]
        assert np.all((lo <= y) & (y < hi))
    if sharing in ("quota", "every_nth") and owner is None:  # its owner or a robot downstream
        own = quota_owners(kw["quota"], n) if sharing == "quota" else np.arange(n) % 3
        taken = res.robot >= 0
        assert np.all(res.robot[taken] >= own[taken])
        assert speed < 100 or np.any(res.robot[taken] > own[taken])  # missed-part feedback
    _check_window(res, items, params, BASE3, box_change=0.2, loss_robot=owner)
    assert res.picked > 0 and (speed < 100 or res.missed > 0)


@pytest.mark.parametrize("shares", [[0.5, 0.3, 0.2], [0.4, 0.3, 0.3], [0.0, 0.25, 0.75], [1 / 3] * 3])
def test_quota__assignments_within_one_item_of_the_shares(shares):
    owners = quota_owners(shares, 200)
    counts = np.zeros(3)
    for i, o in enumerate(owners):
        counts[o] += 1
        assert np.all(np.abs(counts - np.asarray(shares) * (i + 1)) <= 1.0 + 1e-9)


def test_quota__equal_shares_is_every_nth_with_fallback():
    items = _stream(8)
    params = _params(200.0)
    kw = dict(base_x_mm=BASE3, scope="window", policies="greedy")
    a = simulate_line_reference(items, params, sharing="quota", quota=[1 / 3] * 3, **kw)
    b = simulate_line_reference(items, params, sharing="every_nth", fallback=True, **kw)
    np.testing.assert_array_equal(quota_owners([1 / 3] * 3, 60), np.arange(60) % 3)
    np.testing.assert_array_equal(a.robot, b.robot)
    np.testing.assert_array_equal(a.t_pick, b.t_pick)


def test_let_pass__never_predicting_is_free_and_an_idle_downstream_robot_gets_items():
    items = _stream(9)
    params = _params(30.0)
    kw = dict(base_x_mm=BASE3, scope="window", policies="greedy")
    free = simulate_line_reference(items, params, sharing="free", **kw)
    never = simulate_line_reference(items, params, sharing="let_pass", pick_cycle_s=1e9, **kw)
    np.testing.assert_array_equal(never.robot, free.robot)
    np.testing.assert_array_equal(never.t_pick, free.t_pick)
    assert free.picked_per_robot.tolist() == [60, 0, 0]  # free: the upstream robot does it all
    lp = simulate_line_reference(items, params, sharing="let_pass", scene=SCENE, **kw)
    assert lp.picked_per_robot[2] > 0 and lp.missed == 0


def test_even_flow__takes_the_item_between_the_smallest_gaps():
    """Three items inside robot 0's window [-400, 400] at t = 0 (x = 300, 390, 395; one more at
    1395, not entered): 2 g_prev g_next = 2*700*90, 2*90*5, 2*5*5 (a missing neighbour: the
    distance to the window's edge) -> x = 395 first; then 2*(700 - vt)*90 > 2*90*(10 + vt) -> 390,
    then 300. ``free`` with fs: x order."""
    items = np.array([[300.0, -200.0], [390.0, -250.0], [395.0, -150.0], [1395.0, -200.0]])
    params = _params(20.0)
    kw = dict(base_x_mm=[0.0, -800.0], scope="window", policies="fs")
    free = simulate_line_reference(items, params, sharing="free", **kw)
    even = simulate_line_reference(items, params, sharing="even_flow", **kw)
    order = lambda res: np.argsort(np.where(res.robot == 0, res.t_start, np.inf))[:3].tolist()  # noqa: E731
    assert order(free) == [0, 1, 2]
    assert order(even) == [2, 1, 0]
    one = dict(base_x_mm=[0.0], scope="window", policies="fs")  # the last robot: its policy
    np.testing.assert_array_equal(simulate_line_reference(items, params, sharing="even_flow", **one).t_pick,
                                  simulate_line_reference(items, params, sharing="free", **one).t_pick)


# ---------------------------------------------------------------------------------
# scope window: one robot
# ---------------------------------------------------------------------------------
def test_line_window__one_robot_fs_on_a_spread_stream_picks_in_x_order():
    items = _stream(10, n=30, length=30 * 250.0)
    items[:, 0] = SCENE.x_max_mm + 250.0 * np.arange(1, 31)  # one item at a time in the window
    params = _params(100.0)
    res = simulate_line_reference(items, params, base_x_mm=[0.0], scope="window", policies="fs")
    assert res.missed == 0
    assert np.all(np.diff(res.t_start) > 0)
    # each decision is the item's entry (the robot waited for it)
    np.testing.assert_allclose(res.t_start, (items[:, 0] - SCENE.x_max_mm) / 100.0, rtol=1e-12)
    _check_window(res, items, params, [0.0])


def test_line_window__one_slot_boxes_on_a_spread_stream_are_the_beat_scope():
    """Beats of one item, one slot per box, items one at a time: scope window = scope beat =
    the one-robot continuous reference."""
    x = SCENE.x_max_mm + 250.0 * np.arange(1, 21)
    y = np.random.default_rng(11).uniform(SCENE.belt_y_min_mm, SCENE.belt_y_max_mm, 20)
    items = np.stack([x, y], axis=1)
    params = _params(150.0, slots_mm=[[0.0, 200.0]])
    win = simulate_line_reference(items, params, base_x_mm=[0.0], scope="window", policies="greedy")
    beat = simulate_line_reference(items[:, None, :], params, base_x_mm=[0.0], scope="beat", policies="greedy")
    run = simulate_reference(items[:, None, :], params, "greedy", mode="continuous")
    assert win.missed == 0
    for name in ("t_start", "t_pick", "t_place", "pick_x", "place_x", "pick_path"):
        np.testing.assert_array_equal(getattr(win, name), getattr(beat, name))
    np.testing.assert_array_equal(win.t_pick, run.t_pick[:, 0])
    np.testing.assert_array_equal(win.box, np.arange(20))


# ---------------------------------------------------------------------------------
# the event log, the pick cycle, bad input
# ---------------------------------------------------------------------------------
def test_line_events__one_row_per_item_in_time_order():
    items = _stream(12)
    params = _params(200.0)
    res = simulate_line_reference(items, params, base_x_mm=BASE3, scope="window", sharing="lanes",
                                  lanes_y_mm=[-275.0, -175.0], policies=("fs", "greedy", "greedy_nc"))
    ev = line_events_reference(res, order="top_to_bottom")
    assert list(ev.columns) == list(LINE_EVENT_COLUMNS)
    assert sorted(ev["item"]) == list(range(len(items)))
    key = np.where(ev["status"] == "picked", ev["t_start_s"], ev["t_pick_s"])
    assert np.all(np.diff(key) >= 0)
    missed = ev[ev["status"] == "missed"]
    assert len(missed) == res.missed > 0 and missed["slot"].isna().all() and (missed["cause"] == "passed").all()
    np.testing.assert_array_equal(missed["robot"], np.searchsorted([-275.0, -175.0], items[missed["item"], 1],
                                                                   side="right"))
    assert (ev["policy"] == np.array(["fs", "greedy", "greedy_nc"])[ev["robot"]]).all()
    assert (ev["order"] == "top_to_bottom").all()
    picked = ev[ev["status"] == "picked"]
    np.testing.assert_array_equal(picked["beat"], res.box[picked["item"]])


def test_default_pick_cycle__two_moves_box_centre_to_band_centre_and_both_dwells():
    params = _params(50.0)
    law = MoveLaw(SCENE.h_mm, SCENE.corner_radius_mm, SCENE.v_max_mm_s, SCENE.a_max_mm_s2)
    d = math.hypot(0.0 - 0.0, -225.0 - 200.0)
    expect = 2 * move_duration_scalar(d, law) + SCENE.pick_dwell_s + SCENE.place_dwell_s
    got = default_pick_cycle_s(params, SCENE.belt_y_min_mm, SCENE.belt_y_max_mm, SCENE.box_center_xy_mm)
    assert got == pytest.approx(expect, rel=1e-15)
    with pytest.raises(ValueError, match="belt_y_min_mm"):
        default_pick_cycle_s(params, -75.0, -375.0, SCENE.box_center_xy_mm)


@pytest.mark.parametrize("kw, match", [
    (dict(scope="belt"), "scope"),
    (dict(sharing="round_robin"), "sharing"),
    (dict(base_x_mm=[0.0, 800.0]), "base_x_mm"),
    (dict(base_x_mm=[0.0, -500.0]), "base_x_mm"),
    (dict(base_x_mm=[]), "base_x_mm"),
    (dict(policies=("fs", "fs")), "policies"),
    (dict(policies=("nearest",)), "policies"),
    (dict(sharing="quota"), "quota"),
    (dict(sharing="quota", quota=[0.5, 0.6, -0.1]), "quota"),
    (dict(sharing="quota", quota=[0.5, 0.4, 0.2]), "quota"),
    (dict(sharing="quota", quota=[0.5, 0.5]), "quota"),
    (dict(sharing="lanes", lanes_y_mm=[-175.0, -275.0]), "lanes_y_mm"),
    (dict(sharing="lanes", lanes_y_mm=[-275.0]), "lanes_y_mm"),
    (dict(sharing="lanes", lanes_y_mm=[-400.0, -175.0], scene=SCENE), "lanes_y_mm"),
    (dict(sharing="let_pass"), "pick_cycle_s"),
    (dict(sharing="let_pass", pick_cycle_s=0.0), "pick_cycle_s"),
    (dict(box_change_s=-1.0), "box_change_s"),
    (dict(items_per_box=0), "items_per_box"),
    (dict(items_per_box=61), "items_per_box"),
    (dict(unsorted=True), "sorted"),
])
def test_line_reference__bad_input_names_the_parameter(kw, match):
    kw = dict(kw)
    items = _stream(13, n=5)
    if kw.pop("unsorted", False):
        items = items[::-1]
    args = dict(base_x_mm=BASE3, scope="window")
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        simulate_line_reference(items, _params(50.0), **args)


def test_line_reference__bad_input_of_the_beat_scope():
    lay = np.asarray(random_beats(jax.random.PRNGKey(0), SCENE, 1))
    with pytest.raises(ValueError, match="items_per_box"):
        simulate_line_reference(lay, _params(7.0), base_x_mm=[0.0], scope="beat", items_per_box=10)
    with pytest.raises(ValueError, match="items_xy"):
        simulate_line_reference(lay[0], _params(7.0), base_x_mm=[0.0], scope="beat")
    with pytest.raises(ValueError, match="items_xy"):
        simulate_line_reference(lay, _params(7.0), base_x_mm=[0.0], scope="window")
