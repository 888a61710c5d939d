"""The report section and figure of the front-end study (:mod:`deltasort_jax.studies.vision`).

Rendering only: every number comes from the files the study wrote
(``vision_summary.json``, ``vision_filter.csv``, ``vision_tolerance.csv``).
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.figure import Figure

from ..files import atomic_savefig, read_csv_columns
from ..studies.vision import SUMMARY
from .sections import read_summary, section_md

FIGURE = "figures/vision.png"


def plot(out_dir: str | Path) -> str | None:
    """Draw ``figures/vision.png`` from the study's CSVs (None where they are missing)."""
    out = Path(out_dir)
    if not (out / "vision_filter.csv").exists() or not (out / "vision_tolerance.csv").exists():
        return None
    flt = read_csv_columns(out / "vision_filter.csv", ())
    tol = read_csv_columns(out / "vision_tolerance.csv", ())
    fig = Figure(figsize=(14, 4))
    ax = fig.subplots(1, 3)
    for sigma, g in flt.groupby("detect_sigma_mm"):
        g = g.sort_values("trigger_mm")
        ax[0].plot(g["trigger_mm"], 100 * (1 - g["recall"]), "o-", label=f"sigma {sigma:g} mm")
        ax[1].plot(g["trigger_mm"], g["position_error_mm_mean"], "o-", label=f"sigma {sigma:g} mm")
    view = float(flt["view_mm"].iloc[0])
    for a in ax[:2]:
        a.axvline(view, color="grey", ls=":", lw=1)
        a.set_xlabel("camera trigger spacing, mm (dotted: the view)")
        a.legend(fontsize=8)
    ax[0].set_ylabel("undetected items, %")
    ax[0].set_title("recall")
    ax[1].set_ylabel("track position error, mean, mm")
    ax[1].set_title("position error")
    for (stream, sigma), g in tol.groupby(["stream", "detect_sigma_mm"]):
        g = g.sort_values("filter_tol_mm")
        ls = "-" if stream == "non_overlapping" else "--"
        ax[2].plot(g["filter_tol_mm"], 100 * g["duplicate_rate"], "o" + ls, label=f"dup, {stream}, s={sigma:g}")
        ax[2].plot(g["filter_tol_mm"], 100 * g["merged_rate"], "x" + ls, label=f"merged, {stream}, s={sigma:g}")
    ax[2].axhline(0.1, color="k", lw=1, ls=":")
    ax[2].set_yscale("symlog", linthresh=0.01)
    ax[2].set_xlabel("filter_tol_mm")
    ax[2].set_ylabel("% of items")
    ax[2].set_title("duplicate tracks and merged items (dotted: 0.1 %)")
    ax[2].legend(fontsize=6)
    fig.tight_layout()
    (out / "figures").mkdir(parents=True, exist_ok=True)
    atomic_savefig(fig, out / FIGURE, dpi=110)
    return FIGURE


