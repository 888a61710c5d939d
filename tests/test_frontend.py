"""The front end in the engine: item streams, sensed runs (the engine on tracks), the
perfect-sensing equivalence, miss causes, wasted moves, no recompiles, bad input."""

from __future__ import annotations

import json

import jax
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.engine.events import events_frame, sensed_events_frame
from deltasort_jax.engine.frontend import check_vision, vision_run_jit
from deltasort_jax.engine.simulate import simulate_run
from deltasort_jax.engine.streams import StreamSpec, check_stream, draw_stream, draw_stream_stats
from deltasort_jax.engine.vision import vision_params, vision_sizes
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params

# a small box (12 slots) keeps the programs small; everything else is the paper's scene
SCENE = Scene(items_per_beat=12, box_rows=3, box_cols=4, item_density_per_m=120.0)
PERFECT = SCENE.replace(detect_prob=1.0, detect_sigma_mm=0.0, filter_tol_mm=1e-3, encoder_resolution_mm=0.0)
N = SCENE.items_per_beat


def _min_distance(xy):
    f = xy.reshape(-1, 2)
    d = np.sqrt(((f[:, None] - f[None]) ** 2).sum(-1))
    np.fill_diagonal(d, np.inf)
    return d.min()


# ---------------------------------------------------------------------------------
# streams
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("stream", [False, True])
def test_paper_stream_is_the_paper_layout(stream):
    key = jax.random.PRNGKey(3)
    assert np.array_equal(draw_stream(key, SCENE, 4, StreamSpec(), stream), random_beats(key, SCENE, 4, stream))


@pytest.mark.parametrize("spec,stream", [
    (StreamSpec("uniform", density_per_m=150.0), True),
    (StreamSpec("uniform", non_overlapping=True), False),
    (StreamSpec("poisson", rate_per_s=1.0, non_overlapping=True), True),
    (StreamSpec("clustered", cluster_size=4, cluster_spread_mm=15.0, non_overlapping=True), True),
    (StreamSpec("paper", non_overlapping=True), True),
])
def test_streams_shape_band_order_and_separation(spec, stream):
    check_stream(spec, SCENE, "continuous" if stream else "single", 7.0)
    xy, stats = draw_stream_stats(jax.random.PRNGKey(0), SCENE, 6, spec, stream, np.float64, 7.0)
    xy = np.asarray(xy)
    assert xy.shape == (6, N, 2)
    assert np.all(np.diff(xy[..., 0], axis=1) >= 0)  # x ascending within a beat
    assert np.all(xy[..., 1] >= SCENE.belt_y_min_mm) and np.all(xy[..., 1] <= SCENE.belt_y_max_mm)
    if stream:
        assert np.all(xy[1:, :, 0].min(axis=1) >= xy[:-1, :, 0].max(axis=1))  # the next N items fill the next box
    else:
        assert np.all(xy[..., 0] <= SCENE.x_max_mm) and np.all(xy[..., 0] > SCENE.x_min_mm)
    if spec.non_overlapping:
        dmin = min(_min_distance(b) for b in xy) if not stream else _min_distance(xy)
        assert dmin >= SCENE.item_diameter_mm * (1 - 1e-6)
        assert int(stats.overlaps) == 0 and not bool(stats.crowded) and 0 < float(stats.acceptance) <= 1
    again = draw_stream(jax.random.PRNGKey(0), SCENE, 6, spec, stream, np.float64, 7.0)
    assert np.array_equal(xy, np.asarray(again))  # deterministic by key


def test_poisson_gaps_follow_the_rate():
    spec = StreamSpec("poisson", rate_per_s=2.0)
    xy = np.asarray(draw_stream(jax.random.PRNGKey(1), SCENE, 1000, spec, True, np.float64, 10.0))
    gaps = np.diff(np.sort(xy[..., 0].ravel()))
    # mean gap v / rate = 5 mm; 12,000 exponential gaps: sd of the mean 0.046 mm
    assert abs(gaps.mean() - 10.0 / 2.0) < 0.2
    assert abs(gaps.std() / gaps.mean() - 1.0) < 0.05  # exponential: sd = mean


