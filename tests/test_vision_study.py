"""The front-end study end to end on tiny sizes: files, summary, report section, figure."""

from __future__ import annotations

import pandas as pd

from deltasort_jax.files import read_json
from deltasort_jax.report.vision import FIGURE, report_md
from deltasort_jax.studies import vision

# one filter program for parts 1 and 2 (the scene's trigger; the largest tolerance is the scene's)
TINY = {"seeds": 1, "beats": 3, "speed": 7.0, "triggers": (40.0,), "sigmas": (0.5, 3.0), "tols": (2.0, 8.0),
        "tol_sigmas": (0.5,), "ms_seeds": 2, "ms_beats": 3, "ms_iters": 1, "ms_bracket": (5.0, 12.0),
        "ms_strategies": ("GRS",), "ms_sensings": ("perfect", "camera")}


def test_vision_study_tiny(tmp_path):
    summary = vision.run(tmp_path, quick=True, seed=3, progress=False, sizes=TINY)
    flt = pd.read_csv(tmp_path / "vision_filter.csv")
    tol = pd.read_csv(tmp_path / "vision_tolerance.csv")
    ms = pd.read_csv(tmp_path / "vision_matching_speed.csv")
    assert len(flt) == 2 and len(tol) == 2 * 2 and len(ms) == 2 * 2
    assert (flt["recall"] == 1.0).all()  # a trigger within the view sees every item
    low, high = flt.sort_values("detect_sigma_mm")["position_error_mm_mean"].tolist()
    assert 0 < low < high  # more noise, larger track errors
    # a tolerance below the noise splits items into duplicate tracks
    non = tol[tol["stream"] == "non_overlapping"].sort_values("filter_tol_mm")
    assert non["duplicate_rate"].iloc[0] > non["duplicate_rate"].iloc[1]
    assert set(ms["sensing"]) == {"perfect", "camera"} and set(ms["status"]) <= {"ok", "below_bracket",
                                                                                  "above_bracket"}
    s = read_json(tmp_path / vision.SUMMARY)
    assert s["recommended_trigger_mm"] == 40.0 and summary["recommended_trigger_mm"] == 40.0
    md = report_md(tmp_path)
    assert md.startswith("## The front end") and FIGURE in md and (tmp_path / FIGURE).exists()
    assert "matching speed" in md.lower()
