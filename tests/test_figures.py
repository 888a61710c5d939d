"""Figures and the analysis CLI commands, end to end with tiny sizes."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.report import figures as render
from deltasort_jax.studies import figures


def _refuse(constant):
    raise ValueError(f"non-strict JSON constant {constant}")


def _fake_inputs(out):
    """Small experiment CSVs in the formats figures.run and render.plot_all read."""
    rows = []
    for strat in ("GRS1", "GRS2"):
        for lam in (0.0, 100.0):
            for v in (7.0, 7.5, 8.0):
                rows.append({"strategy": strat, "order": "bottom_to_top", "lambda": lam, "belt_speed_mm_s": v,
                             "success_rate": float(v < 7.9), "mean_total_time_s": 1300.0, "mean_beat_time_s": 27.0,
                             "mean_misses": 0.0, "runs": 2, "matching_speed_mean_mm_s": 7.5,
                             "matching_speed_min_mm_s": 7.5, "matching_speed_max_mm_s": 7.5})
    pd.DataFrame(rows).to_csv(out / "lambda_grid.csv", index=False)
    pd.DataFrame({"strategy": ["FS1", "FS1", "GRS2", "GRS2"], "seed": [0, 1, 0, 1],
                  "matching_speed_mm_s": [7.1, 7.2, 7.6, 7.7]}).to_csv(out / "matching_speed.csv", index=False)
    pd.DataFrame({"order": "top_to_bottom", "belt_speed_mm_s": 0.0, "beat": 0, "generation": np.arange(1, 6),
                  "best_fitness_s": np.linspace(29.0, 28.5, 5)}).to_csv(out / "bounds_ga_history.csv", index=False)


def test_figures_run__writes_every_figure_as_a_nonempty_png(tmp_path):
    _fake_inputs(tmp_path)
    s = figures.run(tmp_path, quick=True, seed=0, progress=False, beats=2)
    expected = {"fig9_speed.png", "fig8_bow.png", "layout_sequences.png", "lambda_sensitivity.png",
                "matching_speed.png", "ga_convergence.png"}
    assert set(s["files"]) == expected
    assert not (tmp_path / "figures").exists()  # the study computes, the report draws
    assert render.plot_all(tmp_path) == s["files"]
    for f in expected:
        data = (tmp_path / "figures" / f).read_bytes()
        assert len(data) > 5000 and data[:8] == b"\x89PNG\r\n\x1a\n"
    t3 = pd.read_csv(tmp_path / "figures_table3_data.csv")  # Fig. 9 data computed (no table3.csv)
    assert set(t3["strategy"]) == {"FS1", "GRS1", "FS2", "GRS2"} and len(t3) == 24
    assert s["bow"]["peak_v_mm_s"] <= 5000.0 + 1e-6
    bow = pd.read_csv(tmp_path / "figures_bow.csv")  # Fig. 8's profiles, as drawn
    assert bow["v_mm_s"].max() == s["bow"]["peak_v_mm_s"] and bow["t_s"].iloc[-1] == s["bow"]["duration_s"]
    steps = pd.read_csv(tmp_path / "figures_layout.csv")  # the layout beat's picks per strategy
    assert list(steps["strategy"].unique()) == ["FS1", "GRS1", "FS2", "GRS2"]
    assert steps.groupby("strategy", sort=False)["beat_time_s"].first().to_dict() == s["layout_beat_time_s"]
    assert len(steps) == 4 * len(pd.read_csv(tmp_path / "figures_layout_items.csv"))  # a slot per item
    assert set(s["paper_fig9_slope_s_per_mm_s"]) == {"FS1", "GRS1", "FS2", "GRS2"}
    assert "fig9_speed.png" in render.report_md(tmp_path)


def test_figures_run__reads_table3_and_skips_missing_inputs_with_a_note(tmp_path):
    pd.DataFrame({"strategy": "FS1", "v_conveyor_mm_s": [6.0, 7.0], "mean_beat_time_s": [28.0, 28.1],
                  "sd_beat_time_s": [0.2, 0.2], "conveyor_distance_mm": [168.0, 196.7]}).to_csv(
        tmp_path / "table3.csv", index=False)
    s = figures.run(tmp_path, quick=True, seed=0, progress=False, beats=2)
    assert s["notes"]["fig9"] == "data from table3.csv"
    assert "skipped" in s["notes"]["lambda_sensitivity"] and "skipped" in s["notes"]["matching_speed"]
    assert "lambda_sensitivity.png" not in s["files"]
    assert s["data"]["fig9_speed.png"] == ["table3.csv"] and not (tmp_path / "figures_table3_data.csv").exists()
    assert render.plot_all(tmp_path) == s["files"]
    assert not (tmp_path / "figures" / "lambda_sensitivity.png").exists()
    md = render.report_md(tmp_path)
    assert "lambda_sensitivity: skipped" in md and "ga_convergence: skipped" in md


def test_plot_all__draws_nothing_without_the_study(tmp_path):
    assert render.plot_all(tmp_path) == [] and not (tmp_path / "figures").exists()
    assert "not found" in render.report_md(tmp_path)


def test_cli_analysis__commands_run_end_to_end(tmp_path, capsys):
    """The four commands with tiny sizes, and what their files must hold."""
    from deltasort_jax.model.scene import ORDERS, load_scene
    from deltasort_jax.report import bounds, calibration, lambda_search

    out = str(tmp_path)
    common = ["--quick", "--out", out, "--no-progress", "--json"]
    # tune-lambda: the grid, the optax trajectory and the exact scores of the tuned lambda
    assert main(["tune-lambda", *common, "--beats", "3", "--seeds", "1", "--speeds", "8.0,8.6",
                 "--lambdas", "0,100", "--steps", "2"]) == 0
    grid = pd.read_csv(tmp_path / "lambda_grid.csv")
    assert set(grid["strategy"]) == {"GRS1", "GRS2"} and set(grid["lambda"]) == {0.0, 100.0}
    assert {"belt_speed_mm_s", "success_rate", "mean_total_time_s"} <= set(grid.columns)
    tune = pd.read_csv(tmp_path / "lambda_tuning.csv")
    assert len(tune) == 2 * 2 and np.isfinite(tune["grad_log_lambda"]).all()
    lam = json.loads((tmp_path / "lambda_summary.json").read_text())
    assert all(d["lambda_optax"] > 0 for d in lam["results"].values())
    assert "lambda" in lambda_search.report_md(tmp_path)
    # bound: the lower bound below every simulated policy on every beat
    assert main(["bound", *common, "--beats", "3"]) == 0
    df = pd.read_csv(tmp_path / "bounds.csv")
    assert len(df) == 3 * 2 * 2 and set(df["belt_speed_mm_s"]) == {0.0, 7.0}
    best = df[["bt_fs_s", "bt_greedy_nc_s", "bt_greedy_s", "bt_assignment_s"]].min(axis=1)
    assert (df["bt_lower_bound_s"] <= best + 1e-9).all()
    assert "headroom" in bounds.report_md(tmp_path)
    # calibrate: the best scene validates, loads from its TOML and scores <= the default
    assert main(["calibrate", *common, "--candidates", "4", "--generations", "1", "--beats", "3",
                 "--top-k", "2"]) == 0
    cal = json.loads((tmp_path / "calibration_summary.json").read_text())
    assert cal["best_rescore"] <= cal["default_rescore"] + 1e-12
    # --quick skips the joint check: "checked": false and never "ok": true
    assert not cal["default_joint"]["checked"] and cal["default_joint"]["ok"] is None
    assert not cal["best_joint"]["checked"] and cal["best_joint"]["ok"] is None
    fit = load_scene(tmp_path / "paper_fit.toml")
    assert fit.a_max_mm_s2 == pytest.approx(cal["best_scene"]["a_max_mm_s2"], rel=1e-5)
    for order in ORDERS:
        np.testing.assert_allclose(fit.slots(order), np.asarray(cal["best_scene"]["slots_mm"][order]), atol=1e-3)
    load_scene(tmp_path / "max_gain.toml")
    cands = pd.read_csv(tmp_path / "calibration.csv")
    assert len(cands) == cal["candidates"] == 1 + 4 + 16 and cands["rank"].min() == 0
    assert cands.loc[cands["candidate"] == 0, "stage"].iloc[0] == 0  # the default is candidate 0
    assert "Calibration" in calibration.report_md(tmp_path)
    # figures from the files just written
    assert main(["figures", *common, "--beats", "2"]) == 0
    text = capsys.readouterr().out
    for name in ("figures/fig9_speed.png", "figures/lambda_sensitivity.png", "figures/layout_sequences.png"):
        assert (tmp_path / name).stat().st_size > 5000
    assert json.loads(text[text.rindex('{\n  "scene"'):])["quick"] is True
    for path in tmp_path.rglob("*.json"):  # strict JSON: no NaN / Infinity in any file written
        json.loads(path.read_text(), parse_constant=_refuse)


def test_cli_analysis__bad_sizes_exit_2(tmp_path, capsys):
    assert main(["bound", "--quick", "--out", str(tmp_path), "--beats", "0"]) == 2
    assert "beats must be >= 1" in capsys.readouterr().err
    assert main(["tune-lambda", "--quick", "--out", str(tmp_path), "--speeds", "8:7:0.1"]) == 2
    assert main(["calibrate", "--quick", "--out", str(tmp_path), "--write-preset", "../x"]) == 2
