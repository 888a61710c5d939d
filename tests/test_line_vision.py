"""A line of robots on the front end's tracks in the window scope (``line --vision --scope
window``): perfect sensing gives the events of the true positions, a noisy camera keeps every
invariant of a sensed run (every true item placed at most once, phantoms only for items
already placed, failed grips only beyond the tolerance), and the CLI runs it."""

from __future__ import annotations

import json

import jax
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.engine.frontend import CAUSES
from deltasort_jax.engine.streams import StreamSpec, draw_stream
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import load_scene
from deltasort_jax.runtime.line import line_summary, make_line, run_line_events

SCENE = load_scene("paper")
PERFECT = SCENE.replace(detect_prob=1.0, detect_sigma_mm=0.0, filter_tol_mm=1e-3, encoder_resolution_mm=0.0)
BASE2 = (0.0, -800.0)


@pytest.mark.parametrize("rule,dtype", [
    (dict(sharing="free"), np.float64),
    (dict(sharing="lanes", lanes_y_mm=(-225.0,)), np.float32),
])
def test_perfect_sensing_in_the_window_scope_gives_the_events_of_the_true_positions(rule, dtype):
    layout = np.asarray(random_beats(jax.random.PRNGKey(3), PERFECT, 3, True, dtype))
    cfg = make_line(PERFECT, 2, base_x_mm=BASE2, scope="window", **rule)
    speed = 30.0  # fast enough for two robots to lose items
    truth = run_line_events(PERFECT, cfg, layout, speed, dtype=dtype)
    sensed = run_line_events(PERFECT, cfg, layout, speed, dtype=dtype, vision=True, seed=1)
    assert (truth["status"] == "missed").any() and set(truth["robot"]) == {0, 1}
    assert set(sensed["status"]) == {"picked", "missed"} and set(sensed["cause"].dropna()) == {"passed"}
    cols = [c for c in truth.columns if c != "cause"]
    pd.testing.assert_frame_equal(truth[cols].reset_index(drop=True), sensed[cols].reset_index(drop=True),
                                  check_dtype=False)


