"""The report section of the planners' continuous matching speed in the paper's scene
(:mod:`deltasort_jax.studies.planners_continuous`); rendering only, from its summary."""

from __future__ import annotations

import math
from pathlib import Path

from ..studies.planners_continuous import REFERENCE, SUMMARY, WINDOW_FS
from .sections import section_md


def _f(x, nd=3) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def _render(s: dict) -> str:
    size = s["sizes"]
    lines = [
        "## Look-ahead planners 3b: matching speed in the paper's scene (continuous)",
        "",
        f"{size['streams']} of the paper's streams of {size['beats']} beats; the matching speed of a stream is the "
        f"largest belt speed with no lost item (bisection in [{size['bracket'][0]:g}, {size['bracket'][1]:g}] mm/s, "
        f"resolution {s['resolution_mm_s']:.3f} mm/s). `{REFERENCE}` is the paper's continuous mode (a box takes its "
        "own beat's items); the others may take any item of the window (the line's window scope with one robot), "
        "so the planners look across the beat boundary. The difference is paired, per stream, against "
        f"`{REFERENCE}`.",
        "",
        "| method | median mm/s | mean [95 %] | minus FS (beat scope) [95 %] | minus FS (window) [95 %] |",
        "| --- | --- | --- | --- | --- |",
    ]

    def diff(d, key):
        x = d.get(f"diff_to_{key}")
        if not x:
            return "-"
        mark = " (above)" if d.get(f"beats_{key}") else ""
        return f"{x['mean']:+.3f} [{_f(x['lo'])}, {_f(x['hi'])}]{mark}"

    for name, d in s["methods"].items():
        lines.append(f"| {name} | {_f(d['median'])} | {_f(d['mean'])} [{_f(d['lo'])}, {_f(d['hi'])}] | "
                     f"{diff(d, 'fs')} | {diff(d, 'fs_window')} |")
    winners = [n for n, d in s["methods"].items() if d.get("beats_fs")]
    own = [n for n, d in s["methods"].items() if d.get("beats_fs_window")]
    lines += ["", ("Methods whose matching speed is above FS's (beat scope) by more than the 95 % interval of the "
                   "difference: " + ", ".join(f"`{w}`" for w in winners) + ".") if winners else
              "No method's matching speed is above FS's (beat scope) by more than its 95 % interval.",
              (f"Above `{WINDOW_FS}` as well (the planner's own gain, not only the wider choice): "
               + ", ".join(f"`{w}`" for w in own) + ".") if own else
              f"None is above `{WINDOW_FS}` by more than its interval: the gain is the window's, not the planner's.",
              "",
              f"These streams are {size['beats']} beats long, shorter than Table 4's 50: a short stream has fewer "
              "chances to lose an item, so every matching speed here is above the 50-beat ones of the "
              "`matching-speed` study; compare the methods with each other, on the same streams.",
              "", f"(wall time {s['wall_s']:.0f} s)", ""]
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the study, from ``out_dir/planners_continuous_summary.json``."""
    return section_md(out_dir, SUMMARY, "Look-ahead planners 3b: matching speed in the paper's scene (continuous)",
                      "reproduce --steps planners_continuous", _render)
