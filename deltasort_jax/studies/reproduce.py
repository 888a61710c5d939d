"""``deltasort reproduce``: every study into one folder, and ``manifest.json``.

:data:`STUDIES` is the one list of the studies that ``reproduce`` runs, in order;
each is a :class:`Study` whose ``run(ctx, seed=, profile=, ga_config=)`` computes and
writes its CSV/JSON files into ``ctx.out_dir`` (sample sizes from
:mod:`deltasort_jax.studies.sizes`) and returns a small summary. A failed study is
recorded in the manifest and the others still run. Rendering ``REPORT.md`` from the
files is the report's job (:func:`deltasort_jax.report.render.write_report`).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import importlib.metadata
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ..files import atomic_write_text, json_text
from ..runtime import distributed
from ..runtime.sweeps import is_writer
from . import (
    bounds,
    calibration,
    figures,
    han_continuous,
    han_oneshot,
    lambda_search,
    line,
    planners_continuous,
    planners_decision,
    planners_paper,
    vision,
)
from .context import Context
from .matching_speed import run_matching_speed
from .sizes import SIZES
from .table2 import run_table2
from .table3 import run_table3
from .table4 import run_table4

VERSION_PACKAGES = ("jax", "jaxlib", "numpy", "optax", "pandas", "matplotlib", "scipy", "tqdm")


@dataclasses.dataclass(frozen=True)
class Study:
    """One step of ``reproduce``.

    Attributes:
        name: the step's name (``--steps``, manifest, report sections).
        run: ``run(ctx, *, seed, profile, ga_config) -> dict`` (a JSON-able summary).
        description: one line for the docs.
    """

    name: str
    run: Callable[..., dict]
    description: str = ""


def _table(fn, key):
    def run(ctx: Context, *, seed: int, profile: str, ga_config=None) -> dict:
        kw = dict(SIZES[profile][key])
        if fn is run_table2:
            kw["ga_config"] = ga_config
        return fn(ctx, seed=seed, **kw)
    return run


def _analysis(mod):
    def run(ctx: Context, *, seed: int, profile: str, ga_config=None) -> dict:
        return mod.run(ctx.out_dir, quick=profile != "full", seed=seed, progress=ctx.progress, scene=ctx.scene)
    return run


STUDIES: tuple[Study, ...] = (
    Study("table2", _table(run_table2, "table2"), "Table 2: six strategies at 7 mm/s"),
    Study("table3", _table(run_table3, "table3"), "Table 3: beat times at 6 .. 8.5 mm/s"),
    Study("table4", _table(run_table4, "table4"), "Table 4: 50-beat continuous runs"),
    Study("matching-speed", _table(run_matching_speed, "matching_speed"), "the matching speed per stream"),
    Study("lambda_search", _analysis(lambda_search), "lambda of eq. 11: grid and surrogate tuning"),
    Study("bounds", _analysis(bounds), "optimal bounds: how much any pick order can gain"),
    Study("calibration", _analysis(calibration), "search of the open parameters for the paper's numbers"),
    Study("figures", _analysis(figures), "the data of the paper's figures (drawn by the report)"),
    Study("vision", _analysis(vision), "the front end: camera trigger, filter tolerance, matching speed with vision"),
    Study("han_oneshot", _analysis(han_oneshot), "look-ahead planners: one-shot instances, one drop-off point"),
    Study("han_continuous", _analysis(han_continuous), "look-ahead planners: continuous runs, one drop-off point"),
    Study("planners_paper", _analysis(planners_paper), "look-ahead planners in the paper's scene (single beats)"),
    Study("planners_continuous", _analysis(planners_continuous),
          "look-ahead planners: matching speed in the paper's scene, across beat boundaries"),
    Study("planners_decision", _analysis(planners_decision), "look-ahead planners: decision time per pick"),
    Study("line", _analysis(line), "a line of robots: matching speed by rule and K, overload, winners"),
)
STUDY_NAMES = tuple(s.name for s in STUDIES)


def package_versions() -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = None
    try:
        out["deltasort_jax"] = importlib.metadata.version("deltasort_jax")
    except importlib.metadata.PackageNotFoundError:
        out["deltasort_jax"] = None
    return out


def git_state() -> dict[str, Any]:
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True,
                                timeout=10, check=True).stdout.strip()
        status = subprocess.run(["git", "-C", str(root), "status", "--porcelain"], capture_output=True,
                                text=True, timeout=10, check=True).stdout
        return {"commit": commit, "dirty": bool(status.strip()), "root": str(root)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None, "root": str(root)}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (str, int, bool)) or x is None:
        return x
    return str(x)


def run(ctx: Context, *, seed: int, profile: str, ga_config=None, steps=None,
        command: str | None = None) -> dict[str, Any]:
    """Run the studies ``steps`` (default: all) into ``ctx.out_dir``; write manifest.json.

    Returns:
        The manifest (also written as ``manifest.json``); ``manifest["ok"]`` is False
        if a study failed.
    """
    t_start = time.perf_counter()
    git = git_state()  # before anything is written
    steps = STUDY_NAMES if steps is None else tuple(steps)
    for s in steps:
        if s not in STUDY_NAMES:
            raise ValueError(f"steps must be among {', '.join(STUDY_NAMES)}, got {s!r}")
    out = ctx.out_dir
    out.mkdir(parents=True, exist_ok=True)
    log: list[dict[str, Any]] = []
    for study in STUDIES:
        if study.name not in steps:
            continue
        distributed.barrier(f"reproduce {study.name}")  # several processes: the steps before are on disk
        t0 = time.perf_counter()
        entry: dict[str, Any] = {"step": study.name}
        try:
            entry["summary"] = study.run(ctx, seed=seed, profile=profile, ga_config=ga_config)
            entry["status"] = "ok"
        except Exception as exc:  # a failed step is reported, the others still run
            entry["status"] = "failed"
            entry["error"] = f"{type(exc).__name__}: {exc}"
            entry["traceback"] = traceback.format_exc()
            print(f"deltasort reproduce: step {study.name} failed: {entry['error']}", file=sys.stderr)
        entry["wall_s"] = round(time.perf_counter() - t0, 3)
        print(f"reproduce: {study.name} {entry['status']} in {entry['wall_s']:.1f} s", file=sys.stderr)
        log.append(entry)
    manifest = {
        "command": command or "deltasort reproduce",
        "created_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "quick": profile != "full",
        "profile": profile,
        "seed": seed,
        "sizes": {k: v for k, v in SIZES[profile].items()},
        "argv": list(sys.argv),
        "ga_config": None if ga_config is None else dataclasses.asdict(ga_config),
        "chunks": {"single": ctx.chunk_single, "continuous": ctx.chunk_continuous, "ga": ctx.chunk_ga},
        "dtype": np.dtype(ctx.dtype).name,
        "cache_dir": None if ctx.cache_dir is None else str(ctx.cache_dir),
        "scene": ctx.scene.to_dict(),
        "steps": log,
        "ok": all(e["status"] == "ok" for e in log),
        "versions": package_versions(),
        "git": git,
        "devices": [str(d) for d in jax.devices()],
        "platform": jax.devices()[0].platform,
        "host": {"cpu_count": os.cpu_count(), "machine": platform.machine(), "system": platform.system()},
        "total_wall_s": round(time.perf_counter() - t_start, 3),
    }
    if is_writer():
        atomic_write_text(out / "manifest.json", json_text(_jsonable(manifest)) + "\n")
    return manifest
