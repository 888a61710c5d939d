"""What every report section of an analysis study shares: its JSON summary.

A study (:mod:`deltasort_jax.studies`) writes ``<name>_summary.json`` beside its CSVs; its
section renders from that summary alone (:func:`section_md`), or says which command to run
where the study has not run in the results folder.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..files import read_json


def read_summary(out_dir: str | Path, name: str) -> dict | None:
    """The JSON summary ``out_dir/name`` a study wrote, or None where there is none."""
    path = Path(out_dir) / name
    return read_json(path) if path.exists() else None


def section_md(out_dir: str | Path, name: str, title: str, command: str, render: Callable[[dict], str]) -> str:
    """A study's Markdown section: ``render(summary)`` of its summary ``out_dir/name``.

    Args:
        out_dir: the results folder.
        name: the summary's file name, e.g. ``bounds_summary.json``.
        title: the section's heading where the summary is missing.
        command: the ``deltasort`` command that writes the summary.
        render: the section's Markdown from the summary (a dict, as the study wrote it).
    Returns:
        The section, or a heading and a note naming ``command`` where there is no summary.
    """
    summary = read_summary(out_dir, name)
    if summary is None:
        return f"## {title}\n\n({name} not found: run `deltasort {command}` first.)\n"
    return render(summary)
