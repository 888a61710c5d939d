"""The report section of the planners' continuous matching speed in the paper's scene
(:mod:`deltasort_jax.studies.planners_continuous`); rendering only, from its summary."""

from __future__ import annotations

import math
from pathlib import Path

from ..studies.planners_continuous import REFERENCE, SUMMARY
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
        "| method | median mm/s | mean [95 %] | difference to FS [95 %] | beats FS |",
        "| --- | --- | --- | --- | --- |",
    ]
    for name, d in s["methods"].items():
        diff = d.get("diff_to_fs")
        dtxt = f"{diff['mean']:+.3f} [{_f(diff['lo'])}, {_f(diff['hi'])}]" if diff else "-"
        beats = ("yes" if d.get("beats_fs") else "no") if diff else "-"
        lines.append(f"| {name} | {_f(d['median'])} | {_f(d['mean'])} [{_f(d['lo'])}, {_f(d['hi'])}] | {dtxt} | "
                     f"{beats} |")
    winners = [n for n, d in s["methods"].items() if d.get("beats_fs")]
    lines += ["", ("Methods whose matching speed beats FS's by more than its 95 % interval: "
                   + ", ".join(f"`{w}`" for w in winners) + ".") if winners else
              "No method beats FS's matching speed by more than its 95 % interval.", "",
              f"(wall time {s['wall_s']:.0f} s)", ""]
    return "\n".join(lines)


def report_md(out_dir: str | Path) -> str:
    """Markdown section of the study, from ``out_dir/planners_continuous_summary.json``."""
    return section_md(out_dir, SUMMARY, "Look-ahead planners 3b: matching speed in the paper's scene (continuous)",
                      "reproduce --steps planners_continuous", _render)
