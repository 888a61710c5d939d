"""A plain NumPy/Python float64 reference of the camera and the location filter:
loops over items, frames and detections, slow and obvious.

It imports nothing of :mod:`deltasort_jax.model` or :mod:`deltasort_jax.engine`; it
reads the same numbers (any object with the fields of
:class:`deltasort_jax.engine.vision.VisionParams`, and the arrays of its
``Detections``) and must give the same outputs as
:mod:`deltasort_jax.engine.vision`. Where the engine takes shortcuts, this module
does the obvious thing instead:

* frames of an item are found by walking f from its first frame in view while the
  item is still wholly inside the field of view;
* detections are processed in (frame, x, index) order by a Python ``sorted``;
* each detection is compared with **all** tracks so far (the engine: a window of the
  most recent ones), nearest first, ties -> the older track;
* ``item_of`` is a ``collections.Counter`` per track.
"""

from __future__ import annotations

import collections
import math
from typing import Any

import numpy as np


def _f(vp: Any, name: str) -> float:
    return float(np.asarray(getattr(vp, name)))


def camera_reference(draws, x0, y0, valid, v: float, vp: Any, q: int) -> dict[str, np.ndarray]:
    """The camera's frames of one stream, compressed like the engine's ``Detections``
    ((n * q,) arrays, item-major: entry ``i * q + k`` is item i in its k-th frame in view).

    Args:
        draws: ``(u, n1, n2)``, each (n, q): the uniform and the two normal draws
            (``deltasort_jax.engine.vision.camera_draws``).
        x0, y0: (n,) belt coordinates, mm; valid: (n,) bool.
        v: belt speed, mm/s (> 0).
        vp: the camera and filter numbers (fields of ``VisionParams``).
        q: Q, slots per item.
    Returns:
        dict with the fields of ``Detections``: item, frame, t_s, encoder_mm, in_view,
        detected, bx_mm, by_mm (and true_x0_mm, true_y0_mm, belt_speed_mm_s).
    """
    u, n1, n2 = (np.asarray(a, np.float64) for a in draws)
    x0 = np.asarray(x0, np.float64)
    y0 = np.asarray(y0, np.float64)
    n = len(x0)
    s = _f(vp, "trigger_mm")
    half = _f(vp, "item_diameter_mm") / 2
    lo, hi = _f(vp, "fov_x_min_mm") + half, _f(vp, "fov_x_max_mm") - half
    p, sigma = _f(vp, "detect_prob"), _f(vp, "detect_sigma_mm")
    out = {name: np.zeros(n * q, dtype) for name, dtype in (
        ("item", np.int64), ("frame", np.int64), ("t_s", np.float64), ("encoder_mm", np.float64),
        ("in_view", bool), ("detected", bool))}
    out["bx_mm"] = np.full(n * q, np.nan)
    out["by_mm"] = np.full(n * q, np.nan)
    for i in range(n):
        first = math.ceil((x0[i] - hi) / s)  # the first frame with x0 - e_f <= hi
        for k in range(q):
            j = i * q + k
            f = first + k
            e = f * s
            out["item"][j], out["frame"][j], out["encoder_mm"][j], out["t_s"][j] = i, f, e, e / v
            # wholly in view: lo <= x0 - e_f (in the same arithmetic as the engine's floor)
            if not (valid[i] and f <= math.floor((x0[i] - lo) / s)):
                continue
            out["in_view"][j] = True
            if u[i, k] < p:
                out["detected"][j] = True
                x_meas = (x0[i] - e) + sigma * n1[i, k]
                out["bx_mm"][j] = x_meas + e
                out["by_mm"][j] = y0[i] + sigma * n2[i, k]
    out["true_x0_mm"], out["true_y0_mm"], out["belt_speed_mm_s"] = x0, y0, float(v)
    return out


