"""The front end study: what camera and filter a line needs (issue 11).

Three parts, every random thing from ``seed`` (streams ``PRNGKey(seed + i)``, the
camera ``fold_in(PRNGKey(seed + i), CAMERA_STREAM)``):

1. **Filter quality** against the trigger spacing and the position noise: recall
   (items detected at least once), duplicate tracks, merged items and the track
   position error, on non-overlapping uniform streams at the scene's density
   (``vision_filter.csv``).
2. **Filter tolerance**: merged items and duplicate tracks against
   ``filter_tol_mm`` for a few noise levels, on non-overlapping streams and on the
   paper's own (overlapping) layouts; the tolerance band that keeps both under
   :data:`TARGET_RATE` (``vision_tolerance.csv``).
3. **Matching speed** with the camera against perfect sensing, for FS and GRS
   (continuous runs; a bisection per stream), with the scene's camera and with a
   noisy one (``vision_matching_speed.csv``).

``vision_summary.json`` holds the headline numbers; the report section and the
figure are drawn by :mod:`deltasort_jax.report.vision`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from ..engine.streams import StreamSpec, check_stream
from ..engine.vision import effective_trigger_mm, view_length_mm, vision_sizes
from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.scene import ORDERS, Scene, load_scene
from ..runtime.frontend import filter_design, simulate_design_streams, vision_rows
from ..runtime.parallel import concurrent_map
from ..runtime.progress import progress_bar
from ..runtime.sweeps import Design, check_seed
from . import stats
from .sizes import CHUNKS, SIZES, profile_for

SUMMARY = "vision_summary.json"
TARGET_RATE = 1e-3  # merged and duplicate tracks per item a line can live with (0.1 %)
NON_OVERLAPPING = StreamSpec("uniform", non_overlapping=True)
POLICIES = {"FS": "fs", "GRS": "greedy"}
# the cameras of the matching-speed part: the scene's, and a noisy one
NOISY = {"detect_sigma_mm": 2.0, "detect_prob": 0.9}


def _rates(res: dict) -> dict[str, np.ndarray]:
    items = res["items"].astype(np.float64)
    return {
        "recall": 1.0 - res["undetected_items"] / items,
        "duplicate_rate": res["duplicate_tracks"] / items,
        "merged_rate": res["merged_items"] / items,
    }


def _pooled(errors) -> tuple[float, float]:
    e = np.asarray(errors, np.float64).ravel()
    e = e[np.isfinite(e)]
    return (float(e.mean()), float(np.percentile(e, 99.0))) if e.size else (float("nan"), float("nan"))


def _roomy_sizes(scene: Scene, n: int):
    """Filter sizes with room for every detection to be its own track (no capacity
    overflow, however small the tolerance): the filter-only parts measure the filter."""
    q = vision_sizes(scene, n).frames_per_item
    return vision_sizes(scene, n, track_capacity=n * q)


def filter_quality(scene: Scene, *, seed: int, seeds: int, beats: int, triggers, sigmas, speed: float,
                   chunk: int, cache_dir=None, progress: bool = False) -> pd.DataFrame:
    """Part 1: one row per (trigger spacing, noise), pooled over ``seeds`` streams."""
    s_idx, v_idx = np.meshgrid(np.arange(seeds), np.arange(len(sigmas)), indexing="ij")
    design = Design(seed + s_idx.ravel(), speed, 0, scene.lambda_)

    def one(trig):  # one program per spacing; two spacings at a time (one compiles while one runs)
        sc = scene.replace(camera_trigger_mm=float(trig))
        sizes = _roomy_sizes(sc, scene.items_per_beat * beats)
        vp = vision_rows(sc, len(design), detect_sigma_mm=np.asarray(sigmas, np.float64)[v_idx.ravel()])
        return sc, sizes, filter_design(f"vision-filter-{trig:g}", sc, beats, design, spec=NON_OVERLAPPING,
                                        vp_rows=vp, sizes=sizes, chunk_size=chunk, cache_dir=cache_dir,
                                        progress=progress)

    rows = []
    for trig, (sc, sizes, res) in zip(triggers, concurrent_map(one, triggers), strict=True):
        for j, sigma in enumerate(sigmas):
            sel = v_idx.ravel() == j
            part = {k: v[sel] for k, v in res.items()}
            r = _rates(part)
            mean_err, p99 = _pooled(part["track_errors_mm"])
            rows.append({
                "trigger_mm": float(trig), "effective_trigger_mm": effective_trigger_mm(trig, sc.encoder_resolution_mm),
                "view_mm": view_length_mm(sc), "detect_sigma_mm": float(sigma), "detect_prob": sc.detect_prob,
                "filter_tol_mm": sc.filter_tol_mm, "streams": int(sel.sum()), "items": int(part["items"].sum()),
                "frames_per_item": sizes.frames_per_item,
                "detections_per_item": float(part["detections"].sum() / part["items"].sum()),
                "recall": float(1.0 - part["undetected_items"].sum() / part["items"].sum()),
                "recall_min_stream": float(r["recall"].min()),
                "duplicate_tracks": int(part["duplicate_tracks"].sum()),
                "merged_items": int(part["merged_items"].sum()),
                "duplicate_rate": float(part["duplicate_tracks"].sum() / part["items"].sum()),
                "merged_rate": float(part["merged_items"].sum() / part["items"].sum()),
                "position_error_mm_mean": mean_err, "position_error_mm_p99": p99,
            })
    return pd.DataFrame(rows)


def tolerance_scan(scene: Scene, *, seed: int, seeds: int, beats: int, tols, sigmas, speed: float, chunk: int,
                   cache_dir=None, progress: bool = False) -> pd.DataFrame:
    """Part 2: one row per (stream kind, noise, filter tolerance)."""
    rows = []
    # one window for the whole scan (it depends on the largest tolerance): one program
    sizes = _roomy_sizes(scene.replace(filter_tol_mm=float(max(tols))), scene.items_per_beat * beats)
    s_idx, g_idx, t_idx = np.meshgrid(np.arange(seeds), np.arange(len(sigmas)), np.arange(len(tols)),
                                      indexing="ij")
    design = Design(seed + s_idx.ravel(), speed, 0, scene.lambda_)
    vp = vision_rows(scene, len(design), detect_sigma_mm=np.asarray(sigmas, np.float64)[g_idx.ravel()],
                     filter_tol_mm=np.asarray(tols, np.float64)[t_idx.ravel()])
    kinds = (("non_overlapping", NON_OVERLAPPING), ("paper", StreamSpec()))

    def one(kind):
        label, spec = kind
        return filter_design(f"vision-tol-{label}", scene, beats, design, spec=spec, vp_rows=vp, sizes=sizes,
                             chunk_size=chunk, cache_dir=cache_dir, progress=progress)

    for (label, _spec), res in zip(kinds, concurrent_map(one, kinds), strict=True):
        for g, sigma in enumerate(sigmas):
            for t, tol in enumerate(tols):
                sel = (g_idx.ravel() == g) & (t_idx.ravel() == t)
                items = res["items"][sel].sum()
                rows.append({
                    "stream": label, "detect_sigma_mm": float(sigma), "filter_tol_mm": float(tol),
                    "items": int(items), "duplicate_rate": float(res["duplicate_tracks"][sel].sum() / items),
                    "merged_rate": float(res["merged_items"][sel].sum() / items),
                    "position_error_mm_mean": _pooled(res["track_errors_mm"][sel])[0],
                })
    return pd.DataFrame(rows)


def tolerance_band(tol: pd.DataFrame, stream: str = "non_overlapping") -> list[dict]:
    """Per noise level: the tolerances at which merged and duplicate rates are both
    below :data:`TARGET_RATE` (``band_lo``..``band_hi`` of the scanned values, None if none)."""
    out = []
    for sigma, g in tol[tol["stream"] == stream].groupby("detect_sigma_mm"):
        ok = g[(g["merged_rate"] < TARGET_RATE) & (g["duplicate_rate"] < TARGET_RATE)]["filter_tol_mm"]
        out.append({"detect_sigma_mm": float(sigma), "band_lo_mm": float(ok.min()) if len(ok) else None,
                    "band_hi_mm": float(ok.max()) if len(ok) else None})
    return out


def matching_speeds(scene: Scene, *, seed: int, seeds: int, beats: int, iters: int, bracket, chunk: int,
                    strategies=tuple(POLICIES), sensings=("perfect", "camera", "noisy"), cache_dir=None,
                    progress: bool = False) -> pd.DataFrame:
    """Part 3: the largest belt speed without a miss over ``beats`` beats, per stream,
    policy and sensing (``perfect``, ``camera``: the scene's, ``noisy``: :data:`NOISY`)."""
    lo, hi = bracket
    seed_arr = seed + np.arange(seeds)
    noisy = scene.replace(**NOISY)
    setups = {"perfect": (scene, False), "camera": (scene, True), "noisy": (noisy, True)}
    setups = {k: v for k, v in setups.items() if k in sensings}
    rows = []
    bar = progress_bar(len(strategies) * len(setups) * (iters + 2), "vision matching speed", progress)
    def one(job):  # one (policy, sensing) after the other in a job; two jobs at a time
        name, sensing = job
        policy = POLICIES[name]
        sc, vision = setups[sensing]

        def run(speeds):
            design = Design(seed_arr, np.asarray(speeds, np.float64), ORDERS.index("bottom_to_top"), sc.lambda_)
            res = simulate_design_streams(f"vision-match-{policy}-{sensing}", sc, policy, "continuous", beats,
                                          design, spec=NON_OVERLAPPING, vision=vision, chunk_size=chunk,
                                          cache_dir=cache_dir)
            bar.update(1)
            return res["missed_items"] == 0
        ok_lo, ok_hi = run(np.full(seeds, lo)), run(np.full(seeds, hi))
        low, high = np.full(seeds, float(lo)), np.full(seeds, float(hi))
        for _ in range(iters):
            mid = 0.5 * (low + high)
            ok = run(mid)
            low, high = np.where(ok, mid, low), np.where(ok, high, mid)
        speed = np.where(~ok_lo, np.nan, np.where(ok_hi, hi, low))
        status = np.where(~ok_lo, "below_bracket", np.where(ok_hi, "above_bracket", "ok"))
        return [{"strategy": name, "policy": policy, "sensing": sensing, "seed": int(seed_arr[i]),
                 "beats": beats, "matching_speed_mm_s": float(speed[i]), "status": str(status[i]),
                 "tolerance_mm_s": (hi - lo) / 2**iters} for i in range(seeds)]

    for part in concurrent_map(one, [(name, sensing) for name in strategies for sensing in setups]):
        rows += part
    bar.close()
    return pd.DataFrame(rows, columns=["strategy", "policy", "sensing", "seed", "beats", "matching_speed_mm_s",
                                       "status", "tolerance_mm_s"])


def run(out_dir, *, quick: bool, seed: int = 0, progress: bool = True, scene=None, sizes: dict | None = None,
        cache_dir=None) -> dict:
    """The front-end study into ``out_dir``: ``vision_filter.csv``, ``vision_tolerance.csv``,
    ``vision_matching_speed.csv`` and ``vision_summary.json``.

    Args:
        quick: the ``quick`` sizes of :data:`deltasort_jax.studies.sizes.SIZES` (else ``full``).
        seed: first stream seed.
        scene: a :class:`Scene`, a scene file or a preset name (default ``paper``).
        sizes: overrides of the sample sizes (keys of ``SIZES[...]["vision"]``).
    """
    t0 = time.perf_counter()
    seed = check_seed(seed)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = scene if isinstance(scene, Scene) else load_scene(scene)
    profile = profile_for(quick)
    size = {**SIZES[profile]["vision"], **(sizes or {})}
    chunks = CHUNKS[profile]
    check_stream(NON_OVERLAPPING, sc, "continuous")
    speed = float(size["speed"])
    chunk = chunks["chunk_continuous"]
    # each part runs its own configurations two at a time; the parts side by side measured no gain
    flt = filter_quality(sc, seed=seed, seeds=size["seeds"], beats=size["beats"], triggers=size["triggers"],
                         sigmas=size["sigmas"], speed=speed, chunk=chunk, cache_dir=cache_dir, progress=progress)
    atomic_write_csv(out / "vision_filter.csv", flt, float_format="%.6g")
    tol = tolerance_scan(sc, seed=seed, seeds=size["seeds"], beats=size["beats"], tols=size["tols"],
                         sigmas=size["tol_sigmas"], speed=speed, chunk=chunk, cache_dir=cache_dir, progress=progress)
    atomic_write_csv(out / "vision_tolerance.csv", tol, float_format="%.6g")
    ms = matching_speeds(sc, seed=seed, seeds=size["ms_seeds"], beats=size["ms_beats"], iters=size["ms_iters"],
                         bracket=tuple(size["ms_bracket"]), chunk=chunk, strategies=size["ms_strategies"],
                         sensings=size["ms_sensings"], cache_dir=cache_dir, progress=progress)
    atomic_write_csv(out / "vision_matching_speed.csv", ms, float_format="%.6g")
    summary = summarize(sc, flt, tol, ms, seed=seed, size=size)
    summary["wall_s"] = round(time.perf_counter() - t0, 2)
    atomic_write_text(out / SUMMARY, json_text(summary, indent=1))
    return {k: summary[k] for k in ("recommended_trigger_mm", "tolerance_band", "wall_s")}


def summarize(sc: Scene, flt: pd.DataFrame, tol: pd.DataFrame, ms: pd.DataFrame, *, seed: int, size: dict) -> dict:
    """The headline numbers of the study (what the report renders)."""
    default_sigma = sc.detect_sigma_mm
    at_sigma = flt[np.isclose(flt["detect_sigma_mm"], default_sigma)] if (
        np.isclose(flt["detect_sigma_mm"], default_sigma).any()) else flt
    full_recall = at_sigma[at_sigma["recall"] >= 1.0 - TARGET_RATE]
    recommended = float(full_recall["trigger_mm"].max()) if len(full_recall) else None
    speeds = {}
    for (strategy, sensing), g in ms.groupby(["strategy", "sensing"]):
        v = g["matching_speed_mm_s"].to_numpy(np.float64)
        d = stats.mean_ci(v[np.isfinite(v)])
        speeds[f"{strategy}/{sensing}"] = {"mean": d["mean"], "lo": d["lo"], "hi": d["hi"], "n": d["n"],
                                          "statuses": g["status"].value_counts().to_dict()}
    paper_merges = tol[(tol["stream"] == "paper") & np.isclose(tol["filter_tol_mm"], sc.filter_tol_mm)]
    return {
        "scene": sc.name, "seed": seed, "sizes": size,
        "camera": {k: getattr(sc, k) for k in ("camera_fov_x_min_mm", "camera_fov_x_max_mm", "camera_trigger_mm",
                                               "encoder_resolution_mm", "detect_prob", "detect_sigma_mm",
                                               "frame_latency_s", "filter_tol_mm", "grip_tol_mm",
                                               "item_diameter_mm")},
        "view_mm": view_length_mm(sc), "target_rate": TARGET_RATE, "noisy_camera": NOISY,
        "recommended_trigger_mm": recommended,
        "tolerance_band": tolerance_band(tol),
        "paper_stream_merged_rate_at_scene_tol": paper_merges[["detect_sigma_mm", "merged_rate"]].to_dict("records"),
        "matching_speed_mm_s": speeds,
        "files": ["vision_filter.csv", "vision_tolerance.csv", "vision_matching_speed.csv"],
    }
