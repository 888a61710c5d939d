"""The extension API: a policy registered by a plugin file works in every command with
no other edit (simulate with --events, the sweeps as a strategy NAME:ORDER,
joint-report), and bad plugins get one clear error before anything compiles."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

import deltasort_jax as ds
from deltasort_jax.cli.main import main
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.studies.strategies import check_strategies, get_strategy

REPO = Path(__file__).resolve().parents[1]
MAXY = str(REPO / "examples" / "maxy.py")
SMALL = ["--no-progress", "--no-jax-cache", "--chunk-size", "32"]


def test_plugin__maxy_simulates_with_events_and_picks_the_largest_y_first(tmp_path, capsys):
    events = tmp_path / "e.csv"
    rc = main(["--plugin", MAXY, "simulate", "--policy", "maxy", "--beats", "2", "--seed", "3",
               "--events", str(events), "--json"])
    assert rc == 0, capsys.readouterr().err
    ev = pd.read_csv(events)
    assert set(ev.policy) == {"maxy"} and (ev.status == "picked").all()
    layout = np.asarray(random_beats(jax.random.PRNGKey(3), ds.Scene(), 2))
    for b in range(2):
        got = ev[ev.beat == b].sort_values("slot").item.to_numpy() - b * layout.shape[1]  # item ids are global
        # single beats at 7 mm/s lose nothing, so "largest y first" is the order of y descending
        np.testing.assert_array_equal(got, np.argsort(-layout[b, :, 1], kind="stable"))


def test_registered_policy__equals_an_order_replay_of_its_own_choices():
    ds.register_policy("miny_test", lambda view, params: view.y_mm)
    layout = np.asarray(random_beats(jax.random.PRNGKey(1), ds.Scene(), 3, stream=True))
    params = ds.make_params(ds.Scene(), "top_to_bottom", 7.0)
    res = simulate_run_jit(layout, params, policy="miny_test", mode="continuous")
    rank = np.argsort(np.argsort(layout[..., 1], axis=1, kind="stable"), axis=1, kind="stable")
    replay = simulate_run_jit(layout, params, rank, policy="order", mode="continuous")
    np.testing.assert_array_equal(np.asarray(res.events.item), np.asarray(replay.events.item))
    np.testing.assert_array_equal(np.asarray(res.t_end_s), np.asarray(replay.t_end_s))


def test_plugin_strategy__runs_in_table2_table3_table4_matching_speed_and_joint_report(tmp_path, capsys):
    out = str(tmp_path / "r")
    common = ["--out", out, *SMALL]
    assert main(["--plugin", MAXY, "table2", *common, "--beats", "4", "--protocol-beats", "2", "--ges-beats", "0",
                 "--strategies", "FS1", "maxy:top_to_bottom"]) == 0, capsys.readouterr().err
    stats = pd.read_csv(Path(out) / "table2_stats.csv").set_index("strategy")
    assert {"FS1", "FS2", "maxy:top_to_bottom"} <= set(stats.index)
    assert stats.loc["maxy:top_to_bottom", "baseline"] == "FS2"
    assert np.isfinite(stats.loc["maxy:top_to_bottom", "gain_pct"])
    assert "BT_maxy:top_to_bottom_s" in pd.read_csv(Path(out) / "table2_beats.csv").columns
    assert main(["--plugin", MAXY, "table3", *common, "--beats", "3", "--speeds", "7", "8",
                 "--strategies", "maxy:bottom_to_top"]) == 0
    t3 = pd.read_csv(Path(out) / "table3.csv")
    assert set(t3.strategy) == {"maxy:bottom_to_top"} and len(t3) == 2
    assert main(["--plugin", MAXY, "table4", *common, "--seeds", "2", "--beats", "3", "--speeds", "7",
                 "--strategies", "maxy:top_to_bottom", "FS2"]) == 0
    assert set(pd.read_csv(Path(out) / "table4.csv").strategy) == {"maxy:top_to_bottom", "FS2"}
    assert main(["--plugin", MAXY, "matching-speed", *common, "--seeds", "2", "--beats", "3", "--iters", "2",
                 "--grid-seeds", "0", "--bt-beats", "2", "--strategies", "maxy:top_to_bottom"]) == 0
    ms = pd.read_csv(Path(out) / "matching_speed_summary.csv")
    assert list(ms.strategy) == ["maxy:top_to_bottom"]
    capsys.readouterr()
    assert main(["--plugin", MAXY, "joint-report", "--policy", "maxy", "--beats", "1", "--json"]) == 0
    assert '"policy": "maxy"' in capsys.readouterr().out


def test_strategy_table__derives_names_baselines_and_plugin_strategies():
    assert check_strategies(["GRS2", "fs:bottom_to_top", "GRS2"]) == ("GRS2", "FS1")
    assert get_strategy("GRS1NC").engine_policy == "greedy" and get_strategy("GRS1NC").lam(5.0) == 0.0
    assert get_strategy("GES2").is_planner and get_strategy("GES2").baseline == "FS2"
    with pytest.raises(ValueError, match="planner"):
        check_strategies(["GES1"], planners=False)
    with pytest.raises(ValueError, match="not a registered policy"):
        get_strategy("nosuch:top_to_bottom")
    with pytest.raises(ValueError, match="order must be one of"):
        get_strategy("fs:sideways")


@pytest.mark.parametrize("body, message", [
    (None, "does not exist"),
    ("raise RuntimeError('boom')\n", "raised RuntimeError: boom"),
    ("import deltasort_jax as ds\nds.register_policy('badshape', lambda v, p: v.x_mm[:3])\n",
     "one cost per item"),
    ("import deltasort_jax as ds\nds.register_policy('Bad Name', lambda v, p: v.x_mm)\n", "policy name must match"),
    ("import deltasort_jax as ds\nds.register_policy('fs', lambda v, p: v.x_mm)\n", "already taken"),
    ("import deltasort_jax as ds\nds.register_policy('crash', lambda v, p: v.nosuch)\n",
     "its cost function raised AttributeError"),
])
def test_bad_plugin__exits_2_with_one_error_naming_the_plugin(tmp_path, capsys, body, message):
    path = tmp_path / "plug.py"
    if body is not None:
        path.write_text(body)
    rc = main(["--plugin", str(path), "simulate", "--policy", "fs", "--beats", "1"])
    err = capsys.readouterr().err
    assert rc == 2
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("deltasort: error: plugin") and message in lines[0], err
    assert "Traceback" not in err
