"""Random item layouts (keys in, arrays out) and layout CSV input/output.

Convention (``docs/model.md#random-layouts``): a single beat's items
are uniform in ``x_max - L_beat <= x <= x_max`` and ``belt_y_min <= y <= belt_y_max``;
a continuous stream puts beat k in the next ``L_beat`` upstream,
``x_max - L_beat + k L_beat <= x <= x_max + k L_beat``. Within a beat items are
numbered by x ascending (``docs/formats.md#layout-csv``).
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..files import atomic_write_csv, read_input_csv
from .scene import Scene

LAYOUT_COLUMNS = ("item", "x_mm", "y_mm")


def random_beats(key, scene: Scene, n_beats: int, stream: bool = False, dtype=None):
    """Draw ``n_beats`` beats of ``items_per_beat`` items (default dtype: float64 under x64).

    Args:
        key: a ``jax.random`` key.
        stream: False -- every beat in the same 200 mm at the workspace's upstream end
            (independent single beats); True -- beat k shifted k * L_beat upstream
            (one continuous stream).
    Returns:
        (n_beats, items_per_beat, 2) positions at t = 0, x ascending within a beat.
    """
    if dtype is None:
        dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    n = scene.items_per_beat
    kx, ky = jax.random.split(key)
    length = scene.beat_length_mm
    # drawn in float32 whatever the dtype, so x64 and x32 runs see the same layouts
    ux = jax.random.uniform(kx, (n_beats, n), jnp.float32).astype(dtype)
    uy = jax.random.uniform(ky, (n_beats, n), jnp.float32).astype(dtype)
    x = scene.x_max_mm - length + length * ux
    y = scene.belt_y_min_mm + (scene.belt_y_max_mm - scene.belt_y_min_mm) * uy
    if stream:
        x = x + length * jnp.arange(n_beats).astype(dtype)[:, None]
    order = jnp.argsort(x, axis=1)
    x = jnp.take_along_axis(x, order, axis=1)
    y = jnp.take_along_axis(y, order, axis=1)
    return jnp.stack([x, y], axis=-1)


def random_layouts(key, scene: Scene, n_layouts: int, n_beats: int, stream: bool, dtype=None):
    """(n_layouts, n_beats, N, 2): one independent layout per ``fold_in(key, i)``."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_layouts))
    return jax.vmap(lambda k: random_beats(k, scene, n_beats, stream, dtype))(keys)


def write_layout_csv(path: str | Path, layout_xy) -> None:
    """Write a (K, N, 2) layout as CSV ``item,x_mm,y_mm`` (item = k * N + j)."""
    arr = np.asarray(layout_xy, dtype=np.float64)
    flat = arr.reshape(-1, 2)
    atomic_write_csv(path, pd.DataFrame(
        {"item": np.arange(flat.shape[0]), "x_mm": flat[:, 0], "y_mm": flat[:, 1]}
    ), float_format="%.6f")


def read_layout_csv(path: str | Path, scene: Scene) -> np.ndarray:
    """Read a layout CSV into (K, N, 2), validating columns, values and beat sizes.

    Items are ordered by ``item``; within each beat they are re-sorted by x
    ascending if they are not already (the beat's numbering convention).
    """
    df = read_input_csv(path, "layout", LAYOUT_COLUMNS)
    if df.empty:
        raise ValueError(f"layout {path}: no items")
    vals = df[list(LAYOUT_COLUMNS)].apply(pd.to_numeric, errors="coerce")
    if vals.isna().any().any():
        bad = vals.isna().any(axis=1).to_numpy().nonzero()[0][0]
        raise ValueError(f"layout {path}: row {bad} has a missing or non-numeric value")
    vals = vals.sort_values("item")
    items = vals["item"].to_numpy()
    if not np.array_equal(items, np.arange(len(items))):
        raise ValueError(f"layout {path}: item must run 0 .. {len(items) - 1} without gaps")
    n = scene.items_per_beat
    if len(items) % n:
        raise ValueError(
            f"layout {path}: {len(items)} items is not a whole number of beats of "
            f"items_per_beat = {n}"
        )
    xy = vals[["x_mm", "y_mm"]].to_numpy(dtype=np.float64).reshape(-1, n, 2)
    order = np.argsort(xy[..., 0], axis=1, kind="stable")
    return np.take_along_axis(xy, order[..., None], axis=1)
