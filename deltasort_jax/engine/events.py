"""Event logs (``docs/formats.md#event-log``): one row per filled slot and per lost item."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..files import atomic_write_csv, read_input_csv

EVENT_COLUMNS = (
    "beat", "slot", "item", "status", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
    "t_place_s", "place_x_mm", "place_y_mm", "pick_path_mm", "place_path_mm", "policy", "order",
)


def events_frame(result, policy: str, order: str) -> pd.DataFrame:
    """Build the event table of one run.

    Args:
        result: a :class:`deltasort_jax.engine.simulate.BeatResult` of one run (leading beat
            axis K), as numpy or jax arrays.
        policy, order: names written into every row.
    Returns:
        DataFrame with :data:`EVENT_COLUMNS`, rows in time order within each beat
        (beats in order). ``item`` is the global item index ``k * N + j`` of the
        layout CSV; missed rows leave slot and the pick/place fields empty and hold
        the loss time in ``t_pick_s``.
    """
    ev = result.events
    item = np.asarray(ev.item)
    k, n = item.shape
    beat_idx = np.repeat(np.arange(k), n).reshape(k, n)
    slot_idx = np.tile(np.arange(n), (k, 1))
    filled = item >= 0
    pick_xy = np.asarray(ev.pick_xy, dtype=np.float64)
    place_xy = np.asarray(ev.place_xy, dtype=np.float64)
    picked = pd.DataFrame({
        "beat": beat_idx[filled],
        "slot": slot_idx[filled],
        "item": (beat_idx * n + item)[filled],
        "status": "picked",
        "t_start_s": np.asarray(ev.t_start, np.float64)[filled],
        "t_pick_s": np.asarray(ev.t_pick, np.float64)[filled],
        "pick_x_mm": pick_xy[..., 0][filled],
        "pick_y_mm": pick_xy[..., 1][filled],
        "t_place_s": np.asarray(ev.t_place, np.float64)[filled],
        "place_x_mm": place_xy[..., 0][filled],
        "place_y_mm": place_xy[..., 1][filled],
        "pick_path_mm": np.asarray(ev.pick_path, np.float64)[filled],
        "place_path_mm": np.asarray(ev.place_path, np.float64)[filled],
    })
    picked["_key"] = picked["t_start_s"]
    lost_t = np.asarray(result.lost_t, np.float64)
    lost = np.isfinite(lost_t)
    kk, jj = np.nonzero(lost)
    missed = pd.DataFrame({
        "beat": kk,
        "slot": pd.array([pd.NA] * len(kk), dtype="Int64"),
        "item": kk * n + jj,
        "status": "missed",
        "t_pick_s": lost_t[lost],
    })
    missed["_key"] = missed["t_pick_s"]
    frames = [f for f in (picked, missed) if len(f)]
    df = pd.concat(frames, ignore_index=True) if frames else picked
    df["slot"] = df["slot"].astype("Int64")
    df = df.sort_values(["beat", "_key", "status"], kind="stable").drop(columns="_key")
    df["policy"] = policy
    df["order"] = order
    return df.reindex(columns=list(EVENT_COLUMNS)).reset_index(drop=True)


def write_events_csv(path: str | Path, df: pd.DataFrame) -> None:
    atomic_write_csv(path, df, float_format="%.9g")


def read_plan_csv(path: str | Path, n_beats: int, n_items: int) -> np.ndarray:
    """Read a pick plan -> priority (K, N) for the ``order`` policy.

    Any CSV with columns ``beat`` and ``item`` (global item index) works, e.g. an
    event log: the rows with ``status == picked`` (if the column exists), ordered
    by ``beat`` then ``slot`` (or file order), give each beat's pick sequence.
    Items a plan does not mention go last, in index order.
    """
    df = read_input_csv(path, "plan", ("beat", "item"))
    if "status" in df.columns:
        df = df[df["status"] == "picked"]
    for col in ("beat", "item"):
        v = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(v) | (v != np.floor(v))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"plan {path}: row {df.index[i]}, column {col}: must be an integer, "
                             f"got {df[col].iloc[i]!r}")
    if "slot" in df.columns:
        df = df.sort_values(["beat", "slot"], kind="stable")
    priority = np.tile(np.arange(n_items) + n_items, (n_beats, 1)).astype(np.int32)
    for beat, group in df.groupby("beat", sort=True):
        beat = int(beat)
        if not 0 <= beat < n_beats:
            raise ValueError(f"plan {path}: beat {beat} outside [0, {n_beats - 1}]")
        local = group["item"].to_numpy(dtype=np.int64) - beat * n_items
        if np.any(local < 0) or np.any(local >= n_items) or len(set(local)) != len(local):
            raise ValueError(f"plan {path}: beat {beat} names items outside the beat or twice")
        priority[beat, local] = np.arange(len(local))
    return priority
