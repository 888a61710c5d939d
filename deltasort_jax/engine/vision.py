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
(0 = certified exact; see :func:`vision_sizes` for how R is chosen).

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

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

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
            the filter uses them only to score tracks, ``item_of`` and ``grip_ok``).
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
    standard normal (x and y noise). One draw per quantity, from ``split(key, 3)``."""
    k_det, k_x, k_y = jax.random.split(key, 3)
    return (jax.random.uniform(k_det, (n, q), dtype),
            jax.random.normal(k_x, (n, q), dtype),
            jax.random.normal(k_y, (n, q), dtype))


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
    enc = frame.astype(dtype) * s
    sigma = jnp.asarray(vp.detect_sigma_mm, dtype)
    # the camera measures x0 - e_f + sigma n1 at t_f; the controller adds the frame's
    # encoder value e_f back: bx = x0 + sigma n1, computed so (no rounding of +- e_f)
    bx = x0[:, None] + sigma * n1
    by = y0[:, None] + sigma * n2
    nan = jnp.array(jnp.nan, dtype)
    flat = lambda a: a.reshape(n * q)  # noqa: E731
    return Detections(
        item=flat(jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[:, None], (n, q))),
        frame=flat(frame),
        t_s=flat(enc / v),
        encoder_mm=flat(enc),
        in_view=flat(in_view),
        detected=flat(detected),
        bx_mm=flat(jnp.where(detected, bx, nan)),
        by_mm=flat(jnp.where(detected, by, nan)),
        true_x0_mm=x0,
        true_y0_mm=y0,
        belt_speed_mm_s=v,
    )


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
    keys = (f_key[order], x_key[order], order)
    if m % 2:
        keys = tuple(jnp.concatenate([k, jnp.array([jnp.iinfo(k.dtype).max if k.dtype != dtype else jnp.inf],
                                                   k.dtype)]) for k in keys)

    def body(state):
        keys, _ = state
        return _transposition_round(keys)

    keys, _ = jax.lax.while_loop(lambda st: st[1], body, (keys, jnp.ones((), bool)))
    return keys[2][:m], keys[1][:m]


def location_filter(det: Detections, vp: VisionParams, sizes: VisionSizes, unroll: int = 1) -> Tracks:
    """Merge one stream's detections into tracks (module docstring for the rule).

    :func:`controller_order` puts the detections in the controller's order (frame,
    then x in belt coordinates, then detection index), one ``lax.scan`` over them with the
    :class:`_Window` carry assigns tracks, and segment reductions over the track ids
    give the per-track results (means as sum / count of the detections, about a member).

    Args:
        det: :class:`Detections` of one stream ((n Q,) arrays).
        vp: :class:`VisionParams`.
        sizes: :class:`VisionSizes`.
        unroll: ``lax.scan`` unroll (static; 1 measured as fast as 4 or 8 on the CPU,
            and compiles faster).
    Returns:
        :class:`Tracks`.
    """
    n, q, r, cap = sizes.n_items, sizes.frames_per_item, sizes.track_window, sizes.track_capacity
    m = n * q
    dtype = det.bx_mm.dtype
    inf = jnp.array(jnp.inf, dtype)
    is_det = det.detected
    order, bx = controller_order(det, vp)
    by, ds = det.by_mm[order], is_det[order]
    fut = jax.lax.cummin(jnp.where(ds, bx, inf), axis=0, reverse=True)
    fut = jnp.concatenate([fut[1:], inf[None]])  # min x of the detections after each one
    tol = jnp.asarray(vp.filter_tol_mm, dtype)
    w0 = _Window(mx=jnp.full((r,), -jnp.inf, dtype), my=jnp.zeros((r,), dtype), count=jnp.zeros((r,), dtype),
                 ids=jnp.full((r,), _BIG_ID, jnp.int32), n_tracks=jnp.zeros((), jnp.int32),
                 misses=jnp.zeros((), jnp.int32))
    step = lambda w, d: _filter_step(w, d, tol2=tol * tol, tol=tol, r=r)  # noqa: E731
    w, tid_sorted = jax.lax.scan(step, w0, (bx, by, ds, fut), unroll=min(unroll, max(m, 1)))
    tid = jnp.zeros((m,), jnp.int32).at[order].set(tid_sorted, unique_indices=True)
    tid = jnp.where(tid < cap, tid, -1)
    return _track_table(det, tid, w.n_tracks, w.misses, vp, sizes)


def _track_table(det: Detections, tid, n_created, misses, vp: VisionParams, sizes: VisionSizes) -> Tracks:
    """Per-track results from the detections' track ids (segment reductions)."""
    n, q, cap = sizes.n_items, sizes.frames_per_item, sizes.track_capacity
    dtype = det.bx_mm.dtype
    seg = jnp.where(tid >= 0, tid, cap)  # cap: dropped by the segment ops
    used = tid >= 0
    ssum = lambda a: jax.ops.segment_sum(jnp.where(used, a, 0), seg, num_segments=cap)  # noqa: E731
    count = ssum(jnp.ones_like(tid))
    n_tracks = jnp.minimum(n_created, cap).astype(jnp.int32)
    valid = jnp.arange(cap) < n_tracks
    nan = jnp.array(jnp.nan, dtype)
    cnt_f = count.astype(dtype)

    def mean(a):
        # about a member (its least value): exact when all are equal (perfect sensing),
        # and small deviations keep float32 sums precise at large belt coordinates
        ref = jax.ops.segment_min(jnp.where(used, a, jnp.inf), seg, num_segments=cap)
        dev = ssum(a - ref[jnp.clip(seg, 0, cap - 1)])
        return jnp.where(valid, ref + dev / cnt_f, nan)

    x0, y0 = mean(det.bx_mm), mean(det.by_mm)
    t_last = jax.ops.segment_max(jnp.where(used, det.t_s, -jnp.inf), seg, num_segments=cap)
    t_last = jnp.where(valid, t_last, nan)
    # item_of: each detection's item has `same` detections in its track (an item's
    # detections all sit in its own row of Q); the track keeps the largest count,
    # ties -> the lowest item, via one segment max of count * (n + 1) + (n - item)
    rows = tid.reshape(n, q)
    same = jnp.sum((rows[:, :, None] == rows[:, None, :]) & (rows[:, None, :] >= 0), axis=-1).reshape(n * q)
    key = same * (n + 1) + (n - det.item)
    best = jax.ops.segment_max(jnp.where(used, key, -1), seg, num_segments=cap)
    item_of = jnp.where(valid, n - best % (n + 1), -1).astype(jnp.int32)
    lo = jax.ops.segment_min(jnp.where(used, det.item, n), seg, num_segments=cap)
    hi = jax.ops.segment_max(jnp.where(used, det.item, -1), seg, num_segments=cap)
    mixed = valid & (lo != hi)
    v = det.belt_speed_mm_s
    half = jnp.asarray(vp.item_diameter_mm, dtype) / 2
    t_handoff = jnp.maximum((x0 - (vp.fov_x_min_mm + half)) / v, t_last) + vp.frame_latency_s
    safe = jnp.clip(item_of, 0, n - 1)
    err2 = (det.true_x0_mm[safe] - x0) ** 2 + (det.true_y0_mm[safe] - y0) ** 2
    grip_ok = valid & (err2 <= jnp.asarray(vp.grip_tol_mm, dtype) ** 2)
    return Tracks(
        det_track=tid.astype(jnp.int32), n_tracks=n_tracks,
        overflow_tracks=jnp.maximum(n_created - cap, 0).astype(jnp.int32),
        window_misses=misses.astype(jnp.int32), valid=valid, x0_mm=x0, y0_mm=y0,
        count=count.astype(jnp.int32), item_of=item_of, mixed=mixed, t_last_s=t_last,
        t_handoff_s=jnp.where(valid, t_handoff, nan), grip_ok=grip_ok,
    )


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
