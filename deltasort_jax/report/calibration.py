"""The report section of the calibration study (:mod:`deltasort_jax.studies.calibration`).

Rendering only: the targets (the paper's Tables 2-3), the fitted statistics, the
joint-limit checks and the reachable gains come from ``calibration_summary.json``.
"""

from __future__ import annotations

from pathlib import Path

from ..studies.calibration import G_MM_S2, SPEEDS, STRATS, SUMMARY
from .sections import section_md


def _render(s: dict) -> str:
    t = s["targets"]
    v_lo, v_t2, v_hi = (f"{v:g}" for v in SPEEDS)  # Table 3's ends, Table 2's speed (the objective)
    lines = [
        "## Calibration: the open scene parameters fitted to Tables 2-3",
        "",
        f"{s['candidates']} candidate scenes (random search + cross-entropy refinement, seed {s['seed']}; "
        f"{s['beats_search']} common random beats each), scored by the weighted squared error of "
        f"{3 * len(STRATS)} numbers: Table 2's mean (sigma {s['sigma']['mean']} s) and SD (sigma "
        f"{s['sigma']['sd']} s) of {', '.join(STRATS)} at {v_t2} mm/s and Table 3's change from {v_lo} to "
        f"{v_hi} mm/s (sigma {s['sigma']['delta']} s). The best "
        f"candidates and the default were re-scored on {s['beats_rescore']} fresh beats. Bounds of the search: "
        + "; ".join(f"{k}: {v}" for k, v in s["bounds"].items()) + ".",
        "",
        "| statistic | paper | default `paper` scene | best fit |",
        "|---|---|---|---|",
    ]
    for st in STRATS:
        for k, label in (("mean", f"mean BT @{v_t2} (s)"), ("sd", f"SD BT @{v_t2} (s)"),
                         ("delta", f"BT({v_hi}) - BT({v_lo}) (s)")):
            lines.append(f"| {st} {label} | {t[st][k]:.2f} | {s['default_stats'][st][k]:.2f} | "
                         f"{s['best_stats'][st][k]:.2f} |")
    lines.append(f"| weighted squared error | 0 | {s['default_rescore']:.1f} | {s['best_rescore']:.1f} |")
    lines.append("")
    bj, dj = s["best_joint"], s["default_joint"]
    if not bj.get("checked", True):
        lines.append("Joint limits: not checked (--quick).")
    else:
        lines.append(
            f"Joint limits: {100 * (1 - s['share_within_joint_limits']):.0f} % of the candidates' GRS moves exceed "
            "the robot's joint acceleration or speed limits (one beat per order; they rank last). Re-checked on "
            f"more beats, {s['joint_limit_failed']} of the {s['joint_limit_checked']} best-ranked candidates were "
            f"dropped; peak joint acceleration {bj['max_joint_accel_rad_s2']:.0f} rad/s^2 in the best fit and "
            f"{dj['max_joint_accel_rad_s2']:.0f} rad/s^2 in the default (limit "
            f"{s['best_scene']['max_joint_accel_rad_s2']:.0f}).")
    lines.append("")
    b = s["best_scene"]
    lines.append(
        f"Best fit (preset `paper_fit`{' = the default' if s['best_is_default'] else ''}): a_max "
        f"{b['a_max_mm_s2'] / G_MM_S2:.1f} g, R {b['corner_radius_mm']:.0f} mm, dwells "
        f"{b['pick_dwell_s']:.3f} / {b['place_dwell_s']:.3f} s, O = ({b['start_xy_mm'][0]:.0f}, "
        f"{b['start_xy_mm'][1]:.0f}) mm, items in y [{b['belt_y_min_mm']:.0f}, {b['belt_y_max_mm']:.0f}] mm, "
        f"box {b['box_rows']} x {b['box_cols']} at ({b['box_center_xy_mm'][0]:.0f}, {b['box_center_xy_mm'][1]:.0f}) "
        f"mm, pitch {b['box_pitch_x_mm']:.0f} x {b['box_pitch_y_mm']:.0f} mm, {b['box_fill']}.")
    bg, dg, mg = s["best_static_opt_gain_pct"], s["default_static_opt_gain_pct"], s["max_gain_search"]
    pg = s["paper_gain_pct"]
    fg = mg["fresh_static_opt_gain_pct"]
    lines += [
        "",
        f"Reachability: on a static belt the exact optimal assignment gains {dg['1']:.2f} % / {dg['2']:.2f} % "
        f"(orders 1 / 2) over FS in the default scene and {bg['1']:.2f} % / {bg['2']:.2f} % in the best fit. "
        f"A separate search over the same space ({mg['candidates']} scenes, joint limits not imposed, so the "
        "search is the more generous) for the largest optimal gain among scenes whose static FS beat time is "
        f"{mg['fs_static_range_s'][0]:g}-{mg['fs_static_range_s'][1]:g} s "
        f"found at most {fg['1']:.2f} % / {fg['2']:.2f} % (re-measured on fresh beats; preset `max_gain` in "
        f"the output folder; its GRS gains at {v_t2} mm/s: {mg['grs_gain_at_7_pct']['1']:.2f} % / "
        f"{mg['grs_gain_at_7_pct']['2']:.2f} %). The paper reports GRS {pg['GRS1']} % / {pg['GRS2']} % and GES "
        f"{pg['GES1']} % / {pg['GES2']} %. No planner can beat the optimal assignment, so gains above it are "
        "unreachable in these scenes: "
        + ("the paper's GES gains are not reachable anywhere in the searched space."
           if max(fg.values()) < min(pg["GES1"], pg["GES2"]) else
           "the largest optimal gains found do reach the paper's GES gains."),
        "",
    ]
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the calibration study, from ``out_dir/calibration_summary.json``."""
    return section_md(out_dir, SUMMARY, "Calibration", "calibrate", _render)