@pytest.mark.parametrize("spec,mode,match", [
    (StreamSpec("fancy"), "single", "--stream must be one of"),
    (StreamSpec("poisson"), "continuous", "--stream poisson needs --rate"),
    (StreamSpec("poisson", rate_per_s=1.0), "single", "needs --mode continuous"),
    (StreamSpec("poisson", rate_per_s=-1.0), "continuous", r"--rate must be in \(0, 1e6\]"),
    (StreamSpec("uniform", density_per_m=0.0), "single", r"--density must be in \(0, 1e6\]"),
    (StreamSpec("uniform", density_per_m=10.0), "single", "must fit in the workspace"),
    (StreamSpec("paper", density_per_m=10.0), "single", "--density applies to"),
    (StreamSpec("clustered", cluster_size=0), "single", "--cluster-size must be"),
    (StreamSpec("uniform", density_per_m=3000.0, non_overlapping=True), "continuous", "at most 0.45 fits"),
])
def test_stream_bad_input(spec, mode, match):
    with pytest.raises(ValueError, match=match):
        check_stream(spec, SCENE, mode, 7.0)


# ---------------------------------------------------------------------------------
# the engine on tracks
# ---------------------------------------------------------------------------------
def _sensed(scene, layout, policy, mode, speed, dtype=np.float64, key=5):
    params = make_params(scene, "bottom_to_top", speed, dtype=dtype)
    n = N * (layout.shape[0] if mode == "continuous" else 1)
    out = vision_run_jit(jax.random.PRNGKey(key), layout, params, vision_params(scene, dtype),
                         sizes=vision_sizes(scene, n), policy=policy, mode=mode)
    return jax.tree.map(np.asarray, out), params


@pytest.mark.parametrize("mode,policy,dtype", [
    ("single", "greedy", np.float64), ("continuous", "greedy", np.float32), ("continuous", "fs", np.float64),
])
def test_perfect_sensing_gives_the_events_of_perfect_positions(mode, policy, dtype):
    """detect_prob 1, no noise, trigger within the view: the sensed run is the run."""
    layout = np.asarray(random_beats(jax.random.PRNGKey(2), PERFECT, 4, mode == "continuous", dtype))
    speed = 60.0  # fast enough to lose items in continuous mode
    vr, params = _sensed(PERFECT, layout, policy, mode, speed, dtype)
    ref = jax.tree.map(np.asarray, jax.jit(lambda lay, p: simulate_run(lay, p, policy, mode))(layout, params))
    assert int(vr.metrics["tracks"]) == layout.shape[0] * N
    assert float(vr.metrics["position_error_mm_mean"]) == 0.0
    a = events_frame(ref, policy, "bottom_to_top")
    b = sensed_events_frame(vr, policy, "bottom_to_top", mode, N)
    pd.testing.assert_frame_equal(a, b)
    if mode == "continuous":
        assert (a["status"] == "missed").any()  # the comparison covers lost items