def _fmt(x, nd=3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _render(s: dict, out_dir: Path) -> str:
    cam = s["camera"]
    figure = plot(out_dir)
    flt = read_csv_columns(out_dir / "vision_filter.csv", ())
    lines = [
        "## The front end: camera, location filter, picking from tracks",
        "",
        f"Scene `{s['scene']}`; camera field of view x in [{cam['camera_fov_x_min_mm']:g}, "
        f"{cam['camera_fov_x_max_mm']:g}] mm (an item of {cam['item_diameter_mm']:g} mm is wholly in view over "
        f"{s['view_mm']:g} mm of travel), trigger every {cam['camera_trigger_mm']:g} mm (encoder "
        f"{cam['encoder_resolution_mm']:g} mm), detection probability {cam['detect_prob']:g}, noise "
        f"{cam['detect_sigma_mm']:g} mm per axis, latency {cam['frame_latency_s']:g} s, filter tolerance "
        f"{cam['filter_tol_mm']:g} mm, gripper tolerance {cam['grip_tol_mm']:g} mm. Streams: non-overlapping "
        f"uniform items at the scene's density unless said; sizes {s['sizes']['seeds']} streams x "
        f"{s['sizes']['beats']} beats per setting (seed {s['seed']}).",
        "",
        "| trigger mm | noise mm | frames/item | detections/item | recall % | duplicate % | merged % "
        "| error mean mm | error p99 mm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for _, r in flt.sort_values(["trigger_mm", "detect_sigma_mm"]).iterrows():
        lines.append(
            f"| {r['trigger_mm']:g} | {r['detect_sigma_mm']:g} | {int(r['frames_per_item'])} | "
            f"{r['detections_per_item']:.2f} | {100 * r['recall']:.2f} | {100 * r['duplicate_rate']:.3f} | "
            f"{100 * r['merged_rate']:.3f} | {_fmt(r['position_error_mm_mean'])} | "
            f"{_fmt(r['position_error_mm_p99'])} |")
    lines.append("")
    band = "; ".join(
        f"noise {b['detect_sigma_mm']:g} mm: "
        + (f"{b['band_lo_mm']:g} .. {b['band_hi_mm']:g} mm" if b["band_lo_mm"] is not None else "none scanned")
        for b in s["tolerance_band"])
    paper = ", ".join(f"{100 * r['merged_rate']:.2f} % at noise {r['detect_sigma_mm']:g} mm"
                      for r in s["paper_stream_merged_rate_at_scene_tol"])
    rec = s["recommended_trigger_mm"]
    lines += [
        f"- **Trigger spacing.** Recall stays at 100 % while the spacing is within the view ({s['view_mm']:g} mm: "
        "every item is wholly in view in at least one frame); beyond it items pass unseen. More frames per item "
        "average the noise down (error ~ sigma / sqrt(frames)). "
        + (f"The largest scanned spacing with recall >= {100 * (1 - s['target_rate']):.1f} % at the scene's noise "
           f"is {rec:g} mm." if rec is not None else "No scanned spacing reached the target recall."),
        f"- **Filter tolerance.** Tolerances that keep duplicate tracks and merged items both under "
        f"{100 * s['target_rate']:.1f} % of the items (non-overlapping streams): {band}. A tolerance must exceed "
        "a few noise sigmas (else one item's detections split into several tracks: duplicates, phantom picks) and "
        "stay below the item spacing the stream guarantees (else neighbours merge). The paper's own layouts "
        "place items independently, so two can lie closer than any tolerance: at the scene's tolerance "
        f"{cam['filter_tol_mm']:g} mm they merge {paper} -- a real line needs separated items (or a smaller "
        "tolerance and a better camera).",
        "",
        "Matching speed (largest belt speed without a miss over "
        f"{s['sizes']['ms_beats']} beats, non-overlapping streams, bisection to "
        f"{(s['sizes']['ms_bracket'][1] - s['sizes']['ms_bracket'][0]) / 2 ** s['sizes']['ms_iters']:.3f} mm/s; "
        f"mean [95 % interval] over {s['sizes']['ms_seeds']} streams; `noisy`: noise "
        f"{s['noisy_camera']['detect_sigma_mm']:g} mm, detection probability {s['noisy_camera']['detect_prob']:g}):",
        "",
        "| strategy / sensing | matching speed mm/s | streams |",
        "|---|---|---|",
    ]
    for key, d in s["matching_speed_mm_s"].items():
        ci = f" [{d['lo']:.3f}, {d['hi']:.3f}]" if d["lo"] is not None and math.isfinite(d["lo"] or math.nan) else ""
        lines.append(f"| {key} | {_fmt(d['mean'])}{ci} | {d['n']} |")
    lines.append("")
    if figure:
        lines += [f"![front end]({figure})", ""]
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the front-end study (draws its figure)."""
    out = Path(out_dir)
    if read_summary(out, SUMMARY) is None:
        return section_md(out, SUMMARY, "The front end", "reproduce --steps vision", lambda s: "")
    return section_md(out, SUMMARY, "The front end", "reproduce --steps vision", lambda s: _render(s, out))
