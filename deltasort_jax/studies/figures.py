"""The numbers behind the figures (Figs. 4, 6-9 analogues, lambda, matching speed, GA).

:func:`run` computes everything the figures show that no other study has written
and stores it as data files in ``out_dir``; :mod:`deltasort_jax.report.figures` only
draws them (``plot_all``) and renders the report section (``report_md``):

* ``figures_table3_data.csv`` -- Table 3's columns simulated on single beats (only
  when ``table3.csv`` is absent), for Fig. 9;
* ``figures_bow.csv`` -- one bow move's s, v, a, jerk profiles (Fig. 8), and
  ``figures_bow_path.csv`` its path;
* ``figures_layout.csv`` -- one beat's pick sequence per strategy (slots, items,
  pick points, step starts, beat time), and ``figures_layout_items.csv`` its items
  at t = 0 (Figs. 4, 6, 7);
* ``figures_ga_history.csv`` and ``figures_ga_bounds.csv`` -- the GA's convergence
  on static beats and their FS / exact-optimum beat times (only when
  ``bounds_ga_history.csv`` is absent and not ``quick``);
* ``figures_summary.json`` -- the figures the data allow, the data file(s) of each,
  the slopes of Fig. 9 (ours and the paper's), the bow numbers, the layout beat
  times, the GA's final fitness and notes.

The formats are described in ``docs/formats.md#experiment-outputs``.
"""

from __future__ import annotations

import functools
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text, read_csv_columns
from ..model.layouts import random_beats
from ..model.motion import bow_path_length, bow_point, modified_trapezoid_duration, modified_trapezoid_profile
from ..model.scene import Params, Scene, load_scene, make_params
from ..runtime.evaluate import BeatSummary, fs_beats, single_beats, stack_params
from ..runtime.progress import progress_bar
from .bounds import evaluate_bounds
from .calibration import G_MM_S2
from .paper import TABLE3_SPEEDS, TABLE3_STRATEGIES, paper_table
from .sizes import SIZES, profile_for
from .strategies import get_strategy

SUMMARY = "figures_summary.json"
TABLE3_DATA = "figures_table3_data.csv"
# the columns of table3.csv (or TABLE3_DATA) that Fig. 9 draws
FIG9_COLUMNS = ("strategy", "v_conveyor_mm_s", "mean_beat_time_s", "sd_beat_time_s", "conveyor_distance_mm")
BOW_PROFILE = "figures_bow.csv"
BOW_PATH = "figures_bow_path.csv"
LAYOUT = "figures_layout.csv"
LAYOUT_ITEMS = "figures_layout_items.csv"
GA_HISTORY = "figures_ga_history.csv"
GA_BOUNDS = "figures_ga_bounds.csv"

BOW_D_MM = 400.0  # horizontal distance of the Fig. 8 move, mm
BOW_PROFILE_SAMPLES = 600  # time samples of the motion-law profiles
BOW_PATH_SAMPLES = 300  # arc-length samples of the bow path
LAYOUT_SPEED_MM_S = 7.0  # belt speed of the layout-sequence beat


def _dtype():
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def strategy_beats(name: str, layout_xy, params: Params) -> BeatSummary:
    """Single beats of the strategy ``name`` (a policy strategy of the strategy table).

    Args:
        name: a strategy name (``FS1``, ``GRS2``, ``POLICY:ORDER``).
        layout_xy: (B, N, 2) beats at t = 0, mm.
        params: :class:`Params` with a leading axis B, built for the strategy's order.
    Returns:
        :class:`BeatSummary` of numpy arrays.
    """
    s = get_strategy(name)
    if s.runner == "fs":
        return fs_beats(layout_xy, params)
    return single_beats(layout_xy, params, s.engine_policy)


def _strategy_params(scene: Scene, name: str, speed: float, dtype) -> Params:
    s = get_strategy(name)
    return make_params(scene, s.order, speed, lam=s.lam(scene.lambda_), dtype=dtype)


