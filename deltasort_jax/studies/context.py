"""Where and how the studies run (:class:`Context`), and the checks of their inputs.

Every study validates its arguments with these before anything is compiled: a bad
value is a ``ValueError`` naming the parameter and its allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..files import atomic_write_csv
from ..model.scene import Scene
from ..runtime.sweeps import is_writer
from .sizes import CHUNKS


@dataclasses.dataclass
class Context:
    """Where and how the experiments run.

    Attributes:
        scene: the scene (everything but the swept fields).
        out_dir: where CSVs go.
        cache_dir: chunk cache of the sweeps (``None``: no caching).
        progress: tqdm bars on stderr.
        devices: JAX devices to shard over (``None``: all).
        chunk_single: single beats per chunk.
        chunk_continuous: continuous runs per chunk.
        chunk_ga: GES beats per chunk (64: 32 per device on two, the GA's own beat
            batch; the GA's time per beat grows at small widths, 2 beats per device
            ran 2.6x slower per beat, and in float32 the width changes the plans by
            rounding, see README "The GA planner").
        dtype: float dtype of the simulation.
        stream: the item stream of the sweeps' random layouts
            (:class:`deltasort_jax.engine.streams.StreamSpec`; None: the paper's beats).
        vision: the sweeps plan and pick from the camera's tracks
            (:mod:`deltasort_jax.engine.frontend`).
    """

    scene: Scene = dataclasses.field(default_factory=Scene)
    out_dir: Path = Path("results")
    cache_dir: Path | None = None
    progress: bool = True
    devices: int | None = None
    chunk_single: int = CHUNKS["full"]["chunk_single"]
    chunk_continuous: int = CHUNKS["full"]["chunk_continuous"]  # = the default stream count: no padded runs
    chunk_ga: int = CHUNKS["full"]["chunk_ga"]
    dtype: Any = np.float32
    stream: Any = None
    vision: bool = False

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        for name in ("chunk_single", "chunk_continuous", "chunk_ga"):
            check_count(name, getattr(self, name), 1, 1_000_000)

    def write_csv(self, name: str, df: pd.DataFrame) -> Path:
        path = self.out_dir / name
        if is_writer():
            atomic_write_csv(path, df)
        return path


def check_count(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_speeds(speeds, scene: Scene, name: str = "speeds") -> tuple[float, ...]:
    """Belt speeds in mm/s: finite, > 0 and at most the scene's largest allowed speed."""
    vals = tuple(float(v) for v in np.atleast_1d(np.asarray(speeds, dtype=np.float64)))
    if not vals:
        raise ValueError(f"{name} must list at least one belt speed")
    vmax = scene.max_belt_speed_mm_s
    for v in vals:
        if not (math.isfinite(v) and 0.0 < v <= vmax):
            raise ValueError(f"{name}: a belt speed must be in (0, {vmax:.1f}] mm/s for this scene, got {v}")
    return vals
