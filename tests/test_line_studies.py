"""The line's studies, its benchmark and look-ahead planners as line robots (the CLI and the
Python API, small sizes)."""

from __future__ import annotations

import json

import pandas as pd

from deltasort_jax.cli.main import main
from deltasort_jax.model.scene import load_scene

SCENE = load_scene("paper")


def test_line_study_writes_its_files_and_its_report_section(tmp_path):
    from deltasort_jax.report.line import report_md  # noqa: PLC0415 -- the renderer, only here
    from deltasort_jax.studies import line as study  # noqa: PLC0415

    out = study.run(tmp_path, quick=True, progress=False,
                    sizes={"streams": 2, "beats": 2, "robots": (1, 2), "rules": ("beat", "free"),
                           "iters": 1, "densities": (), "chunk": 2})
    assert set(out["best_rule"]) == {"1", "2"}
    for name in ("line_matching_speed.csv", "line_overload.csv", "line_winners.csv", "line_robots_needed.csv",
                 "line_summary.json"):
        assert (tmp_path / name).exists()
    ms = pd.read_csv(tmp_path / "line_matching_speed.csv")
    assert len(ms) == 2 * (2 + 2) and ms.matching_speed_mm_s.notna().all()
    md = report_md(tmp_path)
    assert "## A line of robots" in md and "| 2 | free |" in md and (tmp_path / "figures" / "line.png").exists()

def test_bench_line_reports_decisions_per_second(capsys):
    assert main(["bench", "--line", "--robots", "2", "--batch", "2", "--beats", "1", "--repeats", "1", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("single_decisions_per_s", "line_beat_decisions_per_s", "line_window_decisions_per_s",
                "line_cost_ratio_beat", "line_cost_ratio_window", "device_kind"):
        assert out[key] > 0 if key != "device_kind" else out[key]
    assert out["line_beat_decisions"] == 2 * 2 * 1 * SCENE.items_per_beat

def test_han_continuous_study_writes_and_renders(tmp_path):
    from deltasort_jax.report.han_continuous import report_md  # noqa: PLC0415 -- the renderer, only here
    from deltasort_jax.studies import han_continuous  # noqa: PLC0415

    han_continuous.run(tmp_path, quick=True, progress=False,
                       sizes={"streams": 2, "beats": 2, "rates": (1.0, 4.0), "policies": ("FIFO", "nearest")})
    df = pd.read_csv(tmp_path / "han_continuous.csv")
    assert len(df) == 2 * 2 * 2 and (df.picked + df.missed == df["items"]).all()
    md = report_md(tmp_path)
    assert "| FIFO | nearest |" in md and (tmp_path / "figures" / "han_continuous.png").exists()

def test_planners_continuous_study_writes_and_renders(tmp_path):
    from deltasort_jax.report.planners_continuous import report_md  # noqa: PLC0415 -- the renderer, only here
    from deltasort_jax.studies import planners_continuous  # noqa: PLC0415

    out = planners_continuous.run(tmp_path, quick=True, progress=False,
                                  sizes={"streams": 2, "beats": 2, "iters": 1,
                                         "methods": ("FS (beat scope)", "FS (window)")})
    assert set(out["methods"]) == {"FS (beat scope)", "FS (window)"}
    md = report_md(tmp_path)
    assert "| FS (window) |" in md and "minus FS (beat scope)" in md

def test_planner_robots_in_the_window_scope(capsys):
    """A look-ahead planner decides for a line robot (one drop-off point, Poisson stream): every
    item once, and dp with one window (``--shifts 1``) of 1 (its base fs ranks the single item) is fs
    itself."""
    out = {}
    for argv in (["--policy", "dp", "--window", "1", "--shifts", "1"], ["--policy", "fs"]):
        assert main(["line", "--scene", "fixed_dropoff", "--stream", "poisson", "--rate", "3", "--speed", "150",
                     "--beats", "3", "--scope", "window", "--json", *argv]) == 0
        out[argv[1] + (argv[3] if len(argv) > 2 else "")] = json.loads(capsys.readouterr().out)
    for o in out.values():
        assert o["picked"] + o["missed"] == o["items"] == 36
    assert out["dp1"]["picked"] == out["fs"]["picked"] and out["dp1"]["total_time_s"] == out["fs"]["total_time_s"]

def test_matching_speed_of_two_robots_beats_one(capsys):
    speeds = {}
    for k in (1, 2):
        assert main(["line", "--robots", str(k), "--scope", "window", "--beats", "3", "--matching-speed",
                     "--json"]) == 0
        speeds[k] = json.loads(capsys.readouterr().out)["matching_speed_mm_s"]
    assert speeds[2] > 1.3 * speeds[1] > 0