def table3_data(scene: Scene, beats: int, seed: int, speeds=TABLE3_SPEEDS,
                strategies=TABLE3_STRATEGIES) -> pd.DataFrame:
    """Table 3's columns simulated on single beats (the same layouts for every cell).

    Args:
        scene: the scene.
        beats: single beats per speed, ``random_beats(PRNGKey(seed), scene, beats)``.
        seed: the layouts' seed.
        speeds: belt speeds, mm/s.
        strategies: policy strategies (default: the paper's Table 3 ones).
    Returns:
        DataFrame, one row per (strategy, speed): strategy, v_conveyor_mm_s,
        mean_beat_time_s, sd_beat_time_s (s), conveyor_distance_mm (= speed x mean
        beat time, mm).
    """
    dtype = _dtype()
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, beats, dtype=dtype))
    flat = np.concatenate([lay] * len(speeds))
    rows = []
    for name in strategies:
        params = stack_params([_strategy_params(scene, name, v, dtype) for v in speeds for _ in range(beats)])
        bt = strategy_beats(name, flat, params).beat_time_s.reshape(len(speeds), beats).astype(np.float64)
        for i, v in enumerate(speeds):
            rows.append({"strategy": name, "v_conveyor_mm_s": v, "mean_beat_time_s": bt[i].mean(),
                         "sd_beat_time_s": bt[i].std(ddof=1), "conveyor_distance_mm": v * bt[i].mean()})
    return pd.DataFrame(rows)


def speed_slopes(t3: pd.DataFrame, strategies=TABLE3_STRATEGIES) -> dict[str, float]:
    """Least-squares slope of the mean beat time over the belt speed per strategy.

    Args:
        t3: Table 3's columns (``strategy``, ``v_conveyor_mm_s``, ``mean_beat_time_s``).
        strategies: the strategies to fit (those with fewer than two speeds are left out).
    Returns:
        ``{strategy: slope}``, s per mm/s.
    """
    slopes = {}
    for name in strategies:
        g = t3[t3["strategy"] == name].sort_values("v_conveyor_mm_s")
        if len(g) >= 2:
            slopes[name] = float(np.polyfit(g["v_conveyor_mm_s"], g["mean_beat_time_s"], 1)[0])
    return slopes


@functools.partial(jax.jit, static_argnames="d_mm")
def _bow_profiles(p: Params, d_mm: float):
    """One compiled call (instead of ~100 eager ops) for :func:`bow_move`."""
    dt = p.h_mm.dtype
    s_tot = bow_path_length(jnp.asarray(d_mm, dt), p.h_mm, p.corner_radius_mm)
    dur = modified_trapezoid_duration(s_tot, p.v_max_mm_s, p.a_max_mm_s2)
    t = jnp.linspace(0.0, 1.0, BOW_PROFILE_SAMPLES, dtype=dt) * dur
    prof = modified_trapezoid_profile(t, s_tot, p.v_max_mm_s, p.a_max_mm_s2)
    pts = bow_point(jnp.linspace(0.0, 1.0, BOW_PATH_SAMPLES, dtype=dt) * s_tot, jnp.zeros(2, dt),
                    jnp.asarray([d_mm, 0.0], dt), 0.0, p.h_mm, p.corner_radius_mm)
    return s_tot, dur, t, prof, pts


def bow_move(scene: Scene, d_mm: float = BOW_D_MM) -> tuple[pd.DataFrame, pd.DataFrame, dict]:
    """One bow move across ``d_mm`` (Fig. 8) and its motion-law profiles (eqs. 17-20).

    Returns:
        ``(profile, path, numbers)``: profile -- DataFrame of
        :data:`BOW_PROFILE_SAMPLES` rows: t_s, s_mm, v_mm_s, a_mm_s2, a_g, j_mm_s3;
        path -- DataFrame of :data:`BOW_PATH_SAMPLES` rows: x_mm, y_mm, z_mm (in the
        vertical plane y = 0, from (0, 0) to (d_mm, 0)); numbers -- path_mm (S),
        duration_s (T), peak_v_mm_s, peak_a_g.
    """
    p = make_params(scene, dtype=_dtype())
    s_tot, dur, t, (s, v, a, j), pts = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float64),
                                                               _bow_profiles(p, d_mm))
    profile = pd.DataFrame({"t_s": t, "s_mm": s, "v_mm_s": v, "a_mm_s2": a, "a_g": a / G_MM_S2, "j_mm_s3": j})
    path = pd.DataFrame({"x_mm": pts[:, 0], "y_mm": pts[:, 1], "z_mm": pts[:, 2]})
    numbers = {"path_mm": float(s_tot), "duration_s": float(dur), "peak_v_mm_s": float(v.max()),
               "peak_a_g": float(a.max() / G_MM_S2)}
    return profile, path, numbers