def test_duplicates_are_phantoms_and_bad_grips_fail():
    """Noise larger than the filter tolerance makes duplicate tracks (phantom picks of
    an item already placed); a gripper tolerance below the noise makes failed picks.
    Every item is placed at most once, every slot filled at most once, and every
    lost item has a cause."""
    scene = SCENE.replace(detect_sigma_mm=3.0, filter_tol_mm=4.0, grip_tol_mm=2.0, detect_prob=0.9)
    spec = StreamSpec("uniform", non_overlapping=True)
    layout = np.asarray(draw_stream(jax.random.PRNGKey(4), scene, 6, spec, True, np.float64))
    vr, _ = _sensed(scene, layout, "greedy", "continuous", 5.0)
    df = sensed_events_frame(vr, "greedy", "bottom_to_top", "continuous", N)
    counts = df["status"].value_counts()
    assert counts.get("phantom", 0) > 0 and counts.get("pick_failed", 0) > 0
    picked = df[df.status == "picked"]
    assert not picked["item"].duplicated().any()
    assert not picked[["beat", "slot"]].duplicated().any() and picked["slot"].max() < N
    missed = df[df.status == "missed"]
    assert set(missed["cause"]) <= {"passed", "undetected", "merged", "pick_failed"}
    assert missed["cause"].notna().all()
    assert len(picked) + len(missed) == layout.shape[0] * N  # every item placed or lost, once
    wasted = df[df.status.isin(["phantom", "pick_failed"])]
    assert wasted["t_place_s"].isna().all() and wasted["slot"].isna().all()
    # time never goes back within the run
    att = df[df.status != "missed"].sort_values("t_start_s")
    assert np.all(np.diff(att["t_start_s"].to_numpy()) >= 0)
    assert np.all(att["t_pick_s"].to_numpy() >= att["t_start_s"].to_numpy())
    # the picks grip the item where it truly is (within the gripper's tolerance)
    x0 = layout[..., 0].ravel()
    y0 = layout[..., 1].ravel()
    items = picked["item"].to_numpy()
    x_true = x0[items] - 5.0 * picked["t_pick_s"].to_numpy()
    d = np.hypot(picked["pick_x_mm"].to_numpy() - x_true, picked["pick_y_mm"].to_numpy() - y0[items])
    assert np.all(d <= scene.grip_tol_mm + 1e-6)


def test_undetected_items_are_never_picked():
    scene = SCENE.replace(detect_prob=0.0, detect_sigma_mm=3.0, filter_tol_mm=4.0, grip_tol_mm=2.0)
    layout = np.asarray(draw_stream(jax.random.PRNGKey(4), scene, 6, StreamSpec("uniform", non_overlapping=True),
                                    True, np.float64))
    vr, _ = _sensed(scene, layout, "greedy", "continuous", 5.0)  # the program of the test above
    df = sensed_events_frame(vr, "greedy", "bottom_to_top", "continuous", N)
    assert (df.status == "missed").all() and (df.cause == "undetected").all() and len(df) == 6 * N


def test_no_recompile_across_speeds_and_noise():
    layout = np.asarray(draw_stream(jax.random.PRNGKey(4), SCENE, 6, StreamSpec("uniform", non_overlapping=True),
                                    True, np.float64))
    base = SCENE.replace(detect_sigma_mm=3.0, filter_tol_mm=4.0, grip_tol_mm=2.0)
    _sensed(base, layout, "greedy", "continuous", 5.0)
    size = vision_run_jit._cache_size()
    for speed, sigma, prob, tol in ((9.0, 1.5, 0.7, 3.0), (12.0, 0.0, 1.0, 1.0)):
        scene = base.replace(detect_sigma_mm=sigma, detect_prob=prob, filter_tol_mm=tol, frame_latency_s=0.2)
        _sensed(scene, layout, "greedy", "continuous", speed)
    assert vision_run_jit._cache_size() == size  # speeds, noise, probability, tolerances are traced


@pytest.mark.parametrize("changes,match", [
    ({"camera_fov_x_min_mm": 600.0, "camera_fov_x_max_mm": 600.0}, "an empty field of view"),
    ({"camera_fov_x_min_mm": 300.0}, "must be >= x_max_mm"),
    ({"camera_fov_x_max_mm": 2e5}, "camera_fov_x_max_mm must lie in"),
    ({"camera_trigger_mm": 0.0}, r"camera_trigger_mm must be in \(0"),
    ({"detect_prob": 1.5}, r"detect_prob must be in \[0, 1\]"),
    ({"detect_sigma_mm": -1.0}, r"detect_sigma_mm must be in \[0"),
    ({"filter_tol_mm": -1.0}, r"filter_tol_mm must be in \[0"),
    ({"grip_tol_mm": -0.5}, r"grip_tol_mm must be in \[0"),
    ({"frame_latency_s": -0.1}, r"frame_latency_s must be in \[0"),
    ({"encoder_resolution_mm": 50.0}, "encoder_resolution_mm must be in"),
])
def test_front_end_scene_bad_input(changes, match):
    with pytest.raises(ValueError, match=match):
        SCENE.replace(**changes)


