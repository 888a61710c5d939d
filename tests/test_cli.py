"""End-to-end tests of the core CLI: scene, simulate (events log), bench."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.engine.events import EVENT_COLUMNS
from deltasort_jax.model.layouts import random_beats, write_layout_csv
from deltasort_jax.model.scene import Scene

SCENE_KEYS = {
    "x_min_mm", "x_max_mm", "y_min_mm", "y_max_mm", "belt_y_min_mm", "belt_y_max_mm",
    "v_max_mm_s", "a_max_mm_s2", "h_mm", "corner_radius_mm", "pick_dwell_s", "place_dwell_s",
    "start_xy_mm", "slots_mm", "items_per_beat", "beat_length_mm", "lambda", "f_unit",
}


def test_scene_json__has_the_interface_keys(capsys):
    assert main(["scene", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert SCENE_KEYS <= set(data)
    assert set(data["slots_mm"]) == {"bottom_to_top", "top_to_bottom"}
    assert len(data["slots_mm"]["bottom_to_top"]) == data["items_per_beat"] == 60
    assert data["beat_length_mm"] == 200.0


def test_simulate_continuous__writes_a_time_ordered_event_log(tmp_path, capsys):
    ev = tmp_path / "events.csv"
    rc = main(["simulate", "--policy", "greedy", "--order", "top_to_bottom", "--speed", "7",
               "--mode", "continuous", "--beats", "4", "--events", str(ev), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    df = pd.read_csv(ev)
    assert list(df.columns) == list(EVENT_COLUMNS)
    picked = df[df.status == "picked"]
    assert len(picked) + summary["misses"] == 4 * 60
    assert picked["item"].is_unique
    assert (picked.groupby("beat")["slot"].apply(lambda s: s.is_unique)).all()
    t = picked["t_start_s"].to_numpy()
    assert np.all(np.diff(t) > 0)
    # next t_start >= t_place + place dwell
    dwell = Scene().place_dwell_s
    assert np.all(t[1:] >= picked["t_place_s"].to_numpy()[:-1] + dwell - 1e-4)
    assert abs(summary["total_time_s"] - (picked["t_place_s"].max() + dwell)) < 1e-3


def test_simulate__replays_a_layout_file_and_a_plan(tmp_path, capsys):
    import jax

    scene = Scene()
    lay = np.asarray(random_beats(jax.random.PRNGKey(3), scene, 2))
    path = tmp_path / "layout.csv"
    write_layout_csv(path, lay)
    ev = tmp_path / "ev.csv"
    assert main(["simulate", "--policy", "greedy", "--layout", str(path), "--events", str(ev),
                 "--x64", "--json"]) == 0
    first = json.loads(capsys.readouterr().out)
    # replaying the greedy's own pick sequence with the order policy gives the same times
    assert main(["simulate", "--policy", "order", "--plan", str(ev), "--layout", str(path),
                 "--x64", "--json"]) == 0
    second = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(first["beat_time_s"], second["beat_time_s"], rtol=1e-9)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["simulate", "--speed", "-1"], "belt_speed_mm_s"),
        (["simulate", "--policy", "best"], "policy"),
        (["simulate", "--order", "sideways"], "order"),
        (["simulate", "--mode", "batch"], "mode"),
        (["simulate", "--beats", "0"], "beats"),
        (["simulate", "--lambda", "-2"], "lambda"),
        (["bench", "--batch", "0"], "batch"),
        (["bench", "--policy", "order"], "policy"),
        (["bench", "--policy", "ga", "--batch", "2", "--numpy-beats", "3"], "numpy_beats"),
        (["bench", "--policy", "ga", "--pop-size", "1"], "pop_size"),
        (["simulate", "--policy", "order"], "plan"),
    ],
)
def test_cli__bad_input_is_a_clear_error(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("deltasort: error:") and needle in err


def test_simulate__layout_with_missing_column_is_rejected(tmp_path, capsys):
    path = tmp_path / "bad.csv"
    pd.DataFrame({"item": [0], "x_mm": [300.0]}).to_csv(path, index=False)
    assert main(["simulate", "--layout", str(path)]) == 2
    assert "y_mm" in capsys.readouterr().err


def test_scene_file__overrides_and_validates(tmp_path, capsys):
    good = tmp_path / "s.toml"
    good.write_text('a_max_mm_s2 = 50000.0\npick_dwell_s = 0.0\n')
    assert main(["scene", "--json", "--scene", str(good)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["a_max_mm_s2"] == 50000.0 and data["pick_dwell_s"] == 0.0
    bad = tmp_path / "bad.toml"
    bad.write_text('corner_radius_mm = 200.0\n')
    assert main(["scene", "--scene", str(bad)]) == 2
    assert "corner_radius_mm" in capsys.readouterr().err


def test_bench__prints_the_interface_keys(capsys):
    assert main(["bench", "--policy", "greedy", "--batch", "64", "--repeats", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("policy", "batch", "devices", "compile_s", "beats_per_s", "seconds_per_beat",
                "numpy_beats_per_s", "ratio", "beats_per_s_1device", "single_step_latency_s"):
        assert key in out
    assert out["batch"] == 64 and out["beats_per_s"] > 0
    assert abs(out["mean_beat_time_s"] - out["numpy_mean_beat_time_s"]) < 1e-2