def layout_sequences(scene: Scene, seed: int, speed: float = LAYOUT_SPEED_MM_S,
                     strategies=TABLE3_STRATEGIES) -> tuple[pd.DataFrame, pd.DataFrame]:
    """One beat, ``random_beats(PRNGKey(seed), scene, 1)``, and each strategy's picks.

    Returns:
        ``(steps, items)``: steps -- one row per (strategy, slot): strategy, order,
        slot (0-based fill index), slot_x_mm, slot_y_mm, item (-1: empty), pick_x_mm,
        pick_y_mm (NaN: empty), t_start_s (the step's start, s), beat_time_s; items --
        item, x_mm, y_mm at t = 0.
    """
    dtype = _dtype()
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, 1, dtype=dtype))
    steps = []
    for name in strategies:
        order = get_strategy(name).order
        res = strategy_beats(name, lay, stack_params([_strategy_params(scene, name, speed, dtype)]))
        slots = scene.slots(order)
        pick = np.asarray(res.pick_xy[0], np.float64)
        steps.append(pd.DataFrame({
            "strategy": name, "order": order, "slot": np.arange(len(slots)),
            "slot_x_mm": slots[:, 0], "slot_y_mm": slots[:, 1], "item": np.asarray(res.item[0]),
            "pick_x_mm": pick[:, 0], "pick_y_mm": pick[:, 1],
            "t_start_s": np.asarray(res.t_start_s[0], np.float64),
            "beat_time_s": float(res.beat_time_s[0])}))
    items = np.asarray(lay[0], np.float64)
    return (pd.concat(steps, ignore_index=True),
            pd.DataFrame({"item": np.arange(len(items)), "x_mm": items[:, 0], "y_mm": items[:, 1]}))


def ga_refs(bounds_df: pd.DataFrame) -> dict[tuple[str, int], tuple[float, float]]:
    """``(order, beat) -> (FS, exact optimum)`` beat times of the static beats of a
    ``bounds.csv``-format frame, s."""
    st = bounds_df[bounds_df["belt_speed_mm_s"] == 0.0]
    return {(r.order, int(r.beat)): (float(r.bt_fs_s), float(r.bt_opt_exact_s)) for r in st.itertuples()}


def ga_notes(hist: pd.DataFrame, refs) -> dict:
    """The GA's final best fitness, mean per order, and the FS / optimum means of the
    same beats (``refs`` of :func:`ga_refs`, or ``None``)."""
    last = hist.sort_values("generation").groupby(["order", "beat"]).last()["best_fitness_s"]
    notes = {"ga_final_mean_s": {o: float(v) for o, v in last.groupby(level=0).mean().items()}}
    if refs:
        keys = list(last.index)
        notes["ga_refs_fs_opt_s"] = {
            o: [float(np.mean([refs[k][0] for k in keys if k[0] == o and k in refs])),
                float(np.mean([refs[k][1] for k in keys if k[0] == o and k in refs]))]
            for o in last.index.get_level_values(0).unique()}
    return notes


def _write_csv(path: Path, df: pd.DataFrame) -> None:
    """Write ``df`` with every float as its shortest exact float64 repr (float32 columns
    widened first), so that the plots read back exactly the numbers computed."""
    wide = df.astype({c: np.float64 for c in df.columns if df[c].dtype == np.float32})
    atomic_write_csv(path, wide, float_format=None)