def test_a_noisy_camera_in_the_window_scope_keeps_the_invariants_of_a_sensed_run():
    """Noise above the filter tolerance makes duplicate tracks (phantom picks), a gripper
    tolerance below it makes failed picks; every true item ends placed once or missed once
    with a cause; a robot's attempts never overlap; a placed item was gripped within the
    tolerance of where the gripper went, inside its robot's window."""
    scene = SCENE.replace(detect_sigma_mm=3.0, filter_tol_mm=4.0, grip_tol_mm=2.0, detect_prob=0.9)
    spec = StreamSpec("uniform", non_overlapping=True)
    layout = np.asarray(draw_stream(jax.random.PRNGKey(4), scene, 4, spec, True, np.float64))
    cfg = make_line(scene, 2, base_x_mm=BASE2, scope="window", sharing="free")
    speed = 12.0
    df = run_line_events(scene, cfg, layout, speed, dtype=np.float64, vision=True, seed=2)
    counts = df["status"].value_counts()
    assert counts.get("phantom", 0) > 0 and counts.get("pick_failed", 0) > 0
    final = df[df["status"].isin(["picked", "missed"])]
    n = layout.shape[0] * layout.shape[1]
    assert final["item"].is_unique and len(final) == n
    assert set(df.loc[df["status"] == "missed", "cause"]) <= set(CAUSES)
    placed_at = df[df["status"] == "picked"].set_index("item")["t_pick_s"]
    ph = df[df["status"] == "phantom"]
    assert ph["item"].isin(placed_at.index).all()
    assert (ph["t_start_s"].to_numpy() >= placed_at[ph["item"]].to_numpy()).all()
    att = df[df["status"] != "missed"].sort_values("t_start_s")
    for _, rows in att.groupby("robot"):
        end = np.where(rows["status"] == "picked", rows["t_place_s"] + scene.place_dwell_s,
                       rows["t_pick_s"] + scene.pick_dwell_s)
        assert (rows["t_start_s"].to_numpy()[1:] >= end[:-1] - 1e-9).all()
    truth = layout.reshape(-1, 2)
    for status, within in (("picked", True), ("pick_failed", False)):
        rows = df[df["status"] == status]
        true_x = truth[rows["item"].to_numpy(), 0] - speed * rows["t_pick_s"].to_numpy()
        dist = np.hypot(rows["pick_x_mm"].to_numpy() - true_x, rows["pick_y_mm"].to_numpy()
                        - truth[rows["item"].to_numpy(), 1])
        assert (dist <= scene.grip_tol_mm + 1e-6).all() if within else (dist > scene.grip_tol_mm - 1e-6).all()
    picked = df[df["status"] == "picked"]
    local_x = picked["pick_x_mm"].to_numpy() - np.asarray(BASE2)[picked["robot"].to_numpy()]
    assert (local_x >= scene.x_min_mm - 1e-6).all() and (local_x <= scene.x_max_mm + 1e-6).all()
    assert picked[["robot", "beat", "slot"]].drop_duplicates().shape[0] == len(picked)  # every slot once
    # the summary counts the wasted attempts' time as busy (the engine's own busy time, per robot)
    summary = line_summary(scene, cfg, df)
    wasted = df[df["status"].isin(["pick_failed", "phantom"])]
    end = max((picked["t_place_s"] + scene.place_dwell_s).max(), (wasted["t_pick_s"] + scene.pick_dwell_s).max(),
              df.loc[df["status"] == "missed", "t_pick_s"].max())
    assert summary["total_time_s"] == pytest.approx(end, abs=1e-6)
    for r in (0, 1):
        mine = att[att["robot"] == r]
        busy = np.where(mine["status"] == "picked", mine["t_place_s"] + scene.place_dwell_s,
                        mine["t_pick_s"] + scene.pick_dwell_s) - mine["t_start_s"]
        assert summary["utilisation_per_robot"][r] == pytest.approx(busy.sum() / end, abs=2e-6)


def test_cli_line_vision_in_the_window_scope(capsys):
    """50 beats (the default): more padding rows after the tracks than the item buffer holds,
    which must neither stall the run nor count as an overflow."""
    assert main(["line", "--robots", "2", "--vision", "--scope", "window", "--sharing", "every_nth", "--fallback",
                 "--speed", "14", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["vision"] is True and out["scope"] == "window" and out["items"] == 3000
    assert out["picked"] + out["missed"] == 3000 and sum(out["picked_per_robot"]) == out["picked"]
    assert min(out["picked_per_robot"]) > 1000 and out["missed_by_cause"].get("merged", 0) > 0


def test_an_item_lost_after_a_failed_grip_is_lost_at_its_owners_window():
    """lanes: a track that placed nothing gives its item up where the truth run would, when
    it leaves its owner's window (not the last robot's), up to the track's position error."""
    scene = SCENE.replace(detect_sigma_mm=1.5, filter_tol_mm=6.0, grip_tol_mm=3.0, detect_prob=0.95)
    layout = np.asarray(draw_stream(jax.random.PRNGKey(1001), scene, 3, StreamSpec("uniform", non_overlapping=True),
                                    True, np.float64))
    cfg = make_line(scene, 2, base_x_mm=BASE2, scope="window", sharing="lanes", lanes_y_mm=(-225.0,))
    speed = 12.0
    df = run_line_events(scene, cfg, layout, speed, dtype=np.float64, vision=True, seed=1)
    missed = df[df["status"] == "missed"]
    assert (missed["robot"] == 0).any() and "pick_failed" in set(missed["cause"])
    x0 = layout.reshape(-1, 2)[missed["item"].to_numpy(), 0]
    own = (x0 - np.asarray(BASE2)[missed["robot"].to_numpy()] - scene.x_min_mm) / speed
    assert np.abs(missed["t_pick_s"].to_numpy() - own).max() <= 4 * scene.detect_sigma_mm / speed