def test_vision_checks():
    with pytest.raises(ValueError, match="filter_tol_mm must be < item_diameter_mm"):
        check_vision(SCENE.replace(filter_tol_mm=25.0), StreamSpec("uniform", non_overlapping=True), 7.0)
    with pytest.raises(ValueError, match="--speed must be > 0"):
        check_vision(SCENE, StreamSpec(), 0.0)
    warnings = check_vision(SCENE.replace(camera_trigger_mm=250.0), StreamSpec(), 7.0)
    assert len(warnings) == 1 and "unseen" in warnings[0]
    assert check_vision(SCENE, StreamSpec(), 7.0) == []


# ---------------------------------------------------------------------------------
# the command line (in process: the programs compiled above are reused)
# ---------------------------------------------------------------------------------
def test_cli_vision_json_and_simulate_vision(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text("preset = \"paper\"\nitems_per_beat = 12\nbox_rows = 3\nbox_cols = 4\n"
                     "item_density_per_m = 120.0\ndetect_prob = 1.0\ndetect_sigma_mm = 0.0\n"
                     "encoder_resolution_mm = 0.0\nfilter_tol_mm = 0.001\n")
    assert main(["vision", "--json", "--scene", str(scene), "--seeds", "2", "--beats", "3", "--speed", "8"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("items", "frames", "detections", "tracks", "duplicate_tracks", "merged_items", "undetected_items",
                "position_error_mm_mean", "position_error_mm_p99", "pick_success_rate", "misses_by_cause"):
        assert key in out
    assert out["items"] == out["tracks"] == 2 * 3 * 12 and out["pick_success_rate"] == 1.0
    e1, e2 = tmp_path / "a.csv", tmp_path / "b.csv"
    # the program of test_perfect_sensing_gives_the_events_of_perfect_positions[continuous-fs-float64]
    common = ["simulate", "--scene", str(scene), "--mode", "continuous", "--beats", "4", "--speed", "60", "--x64",
              "--policy", "fs", "--seed", "2"]
    assert main([*common, "--events", str(e1)]) == 0
    capsys.readouterr()
    assert main([*common, "--vision", "--events", str(e2), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["vision"] is True and summary["phantom"] == summary["pick_failed"] == 0
    assert sum(summary["misses_by_cause"].values()) == summary["misses"] == summary["misses_by_cause"]["passed"]
    pd.testing.assert_frame_equal(pd.read_csv(e1), pd.read_csv(e2))
    assert main(["simulate", "--vision", "--speed", "0"]) == 2
    assert "deltasort: error: --speed must be > 0" in capsys.readouterr().err
    assert main(["simulate", "--stream", "poisson", "--rate", "2"]) == 2
    assert "needs --mode continuous" in capsys.readouterr().err


def test_bench_vision_reports_every_filter_path_and_the_share(capsys):
    assert main(["bench", "--vision", "--batch", "2", "--beats", "1", "--repeats", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("filter_s", "filter_scan_s", "filter_frames_s", "engine_s", "sensed_s"):
        assert out[key] > 0, key
    assert out["streams"] == 2 and out["items"] == 2 * Scene().items_per_beat
    assert out["front_end_share"] == pytest.approx((out["sensed_s"] - out["engine_s"]) / out["engine_s"])
    assert out["missed_perfect"] == out["missed_sensed"] == 0 and out["front_end_share_target"] == 0.3
