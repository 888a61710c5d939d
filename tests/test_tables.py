"""Tables 2-4 and the matching speed: statistics formulas, CSV schemas, the tables
against a direct computation on small samples, the bisection's threshold, bad input."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from deltasort_jax.cli.main import main
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime import parallel, sweeps
from deltasort_jax.runtime.sweeps import beats_for_seeds
from deltasort_jax.studies import context, runs
from deltasort_jax.studies import stats as study_stats
from deltasort_jax.studies.matching_speed import run_matching_speed
from deltasort_jax.studies.table2 import run_table2
from deltasort_jax.studies.table3 import run_table3
from deltasort_jax.studies.table4 import run_table4

# the chunk sizes of the hidden --tiny / --quick pipelines: compiled programs are shared
CTX = dict(chunk_single=256, chunk_continuous=32, chunk_ga=2, progress=False)


# ---------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------
def test_mean_ci__is_the_student_t_interval():
    x = np.random.default_rng(0).normal(28.0, 0.7, 37)
    m = study_stats.mean_ci(x)
    lo, hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert (m["n"], m["mean"], m["sd"]) == (37, pytest.approx(x.mean()), pytest.approx(x.std(ddof=1)))
    assert (m["lo"], m["hi"]) == (pytest.approx(lo), pytest.approx(hi))
    one = study_stats.mean_ci([3.0])
    assert one["mean"] == 3.0 and math.isnan(one["sd"]) and math.isnan(one["lo"])


def test_ratio_gain__equals_the_delta_method_by_hand_and_covers_95_percent():
    fs = np.array([28.0, 27.5, 29.0, 28.2, 27.9])
    x = np.array([26.0, 26.1, 27.0, 26.4, 26.2])
    g = study_stats.ratio_gain(fs, x)
    r = x.mean() / fs.mean()
    z = (x - r * fs) / fs.mean()
    half = stats.t.ppf(0.975, 4) * z.std(ddof=1) / math.sqrt(5)
    assert g["gain"] == pytest.approx(100 * (fs.mean() - x.mean()) / fs.mean())
    assert (g["lo"], g["hi"]) == (pytest.approx(100 * (1 - r - half)), pytest.approx(100 * (1 - r + half)))
    # an exact scaling has no uncertainty
    e = study_stats.ratio_gain(fs, 0.9 * fs)
    assert e["gain"] == pytest.approx(10.0) and e["lo"] == pytest.approx(10.0) and e["hi"] == pytest.approx(10.0)
    # coverage of the paired interval for a known true gain of 5 %
    rng = np.random.default_rng(1)
    hits = 0
    reps = 2000
    for _ in range(reps):
        f = rng.normal(28.0, 0.75, 30)
        xx = 0.95 * f + rng.normal(0.0, 0.3, 30)
        gi = study_stats.ratio_gain(f, xx)
        hits += gi["lo"] <= 5.0 <= gi["hi"]
    assert 0.93 <= hits / reps <= 0.97
    with pytest.raises(ValueError, match="same length"):
        study_stats.ratio_gain(fs, x[:3])


def test_wilson_and_pitman_morgan__known_values():
    lo, hi = study_stats.wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(1.959964**2 / (10 + 1.959964**2), rel=1e-5)
    lo, hi = study_stats.wilson(10, 10)
    assert hi == pytest.approx(1.0) and lo == pytest.approx(1 - 1.959964**2 / (10 + 1.959964**2), rel=1e-5)
    rng = np.random.default_rng(2)
    a = rng.normal(0, 1.0, 400)
    same = study_stats.paired_sd_ratio(a, a * 0.0 + rng.normal(0, 1.0, 400))
    half = study_stats.paired_sd_ratio(a, 0.5 * a + rng.normal(0, 0.05, 400))
    assert same["p"] > 0.01 and half["p"] < 1e-6 and half["ratio"] == pytest.approx(0.5, abs=0.05)


def test_consistent_with_mean_of__uses_the_10_beat_standard_error():
    ours = np.random.default_rng(3).normal(28.0, 0.7, 1000)
    ok, z = study_stats.consistent_with_mean_of(28.3, ours)
    assert ok and z == pytest.approx((28.3 - ours.mean()) / (ours.std(ddof=1) * math.sqrt(0.1 + 0.001)))
    assert study_stats.consistent_with_mean_of(29.0, ours)[0] is False


# ---------------------------------------------------------------------------------
# the tables on tiny samples
# ---------------------------------------------------------------------------------
TABLE2_STATS_COLUMNS = [
    "strategy", "n_beats", "mean_beat_time_s", "sd_beat_time_s", "ci95_low_s", "ci95_high_s", "gain_pct",
    "gain_ci95_low_pct", "gain_ci95_high_pct", "planning_s_per_beat", "paper_mean_beat_time_s", "paper_sd_s",
    "paper_gain_pct"]


def test_table2__csvs_have_the_paper_layout_and_match_a_direct_simulation(tmp_path):
    ctx = context.Context(out_dir=tmp_path, cache_dir=tmp_path / ".cache", **CTX)
    run_table2(ctx, seed=3, beats=6, protocol_beats=4, ges_beats=0, strategies=["GRS1", "GRS2NC"])
    beats = pd.read_csv(tmp_path / "table2_beats.csv")
    assert list(beats.columns) == ["beat", "BT_FS1_s", "BT_GRS1_s", "P_GRS1_pct", "ST_GRS1_s", "BT_FS2_s",
                                   "seed"]
    assert list(beats.beat) == ["1", "2", "3", "4", "mean", "sd"]
    stats_df = pd.read_csv(tmp_path / "table2_stats.csv")
    assert list(stats_df.columns[: len(TABLE2_STATS_COLUMNS)]) == TABLE2_STATS_COLUMNS
    assert list(stats_df.strategy) == ["FS1", "FS2", "GRS1", "GRS2NC"]  # baselines added
    samples = pd.read_csv(tmp_path / "table2_samples.csv")

    # direct: beat i is random_beats(PRNGKey(seed + i), scene, 1) simulated alone
    scene = Scene()
    for s, policy, order in (("FS1", "fs", "bottom_to_top"), ("GRS1", "greedy", "bottom_to_top"),
                             ("GRS2NC", "greedy_nc", "top_to_bottom")):
        p = make_params(scene, order, 7.0, dtype=np.float32)
        direct = [float(simulate_run_jit(beats_for_seeds([3 + i], scene, 1, False)[0], p, policy=policy,
                                         mode="single").beat_time_s[0]) for i in range(6)]
        got = samples[samples.strategy == s].sort_values("seed")
        assert list(got.seed) == list(range(3, 9))
        np.testing.assert_allclose(got.beat_time_s, direct, rtol=1e-6)
    fs = samples[samples.strategy == "FS1"].beat_time_s.to_numpy()
    grs = samples[samples.strategy == "GRS1"].beat_time_s.to_numpy()
    row = stats_df.set_index("strategy").loc["GRS1"]
    m = study_stats.mean_ci(grs)
    g = study_stats.ratio_gain(fs, grs)
    assert row.n_beats == 6
    assert (row.mean_beat_time_s, row.sd_beat_time_s, row.ci95_low_s) == (
        pytest.approx(m["mean"], rel=1e-5), pytest.approx(m["sd"], rel=1e-4), pytest.approx(m["lo"], rel=1e-5))
    assert (row.gain_pct, row.gain_ci95_low_pct, row.gain_ci95_high_pct) == (
        pytest.approx(g["gain"], abs=1e-4), pytest.approx(g["lo"], abs=1e-4), pytest.approx(g["hi"], abs=1e-4))
    assert row.paper_mean_beat_time_s == 26.57 and row.paper_gain_pct == 5.18 and row.paper_sd_s == 0.20
    assert row.planning_s_per_beat > 0 and row.planning_s_per_step == pytest.approx(row.planning_s_per_beat / 60)
    # protocol rows: the first 4 beats of the sample; P per beat; mean row
    np.testing.assert_allclose(beats.BT_GRS1_s[:4], grs[:4], rtol=1e-6)
    np.testing.assert_allclose(beats.P_GRS1_pct[:4], 100 * (fs[:4] - grs[:4]) / fs[:4], rtol=1e-4)
    assert beats.BT_FS1_s[4] == pytest.approx(fs[:4].mean(), rel=1e-6)
    assert beats.BT_FS1_s[5] == pytest.approx(fs[:4].std(ddof=1), rel=1e-4)


def test_table3__belt_travel_is_speed_times_mean_beat_time(tmp_path):
    ctx = context.Context(out_dir=tmp_path, cache_dir=None, **CTX)
    run_table3(ctx, seed=0, beats=5, speeds=[6.0, 8.0], strategies=["FS2"])
    t3 = pd.read_csv(tmp_path / "table3.csv")
    assert list(t3.columns[:7]) == ["strategy", "v_conveyor_mm_s", "n_beats", "mean_beat_time_s", "sd_beat_time_s",
                                    "ci95_low_s", "ci95_high_s"]
    assert {"conveyor_distance_mm", "paper_mean_beat_time_s", "paper_sd_s", "paper_conveyor_distance_mm"} <= set(t3)
    np.testing.assert_allclose(t3.conveyor_distance_mm, t3.v_conveyor_mm_s * t3.mean_beat_time_s, rtol=1e-9)
    np.testing.assert_allclose(t3.conveyor_distance_ci95_low_mm, t3.v_conveyor_mm_s * t3.ci95_low_s, rtol=1e-9)
    assert list(t3.paper_conveyor_distance_mm) == [169.14, 224.25]
    trend = pd.read_csv(tmp_path / "table3_trend.csv")
    means = t3.mean_beat_time_s.to_numpy()
    # with two speeds the mean per-layout slope is the slope of the means
    assert trend.slope_s_per_mm_s[0] == pytest.approx((means[1] - means[0]) / 2.0, rel=1e-5)


def test_table4__success_rate_and_totals_follow_the_runs(tmp_path):
    ctx = context.Context(out_dir=tmp_path, cache_dir=None, **CTX)
    run_table4(ctx, seed=0, seeds=4, beats=6, speeds=[7.0, 30.0], strategies=["FS1", "GRS2NC"])
    t4 = pd.read_csv(tmp_path / "table4.csv")
    runs = pd.read_csv(tmp_path / "table4_runs.csv")
    assert list(t4.columns[:7]) == ["strategy", "v_conveyor_mm_s", "n_beats", "n_seeds", "n_success",
                                    "success_rate", "success_ci95_low"]
    assert {"mean_total_time_s", "sd_total_time_s", "paper_total_time_s", "paper_success"} <= set(t4)
    assert len(runs) == 2 * 2 * 4
    for _, r in t4.iterrows():
        sub = runs[(runs.strategy == r.strategy) & (runs.v_conveyor_mm_s == r.v_conveyor_mm_s)]
        ok = sub.missed_items == 0
        assert r.success_rate == ok.mean()
        if ok.any():
            assert r.mean_total_time_s == pytest.approx(sub.total_time_s[ok].mean())
    fs = t4.set_index(["strategy", "v_conveyor_mm_s"])
    assert fs.loc[("FS1", 7.0)].success_rate == 1.0 and fs.loc[("FS1", 30.0)].success_rate == 0.0
    assert fs.loc[("FS1", 7.0)].paper_total_time_s == 1401.7 and fs.loc[("FS1", 7.0)].paper_success
    assert math.isnan(fs.loc[("FS1", 30.0)].paper_total_time_s)
    # a stream's total time is the end of its last beat: replay one with the simulator
    scene = Scene()
    lay = beats_for_seeds([2], scene, 6, True)[0]
    res = simulate_run_jit(lay, make_params(scene, "bottom_to_top", 7.0, dtype=np.float32), policy="fs",
                           mode="continuous")
    row = runs[(runs.strategy == "FS1") & (runs.v_conveyor_mm_s == 7.0) & (runs.seed == 2)].iloc[0]
    assert row.total_time_s == pytest.approx(float(res.t_end_s[-1]), rel=1e-6)


def test_matching_speed__bisection_ends_with_no_miss_below_and_a_miss_one_tolerance_above(tmp_path):
    ctx = context.Context(out_dir=tmp_path, cache_dir=None, **CTX)
    run_matching_speed(ctx, seed=0, seeds=3, beats=6, bracket=(4.0, 20.0), iters=7, grid_seeds=1,
                              grid_step=4.0, bt_beats=4, strategies=["FS1", "GRS1NC"])
    per = pd.read_csv(tmp_path / "matching_speed.csv")
    summary = pd.read_csv(tmp_path / "matching_speed_summary.csv")
    assert {"strategy", "seed", "matching_speed_mm_s", "status", "tolerance_mm_s"} <= set(per)
    assert {"mean_matching_speed_mm_s", "sd_matching_speed_mm_s", "median_mm_s", "q05_mm_s", "q95_mm_s",
            "estimate_l_over_bt_mm_s", "paper_matching_speed_mm_s", "paper_l_over_bt_mm_s"} <= set(summary)
    tol = 16.0 / 2**7
    assert (per.status == "ok").all()
    np.testing.assert_allclose(per.miss_at_mm_s - per.no_miss_at_mm_s, tol)
    scene = Scene()
    for _, r in per.iterrows():
        policy = "fs" if r.strategy == "FS1" else "greedy_nc"
        lay = beats_for_seeds([r.seed], scene, 6, True)[0]
        def miss(v, lay=lay, policy=policy):
            p = make_params(scene, "bottom_to_top", v, lam=0.0, dtype=np.float32)
            return int(simulate_run_jit(lay, p, policy=policy, mode="continuous").misses.sum())

        assert miss(r.matching_speed_mm_s) == 0
        assert miss(r.matching_speed_mm_s + tol) > 0
    s = summary.set_index("strategy")
    assert s.loc["FS1", "paper_matching_speed_mm_s"] == 7.14 and s.loc["GRS1NC", "paper_matching_speed_mm_s"] == 7.41
    assert s.loc["FS1", "estimate_l_over_bt_mm_s"] == pytest.approx(200.0 / s.loc["FS1", "bt_7mm_s_s"])
    assert s.loc["FS1", "paper_l_over_bt_mm_s"] == pytest.approx(200.0 / 28.03)
    grid = pd.read_csv(tmp_path / "matching_speed_grid.csv")
    assert sorted(grid.v_conveyor_mm_s.unique()) == [4.0, 8.0, 12.0, 16.0, 20.0]


# ---------------------------------------------------------------------------------
# bad input
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["table2", "--beats", "-5"], "beats must be an integer in"),
    (["table2", "--strategies", "FS3"], "strategy must be one of"),
    (["table2", "--speed", "0"], "speed: a belt speed must be in"),
    (["table2", "--ges-beats", "2000"], "ges-beats must be an integer in"),
    (["table3", "--speeds", "6", "1e6"], "a belt speed must be in"),
    (["table3", "--strategies", "GES1"], "strategy must be one of"),
    (["table4", "--seeds", "0"], "seeds must be an integer in"),
    (["table4", "--speeds", "-1"], "a belt speed must be in"),
    (["matching-speed", "--bracket", "9", "5"], "bracket must satisfy LO < HI"),
    (["matching-speed", "--grid-step", "0"], "grid-step must be in"),
    (["matching-speed", "--iters", "0"], "iters must be an integer in"),
    (["reproduce", "--steps", "table9"], "steps must be among"),
    (["table2", "--seed", "-1"], "seed must be an integer in"),
])
def test_bad_input__is_a_clear_error_before_anything_compiles(argv, message, tmp_path, capsys, monkeypatch):
    def no_compile(*a, **k):
        raise AssertionError("batch_apply reached: validation came too late")

    for mod in (parallel, sweeps, runs):  # every module that calls it, by the name it imported
        monkeypatch.setattr(mod, "batch_apply", no_compile)
    rc = main(argv + ["--out", str(tmp_path / "o"), "--no-progress", "--no-jax-cache"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "deltasort: error:" in err and message in err