# ---------------------------------------------------------------------------------
# the experiment
# ---------------------------------------------------------------------------------
def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, beats: int | None = None,
        ga_beats: int | None = None) -> dict:
    """Compute the figures' data into ``out_dir`` (files in the module docstring).

    Args:
        out_dir: the results folder; the CSVs of the other studies found there
            (``table3.csv``, ``lambda_grid.csv``, ``matching_speed.csv``,
            ``bounds_ga_history.csv``, ``bounds.csv``) are used as they are.
        quick: :data:`deltasort_jax.studies.sizes.SIZES` ``[profile]["figures"]["beats"]`` beats per speed for Fig. 9 when
            ``table3.csv`` is absent (else ``["full"]``), and no GA run unless
            ``bounds_ga_history.csv`` is there (else ``["ga_beats"]`` beats with the
            paper's 100 x 300 GA).
        seed: seed of every layout (``random_beats(PRNGKey(seed))``) and of the GA.
        progress: a tqdm bar on stderr.
        scene: a :class:`Scene`, scene file or preset name (default ``paper``).
        beats, ga_beats: override the sample sizes.
    Returns:
        The summary also written to ``figures_summary.json``: scene, seed, quick,
        files (the figures the data allow), notes, fig9_slope_s_per_mm_s,
        paper_fig9_slope_s_per_mm_s (s per mm/s), bow, layout_beat_time_s (s), data
        (figure -> its data files), geometry (the scene values the plots draw),
        wall_s.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    size = SIZES[profile_for(quick)]["figures"]
    n_beats = beats if beats is not None else size["beats"]
    notes, files, data = {}, [], {}
    bar = progress_bar(4, "figures", progress)

    if (out / "table3.csv").exists():
        t3 = read_csv_columns(out / "table3.csv", FIG9_COLUMNS)
        data["fig9_speed.png"] = ["table3.csv"]
        notes["fig9"] = "data from table3.csv"
    else:
        t3 = table3_data(sc, n_beats, seed)
        atomic_write_csv(out / TABLE3_DATA, t3, float_format="%.6f")
        data["fig9_speed.png"] = [TABLE3_DATA]
        notes["fig9"] = f"computed: {n_beats} single beats per speed (seed {seed})"
    files.append("fig9_speed.png")
    slopes = speed_slopes(t3)
    bar.update(1)

    profile, path, bow = bow_move(sc)
    _write_csv(out / BOW_PROFILE, profile)
    _write_csv(out / BOW_PATH, path)
    data["fig8_bow.png"] = [BOW_PROFILE, BOW_PATH]
    files.append("fig8_bow.png")
    bar.update(1)

    steps, items = layout_sequences(sc, seed)
    _write_csv(out / LAYOUT, steps)
    _write_csv(out / LAYOUT_ITEMS, items)
    data["layout_sequences.png"] = [LAYOUT, LAYOUT_ITEMS]
    files.append("layout_sequences.png")
    seq = {name: float(g["beat_time_s"].iloc[0]) for name, g in steps.groupby("strategy", sort=False)}
    bar.update(1)

    if (out / "lambda_grid.csv").exists():
        data["lambda_sensitivity.png"] = ["lambda_grid.csv"]
        files.append("lambda_sensitivity.png")
    else:
        notes["lambda_sensitivity"] = "skipped: lambda_grid.csv not found (run `deltasort tune-lambda`)"
    if (out / "matching_speed.csv").exists():
        data["matching_speed.png"] = ["matching_speed.csv"]
        files.append("matching_speed.png")
    else:
        notes["matching_speed"] = "skipped: matching_speed.csv not found (run `deltasort matching-speed`)"

    hist = None
    if (out / "bounds_ga_history.csv").exists():
        hist = pd.read_csv(out / "bounds_ga_history.csv")
        refs = ga_refs(pd.read_csv(out / "bounds.csv")) if (out / "bounds.csv").exists() else None
        data["ga_convergence.png"] = ["bounds_ga_history.csv"] + (["bounds.csv"] if refs is not None else [])
        notes["ga_convergence"] = "data from bounds_ga_history.csv"
    elif not quick:
        n_ga = ga_beats or size["ga_beats"]
        lay = random_beats(jax.random.PRNGKey(seed), sc, n_ga, dtype=_dtype())
        b, hist = evaluate_bounds(sc, lay, speeds=(0.0,), ga_beats=n_ga, seed=seed, return_ga_history=True)
        refs = ga_refs(b)
        _write_csv(out / GA_HISTORY, hist)
        _write_csv(out / GA_BOUNDS, b)
        data["ga_convergence.png"] = [GA_HISTORY, GA_BOUNDS]
        notes["ga_convergence"] = f"computed: GA (100 x 300) on {n_ga} static beats"
    else:
        notes["ga_convergence"] = "skipped: quick mode and no bounds_ga_history.csv"
    if hist is not None:
        files.append("ga_convergence.png")
        notes.update(ga_notes(hist, refs))
    bar.update(1)
    bar.close()

    geometry = {k: getattr(sc, k) for k in ("x_min_mm", "x_max_mm", "y_min_mm", "y_max_mm", "belt_y_min_mm",
                                            "belt_y_max_mm", "h_mm", "corner_radius_mm", "v_max_mm_s")}
    geometry.update(start_xy_mm=list(sc.start_xy_mm), a_max_g=sc.a_max_mm_s2 / G_MM_S2, bow_d_mm=BOW_D_MM,
                    layout_speed_mm_s=LAYOUT_SPEED_MM_S)
    summary = {"scene": sc.name, "seed": seed, "quick": quick, "files": files, "notes": notes,
               "fig9_slope_s_per_mm_s": slopes, "paper_fig9_slope_s_per_mm_s": speed_slopes(paper_table(3)),
               "bow": bow, "layout_beat_time_s": seq, "data": data, "geometry": geometry,
               "wall_s": round(time.perf_counter() - t0, 2)}
    atomic_write_text(out / SUMMARY, json_text(summary))
    return summary
