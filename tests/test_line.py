"""The line of robots (docs/line.md): the engine against the independent event-by-event
reference (baselines/line_reference.py) for every rule, K = 1 = continuous simulate, the
CLI and its errors."""

from __future__ import annotations

import dataclasses
import json
from functools import cache

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.baselines.line_reference import simulate_line_reference
from deltasort_jax.cli.main import main
from deltasort_jax.engine.line import (
    LineSpec,
    item_owners,
    quota_owners,
    simulate_line_window,
    window_items_needed,
)
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import load_scene, make_params
from deltasort_jax.runtime.line import (
    line_params,
    line_spec,
    make_line,
    run_line_batch,
    sorted_stream,
)
from deltasort_jax.runtime.parallel import programs_compiled

SCENE = load_scene("paper")
BASE3 = (0.0, -800.0, -1600.0)
BOX = 12  # slots per box in the reference comparisons: boxes change often
RULES = {  # case -> make_line keywords
    "free": dict(sharing="free"),
    "every_nth": dict(sharing="every_nth"),
    "every_nth_fallback": dict(sharing="every_nth", fallback=True),
    "quota": dict(sharing="quota", quota=(0.5, 0.3, 0.2)),
    "lanes": dict(sharing="lanes", lanes_y_mm=(-275.0, -175.0)),
    "let_pass": dict(sharing="let_pass"),
    "even_flow": dict(sharing="even_flow"),
}
N_STREAMS = 100
N_ITEMS = 24