def filter_reference(det: Any, vp: Any) -> dict[str, Any]:
    """The location filter over all tracks, one detection at a time.

    Args:
        det: the fields of ``Detections`` (an object or a dict; arrays as NumPy).
        vp: the camera and filter numbers (fields of ``VisionParams``).
    Returns:
        dict: ``det_track`` (n Q,) (-1 if not detected), ``n_tracks``, and per-track
        lists (all tracks, in creation order): ``x0_mm``, ``y0_mm`` (incremental
        means), ``count``, ``item_of``, ``mixed``, ``t_last_s``, ``t_handoff_s``,
        ``grip_ok``.
    """
    get = (lambda k: np.asarray(det[k])) if isinstance(det, dict) else (lambda k: np.asarray(getattr(det, k)))
    detected, frame, item = get("detected"), get("frame"), get("item")
    bx, by, t = get("bx_mm").astype(np.float64), get("by_mm").astype(np.float64), get("t_s").astype(np.float64)
    tx, ty = get("true_x0_mm").astype(np.float64), get("true_y0_mm").astype(np.float64)
    v = float(get("belt_speed_mm_s"))
    tol = _f(vp, "filter_tol_mm")
    order = sorted(np.flatnonzero(detected), key=lambda j: (int(frame[j]), float(bx[j]), int(j)))
    det_track = np.full(len(detected), -1, np.int64)
    mx: list[float] = []
    my: list[float] = []
    cnt: list[int] = []
    members: list[list[int]] = []
    for j in order:
        best, best_d2 = -1, math.inf
        for k in range(len(mx)):  # all tracks, oldest first: a strict < keeps the older on ties
            d2 = (mx[k] - bx[j]) ** 2 + (my[k] - by[j]) ** 2
            if d2 < best_d2:
                best, best_d2 = k, d2
        if best >= 0 and best_d2 <= tol * tol:
            cnt[best] += 1
            mx[best] += (bx[j] - mx[best]) / cnt[best]
            my[best] += (by[j] - my[best]) / cnt[best]
            members[best].append(j)
        else:
            best = len(mx)
            mx.append(float(bx[j]))
            my.append(float(by[j]))
            cnt.append(1)
            members.append([j])
        det_track[j] = best
    half = _f(vp, "item_diameter_mm") / 2
    out: dict[str, Any] = {"det_track": det_track, "n_tracks": len(mx), "x0_mm": mx, "y0_mm": my,
                           "count": cnt, "item_of": [], "mixed": [], "t_last_s": [], "t_handoff_s": [],
                           "grip_ok": []}
    for k, mem in enumerate(members):
        counts = collections.Counter(int(item[j]) for j in mem)
        top = max(counts.values())
        it = min(i for i, c in counts.items() if c == top)
        t_last = max(float(t[j]) for j in mem)
        out["item_of"].append(it)
        out["mixed"].append(len(counts) > 1)
        out["t_last_s"].append(t_last)
        leave = (mx[k] - (_f(vp, "fov_x_min_mm") + half)) / v
        out["t_handoff_s"].append(max(leave, t_last) + _f(vp, "frame_latency_s"))
        out["grip_ok"].append(math.hypot(tx[it] - mx[k], ty[it] - my[k]) <= _f(vp, "grip_tol_mm"))
    return out


def metrics_reference(x0, y0, valid, det: Any, ref: dict[str, Any]) -> dict[str, float]:
    """The filter's metrics (names of ``deltasort_jax.engine.vision.METRIC_NAMES``)
    from :func:`filter_reference`'s output, by counting."""
    get = (lambda k: np.asarray(det[k])) if isinstance(det, dict) else (lambda k: np.asarray(getattr(det, k)))
    x0, y0, valid = np.asarray(x0, np.float64), np.asarray(y0, np.float64), np.asarray(valid, bool)
    n = len(x0)
    item, frame, in_view, detected = get("item"), get("frame"), get("in_view"), get("detected")
    frames_seen = [int(frame[j]) for j in range(len(item)) if in_view[j] and valid[item[j]]]
    dets = np.zeros(n, np.int64)
    for j in np.flatnonzero(detected):
        dets[item[j]] += 1
    named = collections.Counter(ref["item_of"])
    err = [math.hypot(x0[it] - ref["x0_mm"][k], y0[it] - ref["y0_mm"][k]) for k, it in enumerate(ref["item_of"])]
    return {
        "items": int(valid.sum()),
        "frames": (max(frames_seen) - min(frames_seen) + 1) if frames_seen else 0,
        "detections": int(detected.sum()),
        "tracks": ref["n_tracks"],
        "duplicate_tracks": sum(max(0, named[i] - 1) for i in range(n) if valid[i]),
        "merged_items": sum(1 for i in range(n) if valid[i] and dets[i] > 0 and named[i] == 0),
        "undetected_items": sum(1 for i in range(n) if valid[i] and dets[i] == 0),
        "position_error_mm_mean": float(np.mean(err)) if err else math.nan,
        "position_error_mm_p99": float(np.percentile(err, 99.0)) if err else math.nan,
        "overflow_tracks": 0,
    }
