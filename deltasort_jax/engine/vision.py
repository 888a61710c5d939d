"""The front end of the sorting line: the encoder-triggered camera and the location
filter (Fig. 4's recognition area CDEF; ``docs/model.md#the-front-end``).

Coordinates are mm, times s. Items move in -x at the belt speed ``v > 0`` (a traced
scalar). The *belt coordinates* of a point are where it is at t = 0 of the run's
clock, ``x0 = x(t) + v t``: an item is the point ``(x0, y0)`` (a disc of diameter d).

Camera (:func:`camera_frames`). The controller triggers the camera on encoder pulses,
so frame f (any integer; negative frames are before t = 0: the camera has been running
before the run) is taken at belt travel ``e_f = f s`` (``s`` the effective trigger
spacing, :func:`vision_params`), at ``t_f = e_f / v``, and its encoder value is exactly
``e_f``. Item i is in view in frame f iff it is wholly inside the field of view,
``fov_x_min + d/2 <= x0_i - e_f <= fov_x_max - d/2``: frames
``ceil((x0_i - (fov_x_max - d/2)) / s) .. floor((x0_i - (fov_x_min + d/2)) / s)``, at
most Q of them (:class:`VisionSizes`). Each in-view (item, frame) is detected with
probability ``detect_prob``; a detection measures ``x0_i - e_f + sigma n1``,
``y0_i + sigma n2`` and is brought to belt coordinates with the frame's encoder value.

Location filter (:func:`location_filter`). Detections are processed in the order a
controller gets them, (frame, then x in belt coordinates ascending): each joins the
existing track whose mean is nearest (Euclidean, ties -> the older track) if that
distance is <= ``filter_tol_mm``, otherwise starts a new track; a track's position is
the mean of its detections. It is one ``lax.scan`` over the detections in that order
whose carry is a ring buffer of the R most recently created tracks (R =
``track_window``): a step costs O(R), not O(tracks). The result equals matching
against all tracks (the reference, :mod:`deltasort_jax.baselines.vision_reference`)
unless a track that left the window could still have been matched; the scan checks
this on every eviction and counts the doubtful ones in ``Tracks.window_misses``
(0 = certified exact; see :func:`vision_sizes` for how R is chosen). The default
path, ``method="cluster"`` (:func:`_cluster_assign`), proves per stream that the
scan would make each item's detections one track (boxes of an item's detections
within the tolerance, boxes of different items beyond it, no doubtful eviction) and
then numbers the items by their first detection, in O(n Q) work and two sorts of n
keys; a stream without the proof runs the scan. A third exact path,
``method="frames"``, takes one step per frame instead of one per detection (~50
times fewer sequential steps; :func:`_frame_assign`), but on a CPU, where a step
costs its width, it is slower than the scan (measured). All three give the same
:class:`Tracks` bit for bit (tested).

Layout. The camera's output is *compressed*: Q slots per item, item-major,
``(n * Q,)`` arrays with detection ``i * Q + q`` = item i in its q-th frame in view
(slot q of an item seen in fewer than Q frames is ``in_view`` False). This is what
the filter and the batched runs use (memory n Q, independent of the stream's length
in frames). :func:`frames_dense` expands it to the issue's (frames x items) arrays
for small cases (host side, NumPy).

Everything here is pure and written for one stream: ``jax.vmap`` it over a batch of
streams (keys, items and belt speeds), as the tests do.
"""

from __future__ import annotations

import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import fastrandom

_BIG_ID = np.iinfo(np.int32).max  # track id of an empty ring-buffer slot


class VisionParams(NamedTuple):
    """Traced numbers of the camera and the filter (0-d arrays; any may vary per
    stream under ``vmap`` without recompiling).

    Fields:
        fov_x_min_mm: () downstream edge of the field of view, mm (x at the frame's time).
        fov_x_max_mm: () upstream edge of the field of view, mm.
        trigger_mm: () effective belt travel between frames (whole encoder pulses), mm.
        detect_prob: () probability that an in-view item is detected in a frame.
        detect_sigma_mm: () standard deviation of the position noise, x and y, mm.
        frame_latency_s: () from the exposure until the positions reach the controller, s.
        filter_tol_mm: () a detection joins a track whose mean is within this, mm.
        grip_tol_mm: () a pick succeeds when the item is within this of the gripper, mm.
        item_diameter_mm: () item diameter, mm.
    """

    fov_x_min_mm: Any
    fov_x_max_mm: Any
    trigger_mm: Any
    detect_prob: Any
    detect_sigma_mm: Any
    frame_latency_s: Any
    filter_tol_mm: Any
    grip_tol_mm: Any
    item_diameter_mm: Any


class VisionSizes(NamedTuple):
    """Static sizes of the front end (Python ints; part of the jit key).

    Fields:
        n_items: n, items per stream (padding included).
        frames_per_item: Q, the most frames an item can be in view in.
        track_window: R, how many of the most recently created tracks a detection is
            matched against (the filter's ring buffer).
        track_capacity: T, the most tracks reported per stream (longer arrays of
            :class:`Tracks`); tracks beyond it are dropped and counted.
    """

    n_items: int
    frames_per_item: int
    track_window: int
    track_capacity: int


class Detections(NamedTuple):
    """The camera's output for one stream, compressed: (n * Q,) arrays, item-major
    (entry ``i * Q + q`` is item i in its q-th frame in view), plus the truth.

    Fields:
        item: (n Q,) int32 item index i.
        frame: (n Q,) int32 frame number f (its slot's frame, in view or not).
        t_s: (n Q,) frame time ``e_f / v``, s.
        encoder_mm: (n Q,) the frame's encoder value ``e_f = f s``, mm.
        in_view: (n Q,) bool, the item is wholly in view in that frame (valid items only).
        detected: (n Q,) bool, in view and detected.
        bx_mm: (n Q,) measured x in belt coordinates, mm (NaN where not detected).
        by_mm: (n Q,) measured y, mm (NaN where not detected).
        true_x0_mm: (n,) the items' true belt coordinates, mm (the simulator's truth:
            the filter uses them only to score tracks, ``item_of`` and ``grip_ok``, and
            its frame path to order items for speed: no result depends on that order).
        true_y0_mm: (n,) the items' true y, mm.
        belt_speed_mm_s: () the belt speed of the run, mm/s.
    """

    item: Any
    frame: Any
    t_s: Any
    encoder_mm: Any
    in_view: Any
    detected: Any
    bx_mm: Any
    by_mm: Any
    true_x0_mm: Any
    true_y0_mm: Any
    belt_speed_mm_s: Any


class Tracks(NamedTuple):
    """The location filter's output for one stream (T = ``track_capacity``).

    Track ids are in creation order. Per-track arrays are (T,); entries at ids >=
    ``n_tracks`` are invalid (``valid`` False, positions and times NaN, ``item_of`` -1).

    Fields:
        det_track: (n Q,) int32 track of each detection (-1 if not detected or its
            track was dropped for capacity).
        n_tracks: () int32 tracks reported (<= T).
        overflow_tracks: () int32 tracks created beyond T (dropped).
        window_misses: () int32 tracks evicted from the ring buffer while a later
            detection could still have been within ``filter_tol_mm`` of them (x test,
            conservative); 0 certifies that the result equals matching against all tracks.
        valid: (T,) bool.
        x0_mm: (T,) mean x of its detections, belt coordinates, mm.
        y0_mm: (T,) mean y, mm.
        count: (T,) int32 detections in the track.
        item_of: (T,) int32 the item with most detections in it (ties -> lowest index).
        mixed: (T,) bool, it holds detections of more than one item.
        t_last_s: (T,) time of its last detection, s.
        t_handoff_s: (T,) ``max((x0_mm - (fov_x_min + d/2)) / v, t_last_s) +
            frame_latency_s``: when the controller hands it to the robot (its estimated
            position leaves the view, plus the latency), s.
        grip_ok: (T,) bool, the true position of ``item_of`` is within ``grip_tol_mm``
            of the track's position (the belt moves both together, so this decides
            every pick made from the track).
    """

    det_track: Any
    n_tracks: Any
    overflow_tracks: Any
    window_misses: Any
    valid: Any
    x0_mm: Any
    y0_mm: Any
    count: Any
    item_of: Any
    mixed: Any
    t_last_s: Any
    t_handoff_s: Any
    grip_ok: Any


# ---------------------------------------------------------------------------------
# parameters and sizes (eager, plain Python)
# ---------------------------------------------------------------------------------
def effective_trigger_mm(trigger_mm: float, encoder_resolution_mm: float) -> float:
    """The trigger spacing in whole encoder pulses: ``max(1, round(trigger / res)) * res``
    (round half up), or ``trigger`` itself for an ideal encoder (``res = 0``), mm."""
    if encoder_resolution_mm <= 0:
        return float(trigger_mm)
    pulses = max(1, math.floor(trigger_mm / encoder_resolution_mm + 0.5))
    return pulses * float(encoder_resolution_mm)


def view_length_mm(scene) -> float:
    """Belt length over which an item is wholly in view: ``fov_x_max - fov_x_min - d``, mm."""
    return scene.camera_fov_x_max_mm - scene.camera_fov_x_min_mm - scene.item_diameter_mm


