"""``deltasort animate``: frames of an event log (deltasort_jax/report/animate.py, cli/animate.py)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from matplotlib.animation import FFMpegWriter
from matplotlib.colors import to_rgb
from PIL import Image

from deltasort_jax.cli.main import main
from deltasort_jax.engine.frontend import CAUSES
from deltasort_jax.model.scene import Scene
from deltasort_jax.report import animate as an

SCENE = Scene()
V = SCENE.belt_speed_mm_s


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """(path, DataFrame) of a one-beat continuous run of the engine."""
    path = tmp_path_factory.mktemp("animate") / "events.csv"
    assert main(["simulate", "--mode", "continuous", "--beats", "1", "--events", str(path)]) == 0
    return path, pd.read_csv(path)


def _two_robots(df: pd.DataFrame) -> pd.DataFrame:
    """A line of two: robot 1 is a copy of the log 800 mm downstream, with its own items."""
    two = df.copy()
    two[["pick_x_mm", "place_x_mm"]] -= 800.0
    two["item"] += 10_000
    return pd.concat([df.assign(robot=0), two.assign(robot=1)], ignore_index=True)


def _frames(path) -> list[np.ndarray]:
    im = Image.open(path)
    out = []
    for k in range(im.n_frames):
        im.seek(k)
        out.append(np.asarray(im.convert("RGB"), np.int32))
    return out


def _near(img: np.ndarray, color: str, tol: float = 40.0) -> np.ndarray:
    rgb = np.asarray(to_rgb(color)) * 255.0
    return np.linalg.norm(img - rgb, axis=-1) < tol


# ---------------------------------------------------------------------------------
def test_cli_gif__has_one_frame_per_step_and_the_frames_change(log, tmp_path, capsys):
    path, _ = log
    out = tmp_path / "run.gif"
    argv = ["animate", "--events", str(path), "--out", str(out), "--from-s", "1", "--to-s", "3",
            "--fps", "10", "--speed-up", "1", "--dpi", "20"]
    assert main(argv) == 0
    expected = len(an.frame_times(1.0, 3.0, 10.0, 1.0))
    assert expected == 21
    assert Image.open(out).n_frames == expected
    assert f"{expected} frames" in capsys.readouterr().out
    frames = _frames(out)
    changed = [np.mean(np.any(a != b, axis=-1)) for a, b in zip(frames[:-1], frames[1:], strict=True)]
    assert min(changed) > 0.0  # every frame differs from the one before
    assert np.mean(np.any(frames[0] != frames[-1], axis=-1)) > 0.005


def test_frame_state__gripper_is_at_the_logged_points_at_the_logged_times(log):
    _, df = log
    rows = df[df["status"] == "picked"].iloc[[0, 7, 30]]
    track = an.prepare(df, SCENE)
    for _, r in rows.iterrows():  # three rows
        st = an._state(track, SCENE, float(r["t_pick_s"]))
        np.testing.assert_allclose(st["gripper_xy_mm"][0], [r["pick_x_mm"], r["pick_y_mm"]], atol=1e-6)
        st = an._state(track, SCENE, float(r["t_place_s"]))
        np.testing.assert_allclose(st["gripper_xy_mm"][0], [r["place_x_mm"], r["place_y_mm"]], atol=1e-6)
    # the public function agrees, and mid-move the gripper is on the straight line
    r = rows.iloc[1]
    st = an.frame_state(df, SCENE, r["t_pick_s"])
    np.testing.assert_allclose(st["gripper_xy_mm"][0], [r["pick_x_mm"], r["pick_y_mm"]], atol=1e-6)
    mid = 0.5 * (r["t_pick_s"] + SCENE.pick_dwell_s + r["t_place_s"])
    g = an.frame_state(df, SCENE, mid)["gripper_xy_mm"][0]
    a, b = np.array([r["pick_x_mm"], r["pick_y_mm"]]), np.array([r["place_x_mm"], r["place_y_mm"]])
    u = (b - a) / np.linalg.norm(b - a)
    assert abs(u[0] * (g - a)[1] - u[1] * (g - a)[0]) < 1e-3  # on the line
    assert 0.2 < np.dot(u, g - a) / np.linalg.norm(b - a) < 0.8  # part-way, by the motion law's symmetry


def test_gripper__moves_continuously_and_never_faster_than_v_max(log):
    _, df = log
    track = an.prepare(df, SCENE)
    dt = 0.002
    ts = np.arange(0.0, 3.0, dt)  # the first moves of the beat, at 2 ms
    xy = np.stack([an._state(track, SCENE, t)["gripper_xy_mm"][0] for t in ts])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=-1)
    assert step.max() <= SCENE.v_max_mm_s * dt * (1 + 1e-6)
    assert step.max() > 0.5 * SCENE.v_max_mm_s * dt  # it does reach speed
    np.testing.assert_allclose(xy[0], SCENE.start_xy_mm)  # from the start point


def test_frame_state__items_ride_the_belt_then_the_gripper_then_sit_in_their_slot(log):
    _, df = log
    r = df[df["status"] == "picked"].iloc[12]
    at = lambda t: an.frame_state(df, SCENE, t)
    i = int(np.nonzero(at(0.0)["item"] == r["item"])[0][0])
    st = at(r["t_pick_s"] - 2.0)
    assert an.ITEM_STATES[st["item_state"][i]] == "belt"
    np.testing.assert_allclose(st["item_xy_mm"][i], [r["pick_x_mm"] + 2.0 * V, r["pick_y_mm"]], atol=1e-9)
    st = at(0.5 * (r["t_pick_s"] + r["t_place_s"]))
    assert an.ITEM_STATES[st["item_state"][i]] == "carried"
    np.testing.assert_allclose(st["item_xy_mm"][i], st["gripper_xy_mm"][0])
    st = at(r["t_place_s"] + 1e-3)
    assert an.ITEM_STATES[st["item_state"][i]] == "boxed"
    np.testing.assert_allclose(st["item_xy_mm"][i], [r["place_x_mm"], r["place_y_mm"]])
    np.testing.assert_allclose(st["item_rgba"][i, :3], to_rgb(an.ROBOT_COLORS[0]))
    assert st["box_fill"][0] == int(r["slot"]) + 1 and st["box_beat"][0] == 0


def test_frame_state__a_lost_item_moves_on_in_its_cause_colour(log):
    _, df = log
    t_loss = 20.0
    lost = pd.DataFrame({"beat": [0], "item": [999], "status": ["missed"], "t_pick_s": [t_loss],
                         "cause": ["undetected"], "order": [df["order"].iloc[0]]})
    ev = pd.concat([df, lost], ignore_index=True)
    before, after = an.frame_state(ev, SCENE, t_loss - 1.0), an.frame_state(ev, SCENE, t_loss + 3.0)
    i = int(np.nonzero(after["item"] == 999)[0][0])
    centre = 0.5 * (SCENE.belt_y_min_mm + SCENE.belt_y_max_mm)
    assert an.ITEM_STATES[before["item_state"][i]] == "belt"
    assert an.ITEM_STATES[after["item_state"][i]] == "lost" and after["lost"] == 1
    np.testing.assert_allclose(after["item_xy_mm"][i], [SCENE.x_min_mm - 3.0 * V, centre])
    np.testing.assert_allclose(after["item_rgba"][i, :3], to_rgb(an.CAUSE_COLORS["undetected"]))
    assert set(an.CAUSE_COLORS) == set(CAUSES)


def test_two_robot_log__infers_both_bases_and_draws_two_workspaces(log, tmp_path):
    _, df = log
    ev = _two_robots(df)
    track = an.prepare(ev, SCENE)
    np.testing.assert_allclose(track.base_x_mm, [0.0, -800.0], atol=1e-4)
    t = float(df["t_place_s"].iloc[20])
    st = an.frame_state(ev, SCENE, t)
    assert st["gripper_xy_mm"].shape == (2, 2)
    np.testing.assert_allclose(st["gripper_xy_mm"][1] - st["gripper_xy_mm"][0], [-800.0, 0.0], atol=1e-3)
    out = tmp_path / "line.gif"
    res = an.animate(ev, SCENE, out, fps=4, speed_up=2.0, t0=t, t1=t + 1.0, dpi=40)
    assert res["robots"] == 2 and res["frames"] == Image.open(out).n_frames == 3
    img = _frames(out)[-1]
    cols = np.arange(img.shape[1])
    split = img.shape[1] // 2  # the axes span x from robot 1's x_min to robot 0's x_max
    for robot, side in ((0, cols >= split), (1, cols < split)):
        own = _near(img, an.ROBOT_COLORS[robot])
        assert own[:, side].sum() > 50, robot  # its workspace, box and items on its side
        assert own[:, ~side].sum() < 0.1 * own[:, side].sum(), robot
    # an explicit base overrides the inference
    assert an.prepare(ev, SCENE, base_x_mm=[10.0, -790.0]).base_x_mm.tolist() == [10.0, -790.0]


def test_single_mode_log_of_several_beats__is_refused(log):
    _, df = log
    again = pd.concat([df, df.assign(beat=1, item=df["item"] + 60)], ignore_index=True)
    with pytest.raises(ValueError, match="moves overlap in time"):
        an.prepare(again, SCENE)


# ---------------------------------------------------------------------------------
BAD = [
    ("missing-file", ["--events", "{tmp}/none.csv", "--out", "{tmp}/a.gif"], "--events: events file not found"),
    ("no-rows", ["--events", "{empty}", "--out", "{tmp}/a.gif"], "--events: the log has no rows"),
    ("t1-le-t0", ["--events", "{log}", "--out", "{tmp}/a.gif", "--from-s", "5", "--to-s", "5"],
     "--to-s must be > --from-s"),
    ("t0-after-log", ["--events", "{log}", "--out", "{tmp}/a.gif", "--from-s", "1e4"], "--from-s: the interval"),
    ("fps-0", ["--events", "{log}", "--out", "{tmp}/a.gif", "--fps", "0"], "--fps must be a number in (0, 100]"),
    ("speed-up-neg", ["--events", "{log}", "--out", "{tmp}/a.gif", "--speed-up", "-2"],
     "--speed-up must be a number in (0"),
    ("extension", ["--events", "{log}", "--out", "{tmp}/a.avi"], "--out {tmp}/a.avi: the suffix must be one of"),
    ("base-x-count", ["--events", "{log}", "--out", "{tmp}/a.gif", "--base-x-mm", "0", "1"],
     "--base-x-mm: needs one value per robot of the log (1)"),
    ("dpi", ["--events", "{log}", "--out", "{tmp}/a.gif", "--dpi", "1"], "--dpi must be an integer in [10, 600]"),
]
if not FFMpegWriter.isAvailable():
    BAD.append(("mp4-no-ffmpeg", ["--events", "{log}", "--out", "{tmp}/a.mp4"], "--out {tmp}/a.mp4: .mp4 needs ffmpeg"))


@pytest.mark.parametrize("argv, expected", [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_cli_bad_input__one_error_line_exit_2_nothing_written(argv, expected, log, tmp_path, capsys):
    empty = tmp_path / "empty.csv"
    empty.write_text(",".join(pd.read_csv(log[0], nrows=0).columns) + "\n")
    fill = lambda s: s.replace("{tmp}", str(tmp_path)).replace("{log}", str(log[0])).replace("{empty}", str(empty))
    assert main(["animate", *map(fill, argv)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("deltasort")]
    assert len(err) == 1 and err[0].startswith("deltasort: error: " + fill(expected).split(" ")[0]), err
    assert fill(expected) in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.csv"]