def _streams(seed, b=N_STREAMS, n=N_ITEMS, length=120.0):
    """b streams of n items uniform over ``length`` mm upstream of x_max (x sorted)."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(SCENE.x_max_mm - 100.0, SCENE.x_max_mm + length, (b, n)), axis=1)
    y = rng.uniform(SCENE.belt_y_min_mm, SCENE.belt_y_max_mm, (b, n))
    return np.stack([x, y], axis=-1)


@cache
def _batched(spec: LineSpec):
    return jax.jit(jax.vmap(lambda it, v, own, params, lp: simulate_line_window(
        it, params._replace(belt_speed_mm_s=v), lp._replace(owner=own), spec), in_axes=(0, 0, 0, None, None)))


def _engine(cfg, items, speeds, box=BOX):
    params = make_params(SCENE, "bottom_to_top", 50.0, dtype=np.float64)
    lp = line_params(SCENE, cfg, None, np.float64)
    lp = lp._replace(slots_mm=lp.slots_mm[:, :box])
    params = params._replace(slots_mm=params.slots_mm[:box])
    owner = item_owners(items[..., 1], cfg.sharing, cfg.robots, cfg.quota, cfg.lanes_y_mm)
    spec = line_spec(SCENE, cfg, items)
    res = jax.tree_util.tree_map(np.asarray, _batched(spec)(jnp.asarray(items), jnp.asarray(speeds), owner,
                                                            params, lp))
    assert not res.overflow.any()
    return res


@pytest.mark.parametrize("case", list(RULES))
def test_engine_matches_the_reference_on_100_streams(case):
    cfg = make_line(SCENE, 3, scope="window", box_change_s=0.2, **RULES[case])
    _compare(cfg, case, _streams(list(RULES).index(case)), np.random.default_rng(7).uniform(40.0, 300.0, N_STREAMS))


@pytest.mark.parametrize("k, policies, rule", [
    (2, ("fs", "greedy"), dict(sharing="free")),
    (4, ("greedy", "greedy_nc", "fs", "greedy"), dict(sharing="every_nth", fallback=True)),
    (2, ("greedy_nc", "fs"), dict(sharing="let_pass")),
])
def test_engine_matches_the_reference_for_other_robot_counts_and_mixed_policies(k, policies, rule):
    cfg = make_line(SCENE, k, scope="window", box_change_s=0.1, policies=policies, orders=("bottom_to_top",) * k,
                    **rule)
    _compare(cfg, f"K={k} {rule}", _streams(10 + k, b=50, n=30, length=100.0),
             np.random.default_rng(k).uniform(40.0, 300.0, 50))


def _compare(cfg, case, items, speeds):
    eng = _engine(cfg, items, speeds)
    base = list(cfg.base_x_mm)
    lost_total = 0
    for s in range(items.shape[0]):
        params = make_params(SCENE, "bottom_to_top", float(speeds[s]), dtype=np.float64)
        params = params._replace(slots_mm=params.slots_mm[:BOX])
        ref = simulate_line_reference(items[s], params, base_x_mm=base, scope="window",
                                      sharing=cfg.sharing, fallback=cfg.fallback, quota=cfg.quota,
                                      lanes_y_mm=cfg.lanes_y_mm, box_change_s=cfg.box_change_s,
                                      policies=cfg.policies, scene=SCENE)
        msg = f"{case} stream {s} at {speeds[s]:.1f} mm/s"
        np.testing.assert_array_equal(eng.robot[s], ref.robot, err_msg=msg)
        np.testing.assert_array_equal(eng.box[s], ref.box, err_msg=msg)
        np.testing.assert_array_equal(eng.slot[s], ref.slot, err_msg=msg)
        for f in ("t_start", "t_pick", "t_place"):
            np.testing.assert_allclose(getattr(eng, f)[s], getattr(ref, f), rtol=1e-6, atol=1e-9, err_msg=msg)
        np.testing.assert_allclose(eng.pick_xy[s, :, 0], ref.pick_x, rtol=1e-6, atol=1e-6, err_msg=msg)
        np.testing.assert_allclose(eng.lost_t[s], ref.lost_t, rtol=1e-6, err_msg=msg)
        lost_total += int(np.sum(ref.robot < 0))
    assert lost_total > 0  # the speeds reach overload: losses are compared too


def test_quota_owners_stay_within_one_item_of_the_shares():
    for q in ([0.5, 0.3, 0.2], [0.25] * 4, [0.7, 0.3], [1 / 3] * 3):
        own = quota_owners(500, q)
        counts = np.stack([np.cumsum(own == r) for r in range(len(q))], axis=1)
        target = np.arange(1, 501)[:, None] * np.asarray(q)[None, :]
        assert np.abs(counts - target).max() < 1.0


def test_cli_line_robots_1_writes_the_events_of_continuous_simulate(tmp_path, capsys):
    a, b = tmp_path / "line.csv", tmp_path / "sim.csv"
    assert main(["line", "--robots", "1", "--beats", "3", "--speed", "8", "--events", str(a)]) == 0
    assert main(["simulate", "--mode", "continuous", "--beats", "3", "--speed", "8", "--events", str(b)]) == 0
    la, sb = pd.read_csv(a), pd.read_csv(b)
    assert (la.robot == 0).all()
    pd.testing.assert_frame_equal(la.drop(columns="robot"), sb)


def test_cli_line_json_keys_and_invariants(tmp_path, capsys):
    ev = tmp_path / "e.csv"
    assert main(["line", "--robots", "3", "--sharing", "quota", "--quota", "0.4", "0.3", "0.3", "--scope",
                 "window", "--speed", "30", "--beats", "4", "--events", str(ev), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("robots", "base_x_mm", "items", "picked", "missed", "picked_per_robot", "utilisation_per_robot",
                "missed_by_cause", "total_time_s", "throughput_items_per_min"):
        assert key in out
    assert out["base_x_mm"] == [0.0, -800.0, -1600.0]
    assert out["picked"] + out["missed"] == out["items"] == 240
    df = pd.read_csv(ev)
    assert df.item.is_unique  # every item picked or lost exactly once
    assert set(df.item) == set(range(240))
    picked = df[df.status == "picked"]
    for r, rows in picked.groupby("robot"):
        rows = rows.sort_values("t_start_s")
        assert (rows.t_start_s.to_numpy()[1:] >= rows.t_place_s.to_numpy()[:-1] + SCENE.place_dwell_s - 1e-6).all()
        b = out["base_x_mm"][r]
        assert ((rows.pick_x_mm > SCENE.x_min_mm + b) & (rows.pick_x_mm <= SCENE.x_max_mm + b + 1e-6)).all()


def test_a_buffer_smaller_than_a_window_is_flagged_never_silent():
    cfg = make_line(SCENE, 2, scope="window")
    lay = np.asarray(random_beats(jax.random.PRNGKey(1), SCENE, 8, stream=True))[None]
    items, _ = sorted_stream(lay)
    full = line_spec(SCENE, cfg, items)
    assert full.window_items > window_items_needed(items[0, :, 0], SCENE.x_max_mm - SCENE.x_min_mm)
    small = dataclasses.replace(full, window_items=32)
    params = make_params(SCENE, "bottom_to_top", 20.0, dtype=np.float64)
    lp = line_params(SCENE, cfg, item_owners(items[..., 1], "free", 2)[0], np.float64)
    assert bool(simulate_line_window(jnp.asarray(items[0]), params, lp, small).overflow)
    assert not bool(simulate_line_window(jnp.asarray(items[0]), params, lp, full).overflow)


def test_no_recompile_across_speeds():
    cfg = make_line(SCENE, 2, scope="window", sharing="every_nth")
    lay = np.asarray(random_beats(jax.random.PRNGKey(2), SCENE, 3, stream=True))[None].repeat(4, axis=0)
    run_line_batch(SCENE, cfg, lay, [7.0, 8.0, 9.0, 10.0], chunk=4)
    from deltasort_jax.runtime.line import _summary_kernel  # noqa: PLC0415 -- a private cache, inspected

    items, _ = sorted_stream(lay)
    fn = _summary_kernel(line_spec(SCENE, cfg, items))
    before = programs_compiled(fn)
    run_line_batch(SCENE, cfg, lay, [12.0, 13.0, 14.0, 15.0], chunk=4)
    assert programs_compiled(fn) == before


@pytest.mark.parametrize("argv, message", [
    (["--robots", "0"], "--robots must be an integer in [1, 16]"),
    (["--robots", "2", "--spacing-mm", "500"], "--spacing-mm (robot spacing 500 mm) must be >= the workspace length"),
    (["--robots", "2", "--sharing", "quota", "--quota", "0.5", "0.6"], "--quota shares must sum to 1"),
    (["--robots", "2", "--sharing", "quota", "--quota", "-0.5", "1.5"], "--quota shares must be >= 0"),
    (["--robots", "3", "--sharing", "quota", "--quota", "0.5", "0.5"], "--quota must have 3 entries"),
    (["--robots", "3", "--sharing", "lanes", "--lanes-y-mm", "-200", "-250"], "strictly increasing"),
    (["--robots", "2", "--sharing", "lanes", "--lanes-y-mm", "-400"], "inside the item band"),
    (["--robots", "2", "--sharing", "fifo"], "--sharing must be one of free, every_nth"),
    (["--robots", "2", "--scope", "box"], "--scope must be one of beat, window"),
])
def test_bad_input_is_a_clear_error(argv, message, capsys):
    assert main(["line", *argv, "--beats", "2"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deltasort: error: ") and message in err


def test_scene_toml_robots_and_line_tables(tmp_path, capsys):
    path = tmp_path / "line.toml"
    path.write_text('preset = "paper"\n\n[line]\nsharing = "quota"\nquota = [0.6, 0.4]\nscope = "window"\n\n'
                    '[[robots]]\nbase_x_mm = 0.0\norder = "top_to_bottom"\n\n'
                    '[[robots]]\nbase_x_mm = -900.0\npolicy = "fs"\n')
    assert main(["line", "--scene", str(path), "--beats", "2", "--speed", "14", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["robots"] == 2 and out["base_x_mm"] == [0.0, -900.0] and out["sharing"] == "quota"
    assert out["orders"] == ["top_to_bottom", "bottom_to_top"] and out["policies"] == ["greedy", "fs"]
    assert main(["scene", "--scene", str(path), "--json"]) == 0  # the line tables are not scene parameters
    capsys.readouterr()
    path.write_text('preset = "paper"\n[line]\nsharing = "free"\ncolour = "red"\n')
    assert main(["line", "--scene", str(path), "--beats", "2"]) == 2
    assert "unknown [line] key 'colour'" in capsys.readouterr().err


def test_line_vision_one_robot_is_simulate_vision_and_two_robots_account_for_every_item(tmp_path, capsys):
    a, b, c = tmp_path / "line.csv", tmp_path / "sim.csv", tmp_path / "two.csv"
    assert main(["line", "--robots", "1", "--vision", "--beats", "2", "--speed", "7", "--events", str(a)]) == 0
    assert main(["simulate", "--mode", "continuous", "--vision", "--beats", "2", "--speed", "7",
                 "--events", str(b)]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(a).drop(columns="robot"), pd.read_csv(b))
    capsys.readouterr()
    assert main(["line", "--robots", "2", "--vision", "--beats", "2", "--speed", "14", "--events", str(c),
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    df = pd.read_csv(c)
    final = df[df.status.isin(["picked", "missed"])]
    assert final.item.is_unique and len(final) == out["items"] == 120
    assert set(df.robot) == {0, 1} and out["vision"] is True


def test_line_runs_a_given_layout_file(tmp_path, capsys):
    from deltasort_jax.model.layouts import write_layout_csv  # noqa: PLC0415

    lay = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 3, stream=True))
    path = tmp_path / "layout.csv"
    write_layout_csv(path, lay)
    ev = tmp_path / "e.csv"
    assert main(["line", "--robots", "2", "--scope", "window", "--layout", str(path), "--speed", "16",
                 "--events", str(ev), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    df = pd.read_csv(ev)
    assert out["items"] == 180 and set(df.item) == set(range(180))
    picked = df[df.status == "picked"].set_index("item")
    x0 = lay.reshape(-1, 2)[picked.index.to_numpy(), 0]
    np.testing.assert_allclose(picked.pick_x_mm, x0 - 16.0 * picked.t_pick_s, atol=1e-3)  # the true position
