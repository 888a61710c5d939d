"""Event logs (``docs/formats.md#event-log``): one row per filled slot and per lost item
(and, in a sensed run, per failed or phantom pick)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ..files import atomic_write_csv, read_input_csv
from .frontend import CAUSES
from .simulate import PHANTOM, PICK_FAILED, PICKED

EVENT_COLUMNS = (
    "beat", "slot", "item", "status", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
    "t_place_s", "place_x_mm", "place_y_mm", "pick_path_mm", "place_path_mm", "policy", "order", "cause",
)
# the status column: a placed item, a lost one, and (sensed runs) the two wasted moves
EVENT_STATUSES = ("picked", "missed", "pick_failed", "phantom")
_STEP_STATUS = {PICKED: "picked", PICK_FAILED: "pick_failed", PHANTOM: "phantom"}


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
    missed["cause"] = "passed"  # with perfect sensing every lost item was passed
    return _finish(picked, missed, policy, order)


def _finish(picked: pd.DataFrame, missed: pd.DataFrame, policy: str, order: str) -> pd.DataFrame:
    missed["_key"] = missed["t_pick_s"]
    frames = [f for f in (picked, missed) if len(f)]
    df = pd.concat(frames, ignore_index=True) if frames else picked
    df["slot"] = df["slot"].astype("Int64")
    df = df.sort_values(["beat", "_key", "status"], kind="stable").drop(columns="_key")
    df["policy"] = policy
    df["order"] = order
    return df.reindex(columns=list(EVENT_COLUMNS)).reset_index(drop=True)


def sensed_events_frame(vres, policy: str, order: str, mode: str, items_per_beat: int) -> pd.DataFrame:
    """The event table of a sensed run (:class:`deltasort_jax.engine.frontend.VisionResult`
    of one run, numpy or jax arrays).

    One row per pick attempt -- ``picked`` (``slot`` the slot it filled), ``pick_failed``
    (the item was not within ``grip_tol_mm``) or ``phantom`` (the track's item had been
    taken already): the place fields of the last two are empty -- and one ``missed`` row
    per true item never placed, with its ``cause``. ``item`` is the true item's global
    index ``k * N + j`` of the layout; ``beat`` of an attempt is the box it was made for,
    of a missed item the box its track was offered to (the layout's beat if it had no
    track). With perfect sensing the table equals :func:`events_frame`'s (tested).
    """
    ev = vres.result.events
    step = np.asarray(ev.item)
    status = np.asarray(ev.status)
    track_item = np.asarray(vres.track_item)
    k_box, n_steps = step.shape
    cause = np.asarray(vres.cause)
    n_per_beat = items_per_beat
    box_idx = np.repeat(np.arange(k_box), n_steps).reshape(k_box, n_steps)
    att = step >= 0
    true_item = np.where(att, np.take_along_axis(track_item, np.maximum(step, 0), axis=1), -1)
    if mode == "single":
        true_item = np.where(att, box_idx * n_per_beat + true_item, -1)
    pick_xy = np.asarray(ev.pick_xy, dtype=np.float64)
    place_xy = np.asarray(ev.place_xy, dtype=np.float64)
    slot = np.asarray(ev.slot)
    picked = pd.DataFrame({
        "beat": box_idx[att],
        "slot": pd.array(np.where(slot >= 0, slot, 0)[att], dtype="Int64"),
        "item": true_item[att].astype(np.int64),
        "status": [_STEP_STATUS[int(c)] for c in status[att]],
        "t_start_s": np.asarray(ev.t_start, np.float64)[att],
        "t_pick_s": np.asarray(ev.t_pick, np.float64)[att],
        "pick_x_mm": pick_xy[..., 0][att],
        "pick_y_mm": pick_xy[..., 1][att],
        "t_place_s": np.asarray(ev.t_place, np.float64)[att],
        "place_x_mm": place_xy[..., 0][att],
        "place_y_mm": place_xy[..., 1][att],
        "pick_path_mm": np.asarray(ev.pick_path, np.float64)[att],
        "place_path_mm": np.asarray(ev.place_path, np.float64)[att],
    })
    picked.loc[picked["status"] != "picked", "slot"] = pd.NA
    picked["_key"] = picked["t_start_s"]
    lost_t = np.asarray(vres.lost_t, np.float64)
    if mode == "single":
        kk, jj = np.nonzero(cause >= 0)
        beat, item, why, when = kk, kk * n_per_beat + jj, cause[kk, jj], lost_t[kk, jj]
    else:
        (item,) = np.nonzero(cause >= 0)
        # the box each item's (last) track was offered to, else the layout's beat
        box_of = np.full(cause.shape[0], -1)
        rows, cols = np.nonzero(track_item >= 0)
        np.maximum.at(box_of, track_item[rows, cols], rows)
        beat = np.where(box_of[item] >= 0, box_of[item], item // n_per_beat)
        why, when = cause[item], lost_t[item]
    missed = pd.DataFrame({
        "beat": beat,
        "slot": pd.array([pd.NA] * len(item), dtype="Int64"),
        "item": np.asarray(item, np.int64),
        "status": "missed",
        "t_pick_s": when,
        "cause": [CAUSES[int(c)] for c in why],
    })
    return _finish(picked, missed, policy, order)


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
