"""A sensed run: stream -> camera -> location filter -> the engine on the tracks
(``docs/model.md#the-front-end``).

:func:`vision_run` is one pure, jittable function of a key, a truth layout and the
traced parameters; ``vmap`` it over streams and speeds. It images the items with
:func:`deltasort_jax.engine.vision.camera_frames`, merges the detections into tracks
with :func:`deltasort_jax.engine.vision.location_filter`, hands the tracks to the one
engine (:func:`deltasort_jax.engine.simulate.simulate_run_sensed`) and measures the
outcome of every true item against the truth.

Which box a track is offered to. Single mode: every beat is its own scene (imaged
before t = 0) and its tracks go to its own box. Continuous mode: the tracks of the
whole stream, sorted by their estimated x, go to the boxes N at a time -- the rule
the perfect-sensing engine applies to the items themselves (the next N items fill
the next box), so with perfect sensing the two runs are the same run (tested).

Miss causes of a true item that was never placed (:data:`CAUSES`): ``undetected``
(no detection at all), ``merged`` (detected, but every track that holds its
detections names another item), ``pick_failed`` (a pick aimed at it missed it by
more than ``grip_tol_mm`` and no later pick took it), ``passed`` (it had a track but
was not picked before it left the workspace).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.motion import cross_time
from ..model.scene import Params
from .simulate import _FAR_MM, PICK_FAILED, PICKED, BeatResult, Sensing, simulate_run_sensed
from .vision import (
    VisionParams,
    VisionSizes,
    camera_frames,
    effective_trigger_mm,
    filter_metrics,
    item_tracks,
    location_filter,
    sorted_order,
    view_length_mm,
)

# cause codes of VisionResult.cause (-1: placed)
CAUSES = ("passed", "undetected", "merged", "pick_failed")
PASSED, UNDETECTED, MERGED, FAILED = range(4)


class VisionResult(NamedTuple):
    """A sensed run (K' boxes of P tracks; n true items per beat (single) or run).

    Fields:
        result: the engine's :class:`deltasort_jax.engine.simulate.BeatResult`
            (leading axis K'; ``events.item`` indexes the box's tracks).
        track_item: (K', P) int32 true item of each track (-1: padding); single mode
            local to the beat, continuous mode global.
        cause: (K, n) / (n,) int32 per true item: -1 placed, else an index of :data:`CAUSES`.
        lost_t: same shape, when each lost item was lost, s (inf if placed).
        metrics: dict of the filter's metrics (summed over beats in single mode).
        errors_mm: (K, T) / (T,) each track's distance to its item's true position, mm
            (NaN: no track), in the filter's track order.
    """

    result: BeatResult
    track_item: Any
    cause: Any
    lost_t: Any
    metrics: Any
    errors_mm: Any


def _tracks_to_boxes(tracks, p_box: int, n_boxes: int):
    """Sort a stream's tracks by estimated x (invalid last) and cut them into
    ``n_boxes`` rows of ``p_box`` (padding appended)."""
    t = tracks.valid.shape[0]
    order = sorted_order(tracks.x0_mm, tracks.valid)  # argsort(x, stable), invalid last
    total = n_boxes * p_box
    pad = total - t

    def take(a, fill):
        a = a[order]
        if pad > 0:
            a = jnp.concatenate([a, jnp.full((pad,), fill, a.dtype)])
        return a[:total].reshape(n_boxes, p_box)

    valid = take(tracks.valid, False)
    x = jnp.where(valid, take(tracks.x0_mm, _FAR_MM), _FAR_MM)
    y = jnp.where(valid, take(tracks.y0_mm, 0.0), 0.0)
    avail = jnp.where(valid, take(tracks.t_handoff_s, jnp.inf), jnp.inf)
    item = jnp.where(valid, take(tracks.item_of, -1), -1)
    grip = valid & take(tracks.grip_ok, False)
    return jnp.stack([x, y], axis=-1), avail, item, grip, valid


def _item_outcome(x0, valid, det, tracks, box_item, ev, lost_t_tracks, params: Params, loss_shift_mm=0.0):
    """Per true item (n,): cause (-1 placed) and loss time, from one stream's tracks
    (``box_item`` (B, P) true item per box row) and the engine's events; an item without a
    given-up track is lost when it crosses ``x_min + loss_shift_mm``."""
    n = x0.shape[0]
    named, dets = item_tracks(x0, valid, det, tracks)
    status = ev.status  # (B, S)
    step_item = jnp.where(ev.item >= 0, jnp.take_along_axis(box_item, jnp.maximum(ev.item, 0), axis=1), -1)
    seg = jnp.where(step_item >= 0, step_item, n).ravel()
    placed = jax.ops.segment_sum((status == PICKED).ravel().astype(jnp.int32), seg, num_segments=n + 1)[:n] > 0
    failed = jax.ops.segment_sum((status == PICK_FAILED).ravel().astype(jnp.int32), seg,
                                 num_segments=n + 1)[:n] > 0
    cause = jnp.where(dets == 0, UNDETECTED, jnp.where(named == 0, MERGED, jnp.where(failed, FAILED, PASSED)))
    cause = jnp.where(placed | ~valid, -1, cause)
    # loss time: the last time a track naming it was given up (the engine's lost_t);
    # an item without a (given-up) track is lost when it crosses x_min
    tseg = jnp.where(box_item >= 0, box_item, n).ravel()
    lt = jnp.where(jnp.isfinite(lost_t_tracks), lost_t_tracks, -jnp.inf).ravel()
    track_lost = jax.ops.segment_max(lt, tseg, num_segments=n + 1)[:n]
    fallback = cross_time(x0 - loss_shift_mm, params)
    lost = jnp.where(jnp.isfinite(track_lost), track_lost, fallback)
    lost = jnp.where(cause >= 0, lost, jnp.inf)
    return cause.astype(jnp.int32), lost


def track_errors(x0, y0, tracks):
    """(T,) distance from each valid track to its item's true position, mm (NaN else)."""
    safe = jnp.clip(tracks.item_of, 0, x0.shape[0] - 1)
    err = jnp.hypot(x0.astype(tracks.x0_mm.dtype)[safe] - tracks.x0_mm,
                    y0.astype(tracks.y0_mm.dtype)[safe] - tracks.y0_mm)
    return jnp.where(tracks.valid, err, jnp.nan)


def _pooled_metrics(per_beat: dict, errors) -> dict:
    """Single mode: counts summed over the beats, position errors pooled over all
    their tracks (``errors`` (K, T))."""
    out = {name: jnp.sum(val) for name, val in per_beat.items() if not name.startswith("position_error")}
    has = jnp.any(jnp.isfinite(errors))
    out["position_error_mm_mean"] = jnp.where(has, jnp.nanmean(errors), jnp.nan)
    out["position_error_mm_p99"] = jnp.where(has, jnp.nanpercentile(errors, 99.0), jnp.nan)
    return out


def vision_run(key, layout_xy, params: Params, vp: VisionParams, sizes: VisionSizes, policy: str = "greedy",
               mode: str = "single", unroll: int = 1, runner=None, loss_shift_mm=0.0) -> VisionResult:
    """One sensed run of a truth layout (pure; jit and vmap it).

    Args:
        key: the camera's PRNG key (detections and noise).
        layout_xy: (K, N, 2) true item positions at t = 0 (the engine's layout).
        params: traced :class:`deltasort_jax.model.scene.Params` (belt speed > 0).
        vp: traced :class:`deltasort_jax.engine.vision.VisionParams`.
        sizes: static :class:`deltasort_jax.engine.vision.VisionSizes` for N items per
            stream (single mode) or K N (continuous).
        policy, mode, unroll: as :func:`deltasort_jax.engine.simulate.simulate_run`.
        runner: continuous mode: ``runner(tracks_xy, sensing, n_true) -> BeatResult`` runs the
            boxes of tracks (default: one robot, :func:`simulate_run_sensed`; a line of
            robots passes its own, :func:`deltasort_jax.engine.line.vision_line_run`).
        loss_shift_mm: an item without a track is lost when it crosses ``x_min + loss_shift_mm``
            (the last robot's window of a line; 0 for one robot).
    Returns:
        :class:`VisionResult`.
    """
    dtype = params.belt_speed_mm_s.dtype
    layout_xy = jnp.asarray(layout_xy, dtype)
    k, n, _ = layout_xy.shape
    v = params.belt_speed_mm_s
    slots = params.slots_mm.astype(dtype)
    m = slots.shape[0]

    def sense(kk, x0, y0, p_box, n_boxes):
        valid = jnp.ones(x0.shape, bool)
        det = camera_frames(kk, x0, y0, valid, v, vp, sizes)
        tr = location_filter(det, vp, sizes)
        boxes = _tracks_to_boxes(tr, p_box, n_boxes)
        return det, tr, boxes, filter_metrics(x0, y0, valid, det, tr)

    if mode == "single":
        p_box = sizes.track_capacity
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(k))
        det, tr, (xy, avail, item, grip, valid), metrics = jax.vmap(
            lambda kk, xy: sense(kk, xy[:, 0], xy[:, 1], p_box, 1))(keys, layout_xy)
        xy, avail, item, grip, valid = (a[:, 0] for a in (xy, avail, item, grip, valid))
        res = simulate_run_sensed(xy, Sensing(avail, item, grip, valid, slots), n, params, policy, "single",
                                  unroll)
        cause, lost = jax.vmap(
            lambda x0, d, t, bi, ev, lt: _item_outcome(x0, jnp.ones((n,), bool), d, t, bi[None], ev, lt[None],
                                                       params)
        )(layout_xy[..., 0], det, tr, item, jax.tree.map(lambda a: a[:, None], res.events), res.lost_t)
        errors = jax.vmap(track_errors)(layout_xy[..., 0], layout_xy[..., 1], tr)
        return VisionResult(res, item, cause, lost, _pooled_metrics(metrics, errors), errors)

    x0 = layout_xy[..., 0].reshape(-1)
    y0 = layout_xy[..., 1].reshape(-1)
    n_boxes = -(-sizes.track_capacity // m)
    det, tr, (xy, avail, item, grip, valid), metrics = sense(key, x0, y0, m, n_boxes)
    sensing = Sensing(avail, item, grip, valid, slots)
    if runner is None:
        res = simulate_run_sensed(xy, sensing, k * n, params, policy, "continuous", unroll)
    else:
        res = runner(xy, sensing, k * n)
    cause, lost = _item_outcome(x0, jnp.ones((k * n,), bool), det, tr, item, res.events, res.lost_t, params,
                                loss_shift_mm)
    return VisionResult(res, item, cause, lost, metrics, track_errors(x0, y0, tr))


@functools.partial(jax.jit, static_argnames=("sizes", "policy", "mode", "unroll"))
def vision_run_jit(key, layout_xy, params, vp, *, sizes, policy="greedy", mode="single", unroll=1):
    """Jitted :func:`vision_run` (sizes, policy and mode static; the rest traced)."""
    return vision_run(key, layout_xy, params, vp, sizes, policy, mode, unroll)


def is_perfect_sensing(scene) -> bool:
    """Whether a scene's front end is perfect: every item detected in every frame it is
    in view, without noise, and seen at least once (trigger spacing within the view)."""
    return (scene.detect_prob == 1.0 and scene.detect_sigma_mm == 0.0
            and effective_trigger_mm(scene.camera_trigger_mm, scene.encoder_resolution_mm)
            <= view_length_mm(scene))



def check_vision(scene, spec, speeds) -> list[str]:
    """Validate a sensed run's setting before any tracing; returns warnings to print.

    Errors (``ValueError`` naming the field): a belt speed that is not positive (the
    camera is triggered by belt travel); a ``filter_tol_mm`` at or above the centre
    distance the stream guarantees (non-overlapping streams: ``item_diameter_mm``),
    where neighbouring items would be merged by construction. Warning: a trigger
    spacing longer than the view (``camera_fov`` length minus ``item_diameter_mm``),
    where items can pass unseen (they are counted as ``undetected``).
    """
    s = np.asarray(speeds, dtype=np.float64)
    if np.any(~(s > 0)):
        raise ValueError(f"--speed must be > 0 mm/s with --vision (the camera is triggered by belt travel), "
                         f"got {s[~(s > 0)].ravel()[0]}")
    if spec.non_overlapping and scene.filter_tol_mm >= scene.item_diameter_mm:
        raise ValueError(
            f"filter_tol_mm must be < item_diameter_mm = {scene.item_diameter_mm} (the centre distance a "
            f"non-overlapping stream guarantees), got {scene.filter_tol_mm}: touching items would be merged "
            f"into one track by construction")
    warnings = []
    spacing = effective_trigger_mm(scene.camera_trigger_mm, scene.encoder_resolution_mm)
    view = view_length_mm(scene)
    if spacing > view:
        warnings.append(
            f"camera_trigger_mm = {scene.camera_trigger_mm} (effective {spacing:g} mm) is longer than the view, "
            f"camera_fov_x_max_mm - camera_fov_x_min_mm - item_diameter_mm = {view:g} mm: items can pass the "
            f"camera unseen (counted as undetected)")
    return warnings