def vision_params(scene, dtype: Any = np.float32) -> VisionParams:
    """The :class:`VisionParams` of a (validated) scene, as 0-d arrays of ``dtype``."""
    values = (
        scene.camera_fov_x_min_mm, scene.camera_fov_x_max_mm,
        effective_trigger_mm(scene.camera_trigger_mm, scene.encoder_resolution_mm),
        scene.detect_prob, scene.detect_sigma_mm, scene.frame_latency_s, scene.filter_tol_mm,
        scene.grip_tol_mm, scene.item_diameter_mm,
    )
    return VisionParams(*(np.asarray(v, dtype=dtype) for v in values))


def frames_per_item(scene) -> int:
    """Q = floor(view_len / s) + 1 (at least 1): the most frames an item is in view in."""
    spacing = effective_trigger_mm(scene.camera_trigger_mm, scene.encoder_resolution_mm)
    return max(1, math.floor(max(view_length_mm(scene), 0.0) / spacing + 1e-9) + 1)


def vision_sizes(scene, n_items: int, track_window: int | None = None,
                 track_capacity: int | None = None, density_per_m: float | None = None) -> VisionSizes:
    """Static sizes of the front end for streams of ``n_items`` items.

    Args:
        scene: a validated scene (its camera fields, ``items_per_beat``,
            ``item_density_per_m``).
        n_items: items per stream (>= 1).
        track_window: R; default from the density (below). A larger R is exact for
            denser streams, at O(R) cost per detection.
        track_capacity: T; default ``n_items + max(items_per_beat, n_items // 10)``.
        density_per_m: items per metre of belt the window must serve (default the
            scene's ``item_density_per_m``; pass a stream's peak density, e.g. a
            clustered stream's, for a wider window).

    The window. A detection can only join a track within ``filter_tol_mm`` of it; a
    track made when its item entered the view is needed until the item's last frame,
    i.e. for about ``L = view_len + trigger spacing + 2 filter_tol`` of belt travel;
    the tracks created meanwhile are those of the items in the next L of belt, about
    ``lambda L`` at ``lambda`` items/mm. The default R is ``1.5 lambda L + 16`` rounded
    up to a multiple of 16 (margin for density fluctuations and duplicate tracks):
    128 for the paper's scene (300 items/m, 180 mm view length, 40 mm trigger, 8 mm
    tolerance), where 64 already gives no doubtful eviction on paper streams. The
    filter counts every eviction that might matter (``Tracks.window_misses``), so a
    too small R never passes silently.

    Raises:
        ValueError: ``n_items``, ``track_window``, ``track_capacity`` or
            ``density_per_m`` out of range, or more than 2^28 detection slots.
    """
    if not (isinstance(n_items, int | np.integer) and 1 <= n_items <= 10_000_000):
        raise ValueError(f"n_items must be an integer in [1, 10000000], got {n_items!r}")
    n_items = int(n_items)
    if track_capacity is None:
        track_capacity = n_items + max(int(scene.items_per_beat), n_items // 10)
    if not (isinstance(track_capacity, int | np.integer) and 1 <= track_capacity <= 10 * n_items + 1000):
        raise ValueError(f"track_capacity must be an integer in [1, {10 * n_items + 1000}], "
                         f"got {track_capacity!r}")
    if track_window is None:
        density = scene.item_density_per_m if density_per_m is None else density_per_m
        if not (isinstance(density, int | float) and 0 < density <= 1e6):
            raise ValueError(f"density_per_m must be in (0, 1e6] items/m, got {density!r}")
        spacing = effective_trigger_mm(scene.camera_trigger_mm, scene.encoder_resolution_mm)
        span = view_length_mm(scene) + spacing + 2 * scene.filter_tol_mm
        track_window = int(-(-(1.5 * density / 1000.0 * span + 16) // 16) * 16)
        track_window = max(1, min(track_window, 4096))
    if not (isinstance(track_window, int | np.integer) and 1 <= track_window <= 4096):
        raise ValueError(f"track_window must be an integer in [1, 4096], got {track_window!r}")
    q = frames_per_item(scene)
    if n_items * q > 1 << 28:
        raise ValueError(f"n_items * frames_per_item = {n_items} * {q} must be <= 2^28 (the detections of "
                         f"one stream; a coarser camera_trigger_mm or shorter streams)")
    return VisionSizes(n_items=n_items, frames_per_item=q,
                       track_window=int(track_window), track_capacity=int(track_capacity))


def _check_speed(v) -> None:
    """Eager check of a concrete belt speed (traced speeds are the caller's to check)."""
    if isinstance(v, jax.core.Tracer):
        return
    arr = np.asarray(v, dtype=np.float64)
    if not (np.all(np.isfinite(arr)) and np.all(arr > 0)):
        raise ValueError(f"belt_speed_mm_s must be > 0 (finite) for the camera, got {arr.ravel()[0]}")


# ---------------------------------------------------------------------------------
# camera
# ---------------------------------------------------------------------------------
def camera_draws(key, n: int, q: int, dtype: Any = jnp.float32):
    """The camera's random numbers for n items and Q slots: ``(u, n1, n2)``, each
    (n, Q): u uniform in [0, 1) (detected iff ``u < detect_prob``), n1 and n2
    standard normal (x and y noise). One draw per quantity, from ``split(key, 3)``:
    ``jax.random.uniform(k_det, ...)`` and ``jax.random.normal(k_x | k_y, ...)``, the
    same values computed by :mod:`deltasort_jax.engine.fastrandom` (3-4x faster on a CPU)."""
    k_det, k_x, k_y = jax.random.split(key, 3)
    return fastrandom.draws((k_det, k_x, k_y), ("uniform", "normal", "normal"), (n, q), dtype)


def camera_frames(key, x0, y0, valid, v, vp: VisionParams, sizes: VisionSizes) -> Detections:
    """Every frame of one stream, compressed to Q slots per item.

    Args:
        key: PRNG key (all randomness: :func:`camera_draws`).
        x0: (n,) items' belt coordinates (x at t = 0), mm, any order.
        y0: (n,) items' y, mm.
        valid: (n,) bool; padding items are never in view.
        v: () belt speed, mm/s, > 0 (traced; checked here when concrete).
        vp: :class:`VisionParams`.
        sizes: :class:`VisionSizes` (``n_items == n``).
    Returns:
        :class:`Detections`, (n * Q,) arrays item-major.
    """
    _check_speed(v)
    x0 = jnp.asarray(x0)
    dtype = x0.dtype if jnp.issubdtype(x0.dtype, jnp.floating) else jnp.asarray(vp.trigger_mm).dtype
    x0 = x0.astype(dtype)
    y0 = jnp.asarray(y0, dtype)
    n, q = x0.shape[0], sizes.frames_per_item
    if n != sizes.n_items:
        raise ValueError(f"x0 must have sizes.n_items = {sizes.n_items} items, got {n}")
    s = jnp.asarray(vp.trigger_mm, dtype)
    half = jnp.asarray(vp.item_diameter_mm, dtype) / 2
    v = jnp.asarray(v, dtype)
    f_first = jnp.ceil((x0 - (vp.fov_x_max_mm - half)) / s).astype(jnp.int32)  # (n,)
    f_last = jnp.floor((x0 - (vp.fov_x_min_mm + half)) / s).astype(jnp.int32)
    frame = f_first[:, None] + jnp.arange(q, dtype=jnp.int32)[None, :]  # (n, Q)
    in_view = jnp.asarray(valid, bool)[:, None] & (frame <= f_last[:, None])
    u, n1, n2 = camera_draws(key, n, q, dtype)
    detected = in_view & (u < vp.detect_prob)
    enc, t_s = _frame_clock(frame, s, v)
    sigma = jnp.asarray(vp.detect_sigma_mm, dtype)
    # the camera measures x0 - e_f + sigma n1 at t_f; the controller adds the frame's
    # encoder value e_f back: bx = x0 + sigma n1, computed so (no rounding of +- e_f)
    bx = x0[:, None] + sigma * n1
    by = y0[:, None] + sigma * n2
    nan = jnp.array(jnp.nan, dtype)
    flat = lambda a: a.reshape(n * q)  # noqa: E731
    return Detections(
        item=_item_index(n, q),
        frame=flat(frame),
        t_s=flat(t_s),
        encoder_mm=flat(enc),
        in_view=flat(in_view),
        detected=flat(detected),
        bx_mm=flat(jnp.where(detected, bx, nan)),
        by_mm=flat(jnp.where(detected, by, nan)),
        true_x0_mm=x0,
        true_y0_mm=y0,
        belt_speed_mm_s=v,
    )


def _frame_clock(frame, s, v):
    """A frame's encoder value ``e_f = f s`` and time ``e_f / v`` (the camera's, and the
    filter's fallback rebuilds them so)."""
    enc = frame.astype(s.dtype) * s
    return enc, enc / v


def _item_index(n: int, q: int):
    """(n Q,) int32 item of each detection slot (item-major)."""
    return jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], (n, q)).reshape(n * q)


def frames_dense(det: Detections, n: int) -> dict[str, np.ndarray]:
    """The issue's (frames x items) view of one stream's :class:`Detections` (host
    side, NumPy; for small cases -- its size grows with the stream's length).

    Args:
        det: one stream's detections (no batch axis).
        n: items in the stream.
    Returns:
        dict with ``frame`` (F,) int frame numbers from the first to the last frame
        with an item in view, ``encoder_mm`` (F,) and ``t_s`` (F,) of each frame, and
        (F, n) arrays ``in_view``, ``detected`` (bool), ``x_meas_mm`` (measured x in
        the camera's frame, at the frame's time), ``bx_mm``, ``by_mm`` (belt
        coordinates; NaN where not detected). F = 0 when no item is ever in view.
    """
    frame = np.asarray(det.frame)
    in_view = np.asarray(det.in_view)
    rows_f, cols = frame[in_view], np.asarray(det.item)[in_view]
    f = np.arange(rows_f.min(), rows_f.max() + 1) if in_view.any() else np.zeros(0, np.int64)
    # e_f = f s and t_f = e_f / v for every frame of the range (also those in which no
    # item is in view): s from the slots' own encoder values
    enc, fr = np.asarray(det.encoder_mm, np.float64), frame.astype(np.float64)
    s = float(np.median(enc[fr != 0] / fr[fr != 0])) if np.any(fr != 0) else 0.0
    out = {
        "frame": f,
        "encoder_mm": f * s,
        "t_s": f * s / float(np.asarray(det.belt_speed_mm_s)),
        "in_view": np.zeros((len(f), n), bool),
        "detected": np.zeros((len(f), n), bool),
        "bx_mm": np.full((len(f), n), np.nan),
        "by_mm": np.full((len(f), n), np.nan),
    }
    rows = rows_f - (f[0] if len(f) else 0)
    out["in_view"][rows, cols] = True
    out["detected"][rows, cols] = np.asarray(det.detected)[in_view]
    out["bx_mm"][rows, cols] = np.asarray(det.bx_mm)[in_view]
    out["by_mm"][rows, cols] = np.asarray(det.by_mm)[in_view]
    out["x_meas_mm"] = out["bx_mm"] - out["encoder_mm"][:, None]
    return out


# ---------------------------------------------------------------------------------
# location filter
# ---------------------------------------------------------------------------------
class _Window(NamedTuple):
    """The filter's carry: a ring buffer of the R most recent tracks (track t in slot
    t mod R), plus counters.

    Fields:
        mx: (R,) track mean x, mm (-inf in an empty slot).
        my: (R,) track mean y, mm.
        count: (R,) detections in the track (as the float dtype).
        ids: (R,) int32 track id in the slot (int32 max if empty).
        n_tracks: () int32 tracks created so far.
        misses: () int32 doubtful evictions (:attr:`Tracks.window_misses`).
    """

    mx: Any
    my: Any
    count: Any
    ids: Any
    n_tracks: Any
    misses: Any


def _filter_step(w: _Window, d, *, tol2, tol, r: int):
    """One detection ``d = (bx, by, detected, future_min_bx)``: join the nearest track
    within tolerance or start one. Returns the new window and the track id (-1 if
    not a detection)."""
    bx, by, is_det, fut = d
    d2 = (w.mx - bx) ** 2 + (w.my - by) ** 2
    dmin = jnp.min(d2)
    near_id = jnp.min(jnp.where(d2 == dmin, w.ids, _BIG_ID))  # nearest; ties -> older track
    join = is_det & (dmin <= tol2)
    new = is_det & ~join
    tid = jnp.where(join, near_id, w.n_tracks)
    slot = tid % r
    # one slot changes: read it and write it back (a dynamic index into the small
    # window, not an R-wide select per field)
    old_mx, old_my, old_c = w.mx[slot], w.my[slot], w.count[slot]
    # the evicted track (the slot's previous one) might still be needed if a later
    # detection could lie within tol of it in x
    doubtful = new & (old_mx + tol >= fut)
    c = jnp.where(join, old_c + 1, 1)
    new_mx = jnp.where(join, old_mx + (bx - old_mx) / c, bx)
    new_my = jnp.where(join, old_my + (by - old_my) / c, by)
    keep = ~is_det  # not a detection: write the slot's own values back
    out = _Window(mx=w.mx.at[slot].set(jnp.where(keep, old_mx, new_mx)),
                  my=w.my.at[slot].set(jnp.where(keep, old_my, new_my)),
                  count=w.count.at[slot].set(jnp.where(keep, old_c, c)),
                  ids=w.ids.at[slot].set(jnp.where(new, w.n_tracks, w.ids[slot])),
                  n_tracks=w.n_tracks + new.astype(jnp.int32),
                  misses=w.misses + doubtful.astype(jnp.int32))
    return out, jnp.where(is_det, tid, -1)


def _less(a, b):
    """(frame, x, index) of a < that of b, elementwise."""
    return (a[0] < b[0]) | ((a[0] == b[0]) & ((a[1] < b[1]) | ((a[1] == b[1]) & (a[2] < b[2]))))


def _transposition_round(keys):
    """One even and one odd pass of odd-even transposition sort over (frame, x, index)
    (M even). Returns the keys and whether anything moved."""
    moved = jnp.zeros((), bool)
    for start in (0, 1):
        m = keys[0].shape[0]
        stop = m - (m - start) % 2
        pairs = [k[start:stop].reshape(-1, 2) for k in keys]
        a, b = [p[:, 0] for p in pairs], [p[:, 1] for p in pairs]
        swap = _less(b, a)
        moved = moved | swap.any()
        keys = tuple(
            k.at[start:stop].set(jnp.stack([jnp.where(swap, y, x), jnp.where(swap, x, y)], axis=1).reshape(-1))
            for k, x, y in zip(keys, a, b, strict=True))
    return keys, moved


def controller_order(det: Detections, vp: VisionParams):
    """The detections in the order the controller gets them: by frame, then x in belt
    coordinates, then detection index; the other entries after them (index order).

    Exact, and cheaper than a three-key sort: one sort of single int32 keys that pack
    a coarse key (frame, x quantised within the field of view, as many bits as the
    index leaves) above the index, then odd-even transposition passes over the full
    (frame, x, index) key until nothing moves. The coarse key never contradicts the
    full one, so the passes only reorder runs of equal coarse keys (detections of one
    frame within a fraction of a mm in x): a few passes in practice; the result
    is the sorted order whatever the run lengths.

    Args:
        det: :class:`Detections` of one stream.
        vp: :class:`VisionParams`.
    Returns:
        ``(order, x)``: (n Q,) int32 detection indices in that order, and their x
        (belt coordinates; inf where not detected).
    """
    m = det.frame.shape[0]
    dtype = det.bx_mm.dtype
    is_det = det.detected
    idx = jnp.arange(m, dtype=jnp.int32)
    f_key = jnp.where(is_det, det.frame, jnp.iinfo(jnp.int32).max)
    x_key = jnp.where(is_det, det.bx_mm, jnp.inf)
    idx_bits = max(1, (m - 1).bit_length())
    c_bits = 30 - idx_bits  # coarse keys of detections < 2^c_bits; 2^c_bits: the others
    if c_bits < 1:  # no room: the plain three-key sort
        _, x_sorted, order = jax.lax.sort((f_key, x_key, idx), num_keys=3)
        return order, x_sorted
    f_rel = jnp.where(is_det, det.frame - jnp.min(f_key), 0)
    f_span = jnp.max(f_rel)
    f_bits = jnp.where(f_span > 0, 32 - jax.lax.clz(f_span), 0)
    f_used = jnp.minimum(f_bits, c_bits)
    x_bits = c_bits - f_used
    # x within the field of view, quantised to x_bits (clipped: noise beyond the pad
    # only makes longer runs for the passes)
    half = jnp.asarray(vp.item_diameter_mm, dtype) / 2
    pad = 4 * jnp.asarray(vp.detect_sigma_mm, dtype) + 1
    lo = vp.fov_x_min_mm + half - pad
    span = vp.fov_x_max_mm - vp.fov_x_min_mm + 2 * pad
    levels = jnp.left_shift(jnp.int32(1), x_bits)
    rel = jnp.where(is_det, det.bx_mm - det.encoder_mm, lo)
    xq = jnp.clip(jnp.floor((rel - lo) / span * levels.astype(dtype)), 0, levels - 1).astype(jnp.int32)
    coarse = jnp.left_shift(jnp.right_shift(f_rel, f_bits - f_used), x_bits) | xq
    coarse = jnp.where(is_det, coarse, jnp.int32(1 << c_bits))
    packed = jax.lax.sort(jnp.left_shift(coarse, idx_bits) | idx)
    order = packed & jnp.int32((1 << idx_bits) - 1)
    keys = _transposition_sort((f_key[order], x_key[order], order))
    return keys[2], keys[1]


def _transposition_sort(keys):
    """(frame, x, index) keys, each (m,), sorted by odd-even transposition passes until
    nothing moves (an odd m is padded with a last entry of maximal keys): exact for any
    input, a pass or two when the keys come nearly sorted."""
    m = keys[0].shape[0]
    if m % 2:
        keys = tuple(jnp.concatenate([k, jnp.array([jnp.inf if jnp.issubdtype(k.dtype, jnp.floating)
                                                    else jnp.iinfo(k.dtype).max], k.dtype)]) for k in keys)
    keys, _ = jax.lax.while_loop(lambda st: st[1], lambda st: _transposition_round(st[0]), (keys, jnp.ones((), bool)))
    return tuple(k[:m] for k in keys)


def _scan_assign(det: Detections, vp: VisionParams, sizes: VisionSizes, unroll: int = 1):
    """The per-detection reference path: :func:`controller_order`, then one ``lax.scan``
    with the :class:`_Window` carry over every detection slot. Returns ``(tid, n_created,
    misses)``: (n Q,) int32 track of each detection (-1 if not detected; capacity not
    applied), tracks created, doubtful evictions."""
    m = sizes.n_items * sizes.frames_per_item
    r = sizes.track_window
    dtype = det.bx_mm.dtype
    inf = jnp.array(jnp.inf, dtype)
    order, bx = controller_order(det, vp)
    by, ds = det.by_mm[order], det.detected[order]
    fut = jax.lax.cummin(jnp.where(ds, bx, inf), axis=0, reverse=True)
    fut = jnp.concatenate([fut[1:], inf[None]])  # min x of the detections after each one
    tol = jnp.asarray(vp.filter_tol_mm, dtype)
    step = lambda w, d: _filter_step(w, d, tol2=tol * tol, tol=tol, r=r)  # noqa: E731
    w, tid_sorted = jax.lax.scan(step, _empty_window(r, dtype), (bx, by, ds, fut), unroll=min(unroll, max(m, 1)))
    tid = jnp.zeros((m,), jnp.int32).at[order].set(tid_sorted, unique_indices=True)
    return tid, w.n_tracks, w.misses


def _empty_window(r: int, dtype) -> _Window:
    return _Window(mx=jnp.full((r,), -jnp.inf, dtype), my=jnp.zeros((r,), dtype), count=jnp.zeros((r,), dtype),
                   ids=jnp.full((r,), _BIG_ID, jnp.int32), n_tracks=jnp.zeros((), jnp.int32),
                   misses=jnp.zeros((), jnp.int32))


def location_filter_scan(det: Detections, vp: VisionParams, sizes: VisionSizes, unroll: int = 1) -> Tracks:
    """The location filter by the per-detection scan (:func:`_scan_assign`), i.e.
    ``location_filter(det, vp, sizes, unroll, method="scan")``: the reference the
    frame-synchronous path is tested against bit for bit.

    Args:
        det: :class:`Detections` of one stream ((n Q,) arrays).
        vp: :class:`VisionParams`.
        sizes: :class:`VisionSizes`.
        unroll: ``lax.scan`` unroll (static; 1 measured as fast as 4 or 8 on the CPU,
            and compiles faster).
    Returns:
        :class:`Tracks`.
    """
    tid, n_created, misses = _scan_assign(det, vp, sizes, unroll)
    tid = jnp.where(tid < sizes.track_capacity, tid, -1)
    return _track_table(det, tid, n_created, misses, vp, sizes)


class FilterBands(NamedTuple):
    """Static widths of the frame-synchronous filter (:func:`location_filter`).

    Fields:
        width: W (<= R: a frame's creations then take distinct slots of the window),
            detections one step takes at once: the items whose first frame in view is
            one of the frame's last Q frames (a wider block sends the stream to the
            scan).
        neighbours: P, the detections on each side (in x) a detection is compared
            with for conflicts and order; beyond them the order is certified by
            running extrema (else the detection is replayed one at a time).
        tracks: B, the tracks (by id) a detection is matched against; the others
            are certified farther than ``filter_tol_mm`` in x (else replayed).
        frames: K, frames per trip of the outer loop (an inner ``lax.scan``).
    """

    width: int
    neighbours: int
    tracks: int
    frames: int


def filter_bands(sizes: VisionSizes) -> FilterBands:
    """Default :class:`FilterBands`: W = 3 R / 4 rounded up to 16 (at least 16, at most R; a
    frame's block holds about ``lambda (view_len + s)`` items, below ``lambda L <=
    (R - 16) / 1.5``, the density R was sized for), P = 12, B = 16 (at most R)."""
    r = sizes.track_window
    return FilterBands(width=min(r, max(16, -(-3 * r // 64) * 16)), neighbours=12, tracks=min(16, r), frames=16)


def _frame_assign(det: Detections, vp: VisionParams, sizes: VisionSizes, bands: FilterBands):
    """Frame-synchronous track assignment, exactly the per-detection rule.

    Items are sorted by their first frame in view, then x (one int32 sort of n
    packed keys, not of the n Q detections); the detections of frame f are then
    those of the items in a contiguous block (first frame in f - Q + 1 .. f; at most
    W), and a ``lax.while_loop`` visits the frames with items in view, one block per
    step (K = ``bands.frames`` steps per trip, an inner ``lax.scan`` that emits the
    track ids, written into the (n Q,) result once a trip):

    * every detection of the frame is matched against the window as it was at the
      frame's start, against the B tracks (by id) from the first whose running
      maximum of x reaches ``x - tol``: the tracks beyond are certified farther than
      ``tol`` in x by a running minimum (else the detection is *conflicting*);
    * a detection is also *conflicting* if another detection of the frame lies within
      ``2 tol`` (plus a rounding margin) -- only then can one change the tracks the
      other sees (a detection reads and writes only tracks within ``tol`` of it);
      those are looked for among its P neighbours on each side, the rest certified by
      running extrema of x (else conflicting) -- or if a track within ``tol`` of it
      may be evicted during the frame (its id among the oldest ``C`` of the window,
      ``C`` a bound on the frame's creations);
    * the conflicting detections are replayed one at a time in the controller's order
      (frame, x, detection index) on the whole window, with the creations of the
      others counted into their ids and evictions (an inner ``while_loop``, usually
      of zero trips); the others are applied at once (creation ids from their rank);
    * a frame whose block is wider than W, a frame that creates more tracks than the
      bound ``C``, or a frame range that does not fit the packed sort key sets
      ``fallback``: the caller then recomputes the stream by :func:`_scan_assign`.

    Returns:
        ``(tid, n_created, misses, fallback)`` as :func:`_scan_assign`, plus () bool.
    """
    n, q, r = sizes.n_items, sizes.frames_per_item, sizes.track_window
    w_, p_, b_ = bands.width, bands.neighbours, bands.tracks
    dtype = det.bx_mm.dtype
    imax = jnp.iinfo(jnp.int32).max
    inf = jnp.array(jnp.inf, dtype)
    tol = jnp.asarray(vp.filter_tol_mm, dtype)
    tol2 = tol * tol
    frame = det.frame.reshape(n, q)
    f_first = frame[:, 0]
    n_view = jnp.sum(det.in_view.reshape(n, q), axis=1, dtype=jnp.int32)
    seen = n_view > 0  # in view in a prefix of its slots: f_first .. f_last
    f_last = f_first + n_view - 1
    # items by (first frame in view, x quantised within the trigger spacing, index),
    # unseen last: one sort of packed int32 keys
    idx = jnp.arange(n, dtype=jnp.int32)
    f_min = jnp.min(jnp.where(seen, f_first, imax))
    rel = jnp.where(seen, f_first - f_min, 0)
    idx_bits = max(1, (n - 1).bit_length())
    c_bits = 30 - idx_bits
    if c_bits >= 1:
        f_span = jnp.max(rel)
        f_bits = jnp.where(f_span > 0, 32 - jax.lax.clz(f_span), 0)
        too_long = f_bits > c_bits
        x_bits = jnp.maximum(c_bits - f_bits, 0)
        s = jnp.asarray(vp.trigger_mm, dtype)
        u = (det.true_x0_mm - (vp.fov_x_max_mm - jnp.asarray(vp.item_diameter_mm, dtype) / 2)) / s
        levels = jnp.left_shift(jnp.int32(1), x_bits)
        xq = jnp.clip(jnp.floor((u - (f_first - 1).astype(dtype)) * levels.astype(dtype)), 0, levels - 1)
        coarse = jnp.where(seen, jnp.left_shift(rel, x_bits) | xq.astype(jnp.int32), jnp.int32(1 << c_bits))
        item = jax.lax.sort(jnp.left_shift(coarse, idx_bits) | idx) & jnp.int32((1 << idx_bits) - 1)
    else:
        too_long = jnp.zeros((), bool)
        _, item = jax.lax.sort((jnp.where(seen, rel, imax), idx), num_keys=1)
    pad = lambda a, fill: jnp.concatenate([a[item], jnp.full((w_,) + a.shape[1:], fill, a.dtype)])  # noqa: E731
    ffs = pad(jnp.where(seen, f_first, imax), imax)  # (n + W,) sorted
    ffs2 = jnp.concatenate([ffs, jnp.full((2 * w_,), imax, jnp.int32)])
    fls = pad(f_last, -1)
    items = pad(idx, 0)
    detd = pad(det.detected.reshape(n, q), False)
    bxs = pad(jnp.where(det.detected, det.bx_mm, inf).reshape(n, q), inf)
    bys = pad(det.by_mm.reshape(n, q), 0)
    # suffix minima of x per slot (min x of the detections of slot k of items >= i):
    # the min x of the detections in frames after f is min_k sufmin[end(f - k), k]
    sufmin = jnp.concatenate([jax.lax.cummin(bxs, axis=0, reverse=True), jnp.full((1, q), inf)])
    scale = jnp.max(jnp.where(det.detected, jnp.maximum(jnp.abs(det.bx_mm), jnp.abs(det.by_mm)), 0))
    # rounding margins: of the distances and of the means (a few ulps of the coordinates)
    tiny = jnp.asarray(1e-30 if dtype == jnp.float64 else 1e-20, dtype)
    margin = 1e-5 * scale + tiny
    tolm = tol * (1 + 1e-4) + margin  # farther than this in x: farther than tol
    thr = 2 * tolm  # detections farther apart than this touch disjoint tracks
    thr2 = thr * thr
    lanes = jnp.arange(w_, dtype=jnp.int32)
    kk = jnp.arange(q, dtype=jnp.int32)
    offs = [d for d in range(-p_, p_ + 1) if d != 0]
    band = jnp.arange(b_, dtype=jnp.int32)

    def frame_step(c, _):
        win, f, done, fallback, start, end = c
        active = ~done & ~fallback
        # the block's bounds move forward: start by at most 2 W (the previous block and
        # the new items), end by at most W (else the block overflows)
        start = start + jnp.sum(jax.lax.dynamic_slice(ffs2, (start,), (2 * w_,)) < f - q + 1, dtype=jnp.int32)
        n_new = jnp.sum(jax.lax.dynamic_slice(ffs2, (end,), (w_ + 1,)) <= f, dtype=jnp.int32)
        end = end + n_new
        overflow = (end - start > w_) | (n_new > w_)
        b_ff = jax.lax.dynamic_slice(ffs, (start,), (w_,))
        b_fl = jax.lax.dynamic_slice(fls, (start,), (w_,))
        b_it = jax.lax.dynamic_slice(items, (start,), (w_,))
        slot = jnp.clip(f - b_ff, 0, q - 1)
        take = lambda a: jnp.take_along_axis(jax.lax.dynamic_slice(a, (start, jnp.int32(0)), (w_, q)),  # noqa: E731
                                             slot[:, None], axis=1)[:, 0]
        in_blk = active & (start + lanes < end) & (f <= b_fl)
        ok = in_blk & take(detd)
        bx = jnp.where(ok, take(bxs), inf)
        by = jnp.where(ok, take(bys), 0)
        gidx = b_it * q + slot
        ends = start + jnp.sum(b_ff[:, None] <= f - kk[None, :], axis=0, dtype=jnp.int32)  # end(f - k)
        fut_later = jnp.min(sufmin[ends, kk])  # min x of the detections of later frames
        # neighbours: lanes j + d, |d| <= P (padded); beyond them certified by running
        # extrema: all farther-left lanes lie below x - thr, all farther-right above x + thr
        padw = lambda a, fill: jnp.concatenate([jnp.full((p_,), fill, a.dtype), a,  # noqa: E731
                                                jnp.full((p_,), fill, a.dtype)])
        nb = lambda a, fill: jnp.stack([padw(a, fill)[p_ + d:p_ + d + w_] for d in offs], axis=1)  # noqa: E731
        nb_ok, nb_x, nb_y, nb_g = nb(ok, False), nb(bx, inf), nb(by, 0), nb(gidx, 0)
        x_lo = jnp.where(ok, bx, -inf)
        left_max = padw(jax.lax.cummax(x_lo), -inf)[:w_]  # max over lanes <= j - P - 1
        right_min = padw(jax.lax.cummin(bx, reverse=True), inf)[2 * p_:]  # min over lanes >= j + P + 1
        cert = (left_max < bx - thr) & (right_min > bx + thr)
        nb_before = nb_ok & ((nb_x < bx[:, None]) | ((nb_x == bx[:, None]) & (nb_g < gidx[:, None])))
        nb_after = nb_ok & ~nb_before
        fut = jnp.minimum(jnp.minimum(jnp.min(jnp.where(nb_after, nb_x, inf), axis=1), right_min), fut_later)
        pair = jnp.any(nb_ok & ((nb_x - bx[:, None]) ** 2 + (nb_y - by[:, None]) ** 2 <= thr2), axis=1)
        # the window by id (position p: id n0 - R + p), its running extrema of x
        n0 = win.n_tracks
        pos_slot = (n0 + jnp.arange(r, dtype=jnp.int32)) % r
        mx_o, my_o, ids_o = win.mx[pos_slot], win.my[pos_slot], win.ids[pos_slot]
        t_max = jax.lax.cummax(mx_o)
        t_min = jnp.concatenate([jax.lax.cummin(jnp.where(ids_o == _BIG_ID, inf, mx_o), reverse=True), inf[None]])
        a0 = jnp.sum(t_max[None, :] < (bx - tolm)[:, None], axis=1, dtype=jnp.int32)  # first reaching x - tol
        cert_t = t_min[jnp.minimum(a0 + b_, r)] > bx + tolm
        pos = a0[:, None] + band[None, :]
        in_r = pos < r
        pos = jnp.minimum(pos, r - 1)
        d2 = jnp.where(in_r, (mx_o[pos] - bx[:, None]) ** 2 + (my_o[pos] - by[:, None]) ** 2, inf)  # (W, B)
        bid = jnp.where(in_r, ids_o[pos], _BIG_ID)
        dmin = jnp.min(d2, axis=1)
        near = jnp.min(jnp.where(d2 == dmin[:, None], bid, _BIG_ID), axis=1)
        join0 = ok & (dmin <= tol2)
        ball_min_id = jnp.min(jnp.where(d2 <= tol2, bid, _BIG_ID), axis=1)
        unsure = ok & (pair | ~cert | ~cert_t)
        c_ub = jnp.sum(ok & (~join0 | unsure), dtype=jnp.int32)
        conf = unsure | (join0 & (ball_min_id < n0 - r + c_ub))
        create_nc = ok & ~conf & ~join0
        n_conf = jnp.sum(conf, dtype=jnp.int32)

        def conf_step(st):
            t, mx, my, cnt, ids, made, created, tid_c, miss, done = st
            # the next conflicting detection in the controller's order
            rest = conf & ~done
            xm = jnp.min(jnp.where(rest, bx, inf))
            j = jnp.argmin(jnp.where(rest & (bx == xm), gidx, imax))
            before = ok & ((bx < bx[j]) | ((bx == bx[j]) & (gidx < gidx[j])))
            n_before = n0 + jnp.sum(create_nc & before, dtype=jnp.int32) + made
            fut_j = jnp.minimum(jnp.min(jnp.where(ok & ~before & (lanes != j), bx, inf)), fut_later)
            dd = (mx - bx[j]) ** 2 + (my - by[j]) ** 2
            dd = jnp.where(ids < n_before - r, inf, dd)  # evicted earlier in the frame
            dm = jnp.min(dd)
            nid = jnp.min(jnp.where(dd == dm, ids, _BIG_ID))
            join = dm <= tol2
            tid_j = jnp.where(join, nid, n_before)
            sl = tid_j % r
            old_mx, old_my, old_c = mx[sl], my[sl], cnt[sl]
            cc = jnp.where(join, old_c + 1, 1)
            miss = miss + (~join & (old_mx + tol >= fut_j)).astype(jnp.int32)
            mx = mx.at[sl].set(jnp.where(join, old_mx + (bx[j] - old_mx) / cc, bx[j]))
            my = my.at[sl].set(jnp.where(join, old_my + (by[j] - old_my) / cc, by[j]))
            cnt = cnt.at[sl].set(cc)
            ids = ids.at[sl].set(jnp.where(join, ids[sl], n_before))
            return (t + 1, mx, my, cnt, ids, made + (~join).astype(jnp.int32), created.at[j].set(~join),
                    tid_c.at[j].set(tid_j), miss, done.at[j].set(True))

        s0 = (jnp.zeros((), jnp.int32), win.mx, win.my, win.count, win.ids, jnp.zeros((), jnp.int32),
              jnp.zeros((w_,), bool), jnp.full((w_,), -1, jnp.int32), jnp.zeros((), jnp.int32),
              jnp.zeros((w_,), bool))
        _, mx, my, cnt, ids, made, created_c, tid_c, miss, _ = jax.lax.while_loop(
            lambda st: st[0] < n_conf, conf_step, s0)
        # the others at once: creation ids from their rank (certified: the lanes beyond
        # the neighbours are all before or all after), joins from the frame-start window
        creates = create_nc | created_c
        far_left = jnp.concatenate([jnp.zeros((p_ + 1,), jnp.int32),  # creations in lanes <= j - P - 1
                                    jnp.cumsum(creates, dtype=jnp.int32)])[:w_]
        new_id = n0 + far_left + jnp.sum(nb_before & nb(creates, False), axis=1, dtype=jnp.int32)
        join_nc = ok & ~conf & join0
        tid_nc = jnp.where(join_nc, near, new_id)
        sl = tid_nc % r
        old_mx, old_my, old_c = mx[sl], my[sl], cnt[sl]
        miss = miss + jnp.sum(create_nc & (old_mx + tol >= fut), dtype=jnp.int32)
        cc = jnp.where(join_nc, old_c + 1, 1)
        tgt = jnp.where(join_nc | create_nc, sl, r)  # r: dropped
        mx = mx.at[tgt].set(jnp.where(join_nc, old_mx + (bx - old_mx) / cc, bx), mode="drop", unique_indices=True)
        my = my.at[tgt].set(jnp.where(join_nc, old_my + (by - old_my) / cc, by), mode="drop", unique_indices=True)
        cnt = cnt.at[tgt].set(cc, mode="drop", unique_indices=True)
        ids = ids.at[jnp.where(create_nc, sl, r)].set(new_id, mode="drop", unique_indices=True)
        made_all = made + jnp.sum(create_nc, dtype=jnp.int32)
        tid_f = jnp.where(conf, tid_c, tid_nc)
        fallback = fallback | (active & overflow) | (made_all > c_ub)
        win = _Window(mx=mx, my=my, count=cnt, ids=ids, n_tracks=n0 + made_all, misses=win.misses + miss)
        still = jnp.any(in_blk & (b_fl > f))
        f_next = jnp.where(active, jnp.where(still, f + 1, ffs[end]), f)
        done = done | (active & (f_next == imax))
        return (win, f_next, done, fallback, start, end), (jnp.where(ok, gidx, n * q), tid_f)

    # K frames per trip of the outer loop (an inner scan that emits the track ids; a
    # finished stream's steps change nothing): the (n Q,) ids are written once a trip
    def trip(c):
        state, tid_all = c
        state, (where_, tids) = jax.lax.scan(frame_step, state, None, length=bands.frames)
        return state, tid_all.at[where_.reshape(-1)].set(tids.reshape(-1), mode="drop", unique_indices=True)

    c0 = ((_empty_window(r, dtype), f_min, f_min == imax, too_long, jnp.zeros((), jnp.int32),
           jnp.zeros((), jnp.int32)), jnp.full((n * q,), -1, jnp.int32))
    (win, _, _, fallback, _, _), tid = jax.lax.while_loop(lambda c: ~c[0][2] & ~c[0][3], trip, c0)
    return tid, win.n_tracks, win.misses, fallback


_CLUSTER_NEIGHBOURS = 16


def _coarse_order(key, valid):
    """An order of ``key`` (n,) by its value quantised to the bits that the index leaves
    in one int32 (ties by index, invalid entries last): sorted up to entries within a
    quantum. One sort of single int32 keys, far cheaper on a CPU than a sort of
    (float, index) pairs. :func:`_cluster_assign`'s separation test needs no more (any
    order is correct for it; a sorted one lets it pass); :func:`sorted_order` makes it
    exact."""
    n = key.shape[0]
    idx = jnp.arange(n, dtype=jnp.int32)
    idx_bits = max(1, (n - 1).bit_length())
    c_bits = 30 - idx_bits
    if c_bits < 2:
        return jax.lax.sort((jnp.where(valid, key, jnp.inf), idx), num_keys=1)[1]
    lo = jnp.min(jnp.where(valid, key, jnp.inf))
    hi = jnp.max(jnp.where(valid, key, -jnp.inf))
    top = float((1 << c_bits) - 2)  # levels 0 .. top for valid entries, top + 1 for the others
    span = jnp.where(hi > lo, hi - lo, 1)
    cq = jnp.clip(jnp.floor((key - lo) / span * top), 0, top).astype(jnp.int32)
    cq = jnp.where(valid, cq, jnp.int32(top + 1))
    return jax.lax.sort(jnp.left_shift(cq, idx_bits) | idx) & jnp.int32((1 << idx_bits) - 1)


def sorted_order(key, valid):
    """The stable argsort of ``key`` (n,) with the invalid entries last (in index
    order): exactly ``argsort(where(valid, key, inf), stable=True)``, computed as
    :func:`_coarse_order` followed by odd-even transposition passes over (key, index)
    until nothing moves (the coarse order is wrong only within runs of equal quantised
    keys, so a pass or two in practice; exact for any input)."""
    n = key.shape[0]
    if n < 2:
        return jnp.arange(n, dtype=jnp.int32)
    order = _coarse_order(key, valid)
    return _transposition_sort((jnp.zeros((n,), jnp.int32), jnp.where(valid, key, jnp.inf)[order], order))[2]


def _cluster_assign(det: Detections, vp: VisionParams, sizes: VisionSizes, neighbours: int = _CLUSTER_NEIGHBOURS):
    """Certified per-item track assignment: each item's detections are one track, when
    that is provably what the per-detection scan (:func:`_scan_assign`) gives.

    The detections of item i lie in its box (the bounding box of its detected
    positions); a track's mean is a convex combination of its detections. Two facts
    make the scan's result known without running it:

    * if every item's box has a diagonal <= ``filter_tol_mm`` (less a rounding margin),
      every detection of an item is within tolerance of any mean of its earlier
      detections: it joins its item's track, if one exists;
    * if every two items' boxes are farther apart than ``filter_tol_mm`` (plus the
      margin), no detection is within tolerance of another item's track: a detection
      that is its item's first (in the controller's order) starts a track.

    So track ids are the items' ranks by their first detection's (frame, x, detection
    index) (one sort of n keys, not of the n Q detections). The scan matches against
    a ring buffer of the R most recent tracks; its result is the same provided no
    eviction is *doubtful* in its sense (the evicted track's mean plus the tolerance
    reaches the least x of the later detections): certified here from the evicted
    item's box, the creating detection's x and a lower bound on the x of every
    detection in later frames (an item in view in frame f lies at ``x0 >= f s +
    fov_x_min + d/2``, plus the least noise offset drawn). The boxes' pairwise test
    sorts them by their low x and compares each with the ``neighbours`` before it;
    the ones before those are certified by a running maximum of their high x.

    The camera's truth (``det.item``, ``true_x0_mm``) is used only for the candidate
    grouping and the noise bound: every certified result is the scan's, bit for bit.

    Returns:
        ``(tid, n_created, misses, fallback, order)`` as :func:`_frame_assign`
        (``fallback`` True where a condition fails: then the caller runs the scan),
        plus ``order`` (n,) int32, the items by creation (track t is item ``order[t]``;
        items without a detection last).
    """
    n, q, r = sizes.n_items, sizes.frames_per_item, sizes.track_window
    dtype = det.bx_mm.dtype
    inf = jnp.array(jnp.inf, dtype)
    dmask = det.detected.reshape(n, q)
    bx, by = det.bx_mm.reshape(n, q), det.by_mm.reshape(n, q)
    has = jnp.any(dmask, axis=1)
    xlo = jnp.min(jnp.where(dmask, bx, inf), axis=1)
    xhi = jnp.max(jnp.where(dmask, bx, -inf), axis=1)
    ylo = jnp.min(jnp.where(dmask, by, inf), axis=1)
    yhi = jnp.max(jnp.where(dmask, by, -inf), axis=1)
    tol = jnp.asarray(vp.filter_tol_mm, dtype)
    # rounding margins as in _frame_assign (a few ulps of the coordinates)
    # (from the n boxes and the frames' encoder values, not another pass over the n Q slots)
    s = jnp.asarray(vp.trigger_mm, dtype)
    f0 = det.frame.reshape(n, q)[:, 0]  # an item's slots are the frames f0 .. f0 + Q - 1
    enc_max = jnp.maximum(jnp.abs(f0), jnp.abs(f0 + (q - 1))).astype(dtype) * s
    scale = jnp.max(jnp.where(has, jnp.maximum(jnp.maximum(jnp.abs(xlo), jnp.abs(xhi)),
                                               jnp.maximum(jnp.maximum(jnp.abs(ylo), jnp.abs(yhi)), enc_max)), 0))
    tiny = jnp.asarray(1e-30 if dtype == jnp.float64 else 1e-20, dtype)
    margin = 1e-5 * scale + tiny
    tol_out = tol * (1 + 1e-4) + margin
    tol_in = tol * (1 - 1e-4) - margin
    small = ~has | ((tol_in > 0) & ((xhi - xlo) ** 2 + (yhi - ylo) ** 2 <= tol_in * tol_in))
    # pairwise separation of the boxes, sorted by low x (items without detections last)
    idx = jnp.arange(n, dtype=jnp.int32)
    srt = _coarse_order(jnp.where(has, xlo, inf), has)
    sxlo, sxhi, sylo, syhi, shas = xlo[srt], xhi[srt], ylo[srt], yhi[srt], has[srt]
    p = neighbours
    before = lambda a, fill, d: jnp.concatenate([jnp.full((d,), fill, a.dtype), a[:n - d]])  # noqa: E731
    apart = jnp.ones((n,), bool)
    for d in range(1, min(p, n - 1) + 1):  # the box d places before, whose low x is <= mine
        gx = jnp.maximum(sxlo - before(sxhi, -inf, d), 0)
        gy = jnp.maximum(jnp.maximum(before(sylo, inf, d) - syhi, sylo - before(syhi, -inf, d)), 0)
        apart = apart & (~before(shas, False, d) | (gx * gx + gy * gy > tol_out * tol_out))
    if n > p + 1:
        far = before(jax.lax.cummax(jnp.where(shas, sxhi, -inf)), -inf, p + 1)  # max high x over places <= j - p - 1
        apart = apart & (far < sxlo - tol_out)
    apart = apart | ~shas
    # creation order: each item's first detection by (frame, x, detection index)
    first = jnp.argmax(dmask, axis=1).astype(jnp.int32)
    f1 = f0 + first
    x1 = jnp.take_along_axis(bx, first[:, None], axis=1)[:, 0]
    # (the scan breaks ties by detection index i Q + first, increasing in i as the item index)
    firsts = det._replace(frame=f1, encoder_mm=f1.astype(dtype) * s, detected=has,
                          bx_mm=jnp.where(has, x1, jnp.nan))
    order, _ = controller_order(firsts, vp)
    rank = jnp.zeros((n,), jnp.int32).at[order].set(idx, unique_indices=True)
    n_created = jnp.sum(has, dtype=jnp.int32)
    # evictions: creating track t (>= R) evicts track t - R; not doubtful when its box's
    # high x plus the tolerance stays below the creating detection's x and below every
    # detection of the later frames
    half = jnp.asarray(vp.item_diameter_mm, dtype) / 2
    noise_lo = jnp.min(jnp.where(has, xlo - det.true_x0_mm, inf))  # = min over detections of bx - x0
    ox1, of1, oxhi = x1[order], f1[order], xhi[order]
    later_lo = (of1 + 1).astype(dtype) * s + (vp.fov_x_min_mm + half) + noise_lo - margin
    evicted_hi = jnp.concatenate([jnp.full((r,), -inf, dtype), oxhi[:n - r]]) if n > r else jnp.full((n,), -inf, dtype)
    t_ok = (jnp.arange(n) >= n_created) | (evicted_hi + tol_out < jnp.minimum(ox1, later_lo))
    certified = jnp.all(small) & jnp.all(apart) & jnp.all(t_ok)
    tid = jnp.where(dmask, rank[:, None], -1).reshape(n * q)
    return tid, n_created, jnp.zeros((), jnp.int32), ~certified, order


FILTER_METHODS = ("cluster", "scan", "frames")


def location_filter(det: Detections, vp: VisionParams, sizes: VisionSizes, unroll: int = 1,
                    method: str = "cluster", bands: FilterBands | None = None) -> Tracks:
    """Merge one stream's detections into tracks (module docstring for the rule).

    Three exact paths give the same :class:`Tracks` bit for bit (tested):
    ``"cluster"`` (the default: :func:`_cluster_assign`, each item's detections one
    track where the rule provably gives that -- boxes of an item's detections smaller
    than the tolerance and farther than it from each other, no doubtful eviction --
    in O(n Q) work and one sort of the n items; a stream where that is not certified,
    e.g. one with items closer than the tolerance, is recomputed by the scan),
    ``"scan"`` (:func:`_scan_assign`: one step per detection) and ``"frames"``
    (:func:`_frame_assign`: one step per frame with items in view, ~50 times fewer
    sequential steps, each about as wide as the frame's detections times the bands;
    it falls back to the scan for a stream whose frames are wider than
    ``bands.width`` or whose window is too small for a frame's creations; on a CPU,
    where a step costs its width, slower than the scan). Segment
    reductions over the track ids give the per-track results (means as sum / count
    of the detections, about a member).

    Args:
        det: :class:`Detections` of one stream ((n Q,) arrays), as :func:`camera_frames`
            makes them (item-major, ``encoder_mm = frame * trigger_mm``, ``t_s =
            encoder_mm / v``: the fallback rebuilds these from ``frame``).
        vp: :class:`VisionParams`.
        sizes: :class:`VisionSizes`.
        unroll: ``lax.scan`` unroll of the scan (static; also the fallback's).
        method: one of :data:`FILTER_METHODS` (static).
        bands: :class:`FilterBands` of the ``"frames"`` path (static; default
            :func:`filter_bands`).
    Returns:
        :class:`Tracks`.
    Raises:
        ValueError: an unknown ``method`` or bad ``bands``.
    """
    if method not in FILTER_METHODS:
        raise ValueError(f"method must be one of {FILTER_METHODS}, got {method!r}")
    cap = sizes.track_capacity
    if method == "scan":
        tid, n_created, misses = _scan_assign(det, vp, sizes, unroll)
        return _track_table(det, jnp.where(tid < cap, tid, -1), n_created, misses, vp, sizes)
    if method == "frames":
        bands = filter_bands(sizes) if bands is None else bands
        if not (isinstance(bands, FilterBands) and all(isinstance(b, int) and b >= 1 for b in bands)
                and max(bands.tracks, bands.width) <= sizes.track_window):
            raise ValueError(f"bands must be FilterBands of integers >= 1 (width and tracks <= track_window = "
                             f"{sizes.track_window}), got {bands!r}")
        tid, n_created, misses, fallback = _frame_assign(det, vp, sizes, bands)
        tracks = _track_table(det, jnp.where(tid < cap, tid, -1), n_created, misses, vp, sizes)
    else:
        tid, n_created, misses, fallback, order = _cluster_assign(det, vp, sizes)
        tracks = _item_track_table(det, jnp.where(tid < cap, tid, -1), order, n_created, vp, sizes)

    core = (det.frame, det.detected, det.bx_mm, det.by_mm, det.true_x0_mm, det.true_y0_mm, det.belt_speed_mm_s)
    return _scan_fallback(sizes, unroll)(fallback, fallback, tracks, core, vp)


def _scan_tracks(core, vp: VisionParams, sizes: VisionSizes, unroll: int) -> Tracks:
    """The scan's tracks from the detections' core fields (:func:`location_filter`'s
    fallback; the frame times, encoder values and items are rebuilt as
    :func:`camera_frames` computes them, so that they need not be kept for it)."""
    frame, detected, bx, by, x0, y0, v = core
    n, q = sizes.n_items, sizes.frames_per_item
    enc, t_s = _frame_clock(frame, jnp.asarray(vp.trigger_mm, bx.dtype), v)
    det = Detections(item=_item_index(n, q), frame=frame, t_s=t_s, encoder_mm=enc, in_view=detected, detected=detected,
                     bx_mm=bx, by_mm=by, true_x0_mm=x0, true_y0_mm=y0, belt_speed_mm_s=v)
    tid, n_created, misses = _scan_assign(det, vp, sizes, unroll)
    return _track_table(det, jnp.where(tid < sizes.track_capacity, tid, -1), n_created, misses, vp, sizes)


@functools.cache
def _scan_fallback(sizes: VisionSizes, unroll: int):
    """``fn(any_fallback, fallback, tracks, core, vp) -> Tracks``: ``tracks``, with the
    scan's tracks (:func:`_scan_tracks` of ``core``) where ``fallback``; the scan runs
    only if ``any_fallback``.

    Under ``vmap`` (of any depth) the rule reduces ``any_fallback`` over the batch, so
    the scan runs in a real conditional, for the whole batch at once, only if some
    stream needs it -- a batch of certified streams never pays for it. (A
    ``lax.cond`` under ``vmap`` becomes a select that runs both branches; a
    ``while_loop`` of zero or one trips, the form before, let XLA hoist the scan's sort
    out of the loop unless its inputs went through the carry, whose copies then cost a
    few ms per 50 streams.) The arguments may carry
    any number of leading batch axes, the same for all (``fallback``'s shape)."""

    @jax.custom_batching.custom_vmap
    def fn(any_fallback, fallback, tracks, core, vp):
        lead = jnp.shape(fallback)
        b = math.prod(lead)

        def redo():
            flat = jax.tree.map(lambda a: jnp.reshape(a, (b,) + jnp.shape(a)[len(lead):]), (core, vp, fallback, tracks))
            d, p, fb, tr = flat
            new = jax.vmap(lambda d, p: _scan_tracks(d, p, sizes, unroll))(d, p)
            out = jax.tree.map(lambda x, y: jnp.where(jnp.reshape(fb, (b,) + (1,) * (x.ndim - 1)), x, y), new, tr)
            return jax.tree.map(lambda a: jnp.reshape(a, lead + jnp.shape(a)[1:]), out)

        return jax.lax.cond(jnp.any(any_fallback), redo, lambda: tracks)

    @fn.def_vmap
    def rule(axis_size, in_batched, any_fallback, fallback, tracks, core, vp):
        args = (any_fallback, fallback, tracks, core, vp)
        args = jax.tree.map(lambda a, batched: a if batched else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)),
                            args, tuple(in_batched))
        out = fn(jnp.any(args[0]), *args[1:])
        return out, jax.tree.map(lambda _: True, out)

    return fn


def _track_table(det: Detections, tid, n_created, misses, vp: VisionParams, sizes: VisionSizes) -> Tracks:
    """Per-track results from the detections' track ids: seven segment reductions
    over the (n Q,) detections (x and y each in its own: a summation order of its own)."""
    n, q, cap = sizes.n_items, sizes.frames_per_item, sizes.track_capacity
    dtype = det.bx_mm.dtype
    seg = jnp.where(tid >= 0, tid, cap)  # cap: dropped by the segment ops
    used = tid >= 0
    count = jax.ops.segment_sum(used.astype(jnp.int32), seg, num_segments=cap)
    n_tracks = jnp.minimum(n_created, cap).astype(jnp.int32)
    valid = jnp.arange(cap) < n_tracks
    nan = jnp.array(jnp.nan, dtype)
    cnt_f = count.astype(dtype)
    # means about a member (its least value): exact when all are equal (perfect
    # sensing), and small deviations keep float32 sums precise at large belt coordinates
    safe_seg = jnp.clip(seg, 0, cap - 1)

    def mean(a):
        ref = jax.ops.segment_min(jnp.where(used, a, jnp.inf), seg, num_segments=cap)
        dev = jax.ops.segment_sum(jnp.where(used, a - ref[safe_seg], 0), seg, num_segments=cap)
        return jnp.where(valid, ref + dev / cnt_f, nan)

    x0, y0 = mean(det.bx_mm), mean(det.by_mm)
    t_last = jax.ops.segment_max(jnp.where(used, det.t_s, -jnp.inf), seg, num_segments=cap)
    t_last = jnp.where(valid, t_last, nan)
    # item_of: each detection's item has `same` detections in its track (an item's
    # detections all sit in its own row of Q); the track keeps the largest count,
    # ties -> the lowest item, via one segment max of count * (n + 1) + (n - item);
    # mixed: its item_of holds fewer than all of its detections
    rows = tid.reshape(n, q)
    same = jnp.sum((rows[:, :, None] == rows[:, None, :]) & (rows[:, None, :] >= 0), axis=-1).reshape(n * q)
    key = same * (n + 1) + (n - det.item)
    best = jax.ops.segment_max(jnp.where(used, key, -1), seg, num_segments=cap)
    item_of = jnp.where(valid, n - best % (n + 1), -1).astype(jnp.int32)
    mixed = valid & (best // (n + 1) < count)
    return _tracks(det, tid, n_created, misses, valid, x0, y0, count, item_of, mixed, t_last, vp, sizes)


def _tracks(det: Detections, tid, n_created, misses, valid, x0, y0, count, item_of, mixed, t_last,
            vp: VisionParams, sizes: VisionSizes) -> Tracks:
    """:class:`Tracks` from the per-track reductions (both track tables): the hand-off
    time and the grip test."""
    n, cap = sizes.n_items, sizes.track_capacity
    dtype = det.bx_mm.dtype
    nan = jnp.array(jnp.nan, dtype)
    v = det.belt_speed_mm_s
    half = jnp.asarray(vp.item_diameter_mm, dtype) / 2
    t_handoff = jnp.maximum((x0 - (vp.fov_x_min_mm + half)) / v, t_last) + vp.frame_latency_s
    safe = jnp.clip(item_of, 0, n - 1)
    err2 = (det.true_x0_mm[safe] - x0) ** 2 + (det.true_y0_mm[safe] - y0) ** 2
    grip_ok = valid & (err2 <= jnp.asarray(vp.grip_tol_mm, dtype) ** 2)
    return Tracks(
        det_track=tid.astype(jnp.int32), n_tracks=jnp.minimum(n_created, cap).astype(jnp.int32),
        overflow_tracks=jnp.maximum(n_created - cap, 0).astype(jnp.int32),
        window_misses=misses.astype(jnp.int32), valid=valid, x0_mm=x0, y0_mm=y0,
        count=count.astype(jnp.int32), item_of=item_of, mixed=mixed, t_last_s=t_last,
        t_handoff_s=jnp.where(valid, t_handoff, nan), grip_ok=grip_ok,
    )


def _item_track_table(det: Detections, tid, order, n_created, vp: VisionParams, sizes: VisionSizes) -> Tracks:
    """:func:`_track_table` where each track is one item's detections (the certified
    path of :func:`_cluster_assign`; track t is item ``order[t]``): the same values
    from dense (n, Q) reductions over each item's row and one gather of n, instead of
    segment reductions (the mean's deviations summed in the detections' order, as
    the segment sum adds them; adding the zeros of undetected slots to a sum of
    non-negative deviations changes no bit)."""
    n, q, cap = sizes.n_items, sizes.frames_per_item, sizes.track_capacity
    dtype = det.bx_mm.dtype
    nan = jnp.array(jnp.nan, dtype)
    dmask = det.detected.reshape(n, q)
    n_tracks = jnp.minimum(n_created, cap).astype(jnp.int32)
    valid = jnp.arange(cap) < n_tracks
    # track t <- item order[t] (tracks beyond the items: none, padding)
    sel = order[:cap] if cap <= n else jnp.concatenate([order, jnp.zeros((cap - n,), order.dtype)])
    cnt = jnp.sum(dmask, axis=1, dtype=jnp.int32)[sel]
    cnt_f = cnt.astype(dtype)

    def mean(a):
        a = a.reshape(n, q)
        ref = jnp.min(jnp.where(dmask, a, jnp.inf), axis=1)
        dev = jnp.zeros((n,), dtype)
        for k in range(q):
            dev = dev + jnp.where(dmask[:, k], a[:, k] - ref, 0)
        return jnp.where(valid, ref[sel] + dev[sel] / cnt_f, nan)

    x0, y0 = mean(det.bx_mm), mean(det.by_mm)
    t_last = jnp.where(valid, jnp.max(jnp.where(dmask, det.t_s.reshape(n, q), -jnp.inf), axis=1)[sel], nan)
    item_of = jnp.where(valid, sel, -1).astype(jnp.int32)
    return _tracks(det, tid, n_created, jnp.zeros((), jnp.int32), valid, x0, y0, jnp.where(valid, cnt, 0),
                   item_of, jnp.zeros((cap,), bool), t_last, vp, sizes)


# ---------------------------------------------------------------------------------
# metrics against the truth
# ---------------------------------------------------------------------------------
def item_tracks(x0, valid, det: Detections, tracks: Tracks):
    """Per item: how many tracks name it (``item_of``) and how many detections it has.

    Args:
        x0: (n,) items' belt coordinates (only its length is used).
        valid: (n,) bool.
        det, tracks: the stream's :class:`Detections` and :class:`Tracks`.
    Returns:
        ``(tracks_per_item, detections_per_item)``, each (n,) int32 (0 for padding).
    """
    n = x0.shape[0]
    named = jax.ops.segment_sum(tracks.valid.astype(jnp.int32), jnp.where(tracks.valid, tracks.item_of, n),
                                num_segments=n)
    dets = jnp.sum(det.detected.reshape(n, -1), axis=1).astype(jnp.int32)
    valid = jnp.asarray(valid, bool)
    return jnp.where(valid, named, 0).astype(jnp.int32), jnp.where(valid, dets, 0)


METRIC_NAMES = ("items", "frames", "detections", "tracks", "duplicate_tracks", "merged_items",
                "undetected_items", "position_error_mm_mean", "position_error_mm_p99", "overflow_tracks")


def filter_metrics(x0, y0, valid, det: Detections, tracks: Tracks) -> dict[str, Any]:
    """The filter measured against the truth, one stream (names :data:`METRIC_NAMES`).

    Returns:
        dict of () arrays: ``items`` (valid items), ``frames`` (frames from the first
        to the last in which any valid item is in view, 0 if none), ``detections``,
        ``tracks``, ``duplicate_tracks`` (sum over items of max(0, tracks naming it -
        1)), ``merged_items`` (items with a detection that no track names),
        ``undetected_items`` (valid items without a detection),
        ``position_error_mm_mean`` and ``position_error_mm_p99`` (over valid tracks:
        distance from the track's position to its item's true position, mm; NaN
        without tracks), ``overflow_tracks``.
    """
    x0 = jnp.asarray(x0)
    valid = jnp.asarray(valid, bool)
    named, dets = item_tracks(x0, valid, det, tracks)
    n = x0.shape[0]
    view = det.in_view & jnp.repeat(valid, det.frame.shape[0] // n)
    f_hi = jnp.max(jnp.where(view, det.frame, jnp.iinfo(jnp.int32).min))
    f_lo = jnp.min(jnp.where(view, det.frame, jnp.iinfo(jnp.int32).max))
    frames = jnp.where(view.any(), f_hi - f_lo + 1, 0)
    safe = jnp.clip(tracks.item_of, 0, n - 1)
    err = jnp.hypot(jnp.asarray(y0, tracks.x0_mm.dtype)[safe] - tracks.y0_mm,
                    x0.astype(tracks.x0_mm.dtype)[safe] - tracks.x0_mm)
    err = jnp.where(tracks.valid, err, jnp.nan)
    has = tracks.n_tracks > 0
    return {
        "items": jnp.sum(valid).astype(jnp.int32),
        "frames": frames.astype(jnp.int32),
        "detections": jnp.sum(det.detected).astype(jnp.int32),
        "tracks": tracks.n_tracks,
        "duplicate_tracks": jnp.sum(jnp.maximum(named - 1, 0)).astype(jnp.int32),
        "merged_items": jnp.sum(valid & (dets > 0) & (named == 0)).astype(jnp.int32),
        "undetected_items": jnp.sum(valid & (dets == 0)).astype(jnp.int32),
        "position_error_mm_mean": jnp.where(has, jnp.nanmean(err), jnp.nan),
        "position_error_mm_p99": jnp.where(has, jnp.nanpercentile(err, 99.0), jnp.nan),
        "overflow_tracks": tracks.overflow_tracks,
    }
