"""Sweeps over streams and sensed runs: the rows of a :class:`~deltasort_jax.runtime.sweeps.Design`
drawn from any :class:`~deltasort_jax.engine.streams.StreamSpec`, optionally seen through
the camera and the location filter (``--vision``).

:func:`simulate_design_streams` is :func:`deltasort_jax.runtime.sweeps.simulate_design`
for any stream: with the ``paper`` stream and without vision it *is* that function
(same layouts, same kernel, same cache). With vision every row is one
:func:`deltasort_jax.engine.frontend.vision_run` whose camera key is
``fold_in(PRNGKey(seed), CAMERA_STREAM)`` -- the layout keeps ``PRNGKey(seed)``, so a
sensed run and a perfect one of the same seed see the same items -- and whose
:class:`~deltasort_jax.engine.vision.VisionParams` may differ per row (noise, detection
probability, tolerances, latency: traced, no recompile).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.frontend import CAUSES, track_errors, vision_run
from ..engine.simulate import PHANTOM, PICK_FAILED, PICKED
from ..engine.streams import StreamSpec, check_drawn, draw_stream_stats
from ..engine.vision import (
    FILTER_METHODS,
    VisionParams,
    VisionSizes,
    camera_frames,
    filter_metrics,
    location_filter,
    vision_params,
    vision_sizes,
)
from ..model.scene import ORDERS, check_belt_speed, make_params
from .sweeps import Design, beats_for_seeds, policy_source_hash, run_kernel, run_sweep, simulate_design

PAPER_STREAM = StreamSpec()
CAMERA_STREAM = 0x5EE  # fold_in salt of the camera's key
VISION_FIELDS = ("items", "frames", "detections", "tracks", "duplicate_tracks", "merged_items", "undetected_items",
                 "position_error_mm_mean", "position_error_mm_p99", "overflow_tracks")


def stream_layouts_for_seeds(seeds, scene, n_beats: int, spec: StreamSpec, stream: bool,
                             dtype=np.float32, speeds=None) -> np.ndarray:
    """Layouts (B, K, N, 2), ``out[i]`` the stream of ``PRNGKey(seeds[i])`` (at belt
    speed ``speeds[i]`` for ``poisson``). The ``paper`` stream is drawn eagerly like
    :func:`deltasort_jax.runtime.sweeps.beats_for_seeds` (bit-identical to what
    ``simulate`` draws for that seed); the other kinds by one jitted program per
    (scene, sizes, kind) that ``simulate --stream`` shares. Raises if a
    non-overlapping draw failed."""
    seeds = np.asarray(seeds)
    if spec == PAPER_STREAM:
        return beats_for_seeds(seeds, scene, n_beats, stream, dtype)
    v = np.broadcast_to(np.asarray(scene.belt_speed_mm_s if speeds is None else speeds, np.float64), seeds.shape)
    if spec.kind != "poisson":
        v = np.full(seeds.shape, float(scene.belt_speed_mm_s))  # only poisson gaps depend on the speed
    # rows of a sweep repeat their streams (one per noise level, ...): draw each once
    pairs, inverse = np.unique(np.stack([seeds.astype(np.float64), v], axis=1), axis=0, return_inverse=True)
    m = len(pairs)
    width = 1 << (m - 1).bit_length()  # a power of two: few batch widths, few programs
    pairs = np.concatenate([pairs, np.repeat(pairs[-1:], width - m, axis=0)])
    keys = jax.vmap(jax.random.PRNGKey)(pairs[:, 0].astype(np.uint32))
    out, stats = _stream_drawer(scene, n_beats, spec, stream, np.dtype(dtype).name)(keys, pairs[:, 1].astype(np.float32))
    check_drawn(stats, spec)
    return np.asarray(out)[inverse.ravel()]


@functools.cache
def _stream_drawer(scene, n_beats: int, spec: StreamSpec, stream: bool, dtype: str):
    """The jitted batch draw ``(keys (B, 2), speeds (B,)) -> (layouts, stats)``."""
    return jax.jit(jax.vmap(lambda k, s: draw_stream_stats(k, scene, n_beats, spec, stream, dtype, s)))


def camera_keys(seeds) -> np.ndarray:
    """(B, 2) uint32 camera keys of the rows' seeds."""
    keys = jax.vmap(jax.random.PRNGKey)(np.asarray(seeds).astype(np.uint32))
    return np.asarray(jax.vmap(lambda k: jax.random.fold_in(k, CAMERA_STREAM))(keys))


@functools.cache
def sensed_kernel(policy: str, mode: str, sizes: VisionSizes) -> Callable:
    """Per-example function of a sensed sweep (one object per policy, mode, sizes).

    ``fn(layout, camera_key, speed, slots, lam, vp, params) -> dict``: the fields of
    :func:`deltasort_jax.runtime.sweeps.run_kernel` for the mode (``misses`` /
    ``missed_items`` count true items never placed), plus the filter's
    :data:`VISION_FIELDS`, ``attempts`` (3,) picks that were ``picked``,
    ``pick_failed``, ``phantom``, and ``misses_by_cause`` (4,) in the order of
    :data:`deltasort_jax.engine.frontend.CAUSES`, and ``track_errors_mm`` (per track,
    NaN where none: pooled percentiles over many streams).
    """
    def fn(layout, camera_key, speed, slots, lam, vp, params):
        dt = params.belt_speed_mm_s.dtype
        p = params._replace(belt_speed_mm_s=speed.astype(dt), slots_mm=slots.astype(dt), lam=lam.astype(dt))
        vr = vision_run(camera_key, layout, p, vp, sizes, policy, mode)
        res = vr.result
        st = res.events.status
        attempts = jnp.stack([jnp.sum(st == c) for c in (PICKED, PICK_FAILED, PHANTOM)]).astype(jnp.int32)
        by_cause = jnp.stack([jnp.sum(vr.cause == c) for c in range(len(CAUSES))]).astype(jnp.int32)
        out = {name: vr.metrics[name] for name in VISION_FIELDS}
        out.update(attempts=attempts, misses_by_cause=by_cause, track_errors_mm=vr.errors_mm.astype(jnp.float32))
        if mode == "single":
            out.update(beat_time_s=res.beat_time_s, misses=jnp.sum(vr.cause >= 0, axis=1).astype(jnp.int32),
                       strokes_mm=res.strokes_mm)
            return out
        used = jnp.any(res.events.item >= 0, axis=1)  # boxes that got at least one attempt
        k = layout.shape[0]
        item_beat = jnp.arange(vr.cause.shape[0]) // layout.shape[1]
        lost = vr.cause >= 0
        out.update(
            total_time_s=jnp.max(res.t_end_s),
            missed_items=jnp.sum(lost).astype(jnp.int32),
            mean_beat_time_s=jnp.sum(jnp.where(used, res.beat_time_s, 0.0)) / jnp.maximum(jnp.sum(used), 1),
            first_miss_beat=jnp.where(lost.any(), jnp.min(jnp.where(lost, item_beat, k)), -1).astype(jnp.int32),
        )
        return out

    fn.__name__ = f"sensed_kernel_{policy}_{mode}"
    return fn


def vision_rows(scene, n_rows: int, dtype=np.float32, **per_row) -> VisionParams:
    """:class:`VisionParams` with a leading axis of ``n_rows``: the scene's values, and
    any field given in ``per_row`` (e.g. ``detect_sigma_mm=array``) per row."""
    base = vision_params(scene, dtype)
    fields = {}
    for name in VisionParams._fields:
        v = per_row.get(name, base._asdict()[name])
        fields[name] = np.broadcast_to(np.asarray(v, dtype), (n_rows,)).copy()
    return VisionParams(**fields)


def simulate_design_streams(name: str, scene, policy: str, mode: str, n_beats: int, design: Design, *,
                            spec: StreamSpec = PAPER_STREAM, vision: bool = False, vp_rows: VisionParams | None = None,
                            chunk_size: int, dtype=np.float32, cache_dir=None, progress: bool = False,
                            devices: int | None = None, timings: list | None = None) -> dict[str, np.ndarray]:
    """Simulate every row of ``design`` on streams of ``spec``, with perfect sensing or
    (``vision``) through the front end. Resumable and sharded like
    :func:`deltasort_jax.runtime.sweeps.simulate_design`, which it calls for the
    ``paper`` stream without vision.

    Args:
        vp_rows: per-row :class:`VisionParams` (:func:`vision_rows`; default the scene's).
    Returns:
        The outputs of :func:`deltasort_jax.runtime.sweeps.run_kernel` (perfect sensing)
        or :func:`sensed_kernel` (vision), each with a leading axis ``len(design)``.
    """
    common = dict(chunk_size=chunk_size, dtype=dtype, cache_dir=cache_dir, progress=progress, devices=devices,
                  timings=timings)
    if spec == PAPER_STREAM and not vision:
        return simulate_design(name, scene, policy, mode, n_beats, design, **common)
    check_belt_speed(design.speeds, scene)
    if vision and np.any(design.speeds <= 0):
        raise ValueError("--vision needs belt speeds > 0 (the camera is triggered by belt travel)")
    params = make_params(scene, ORDERS[0], float(design.speeds[0]), dtype=dtype)
    slots = np.stack([scene.slots(o) for o in ORDERS]).astype(dtype)
    stream = mode == "continuous"
    n = len(design)
    vp_rows = vision_rows(scene, n, dtype) if vp_rows is None else vp_rows
    sizes = vision_sizes(scene, scene.items_per_beat * (n_beats if stream else 1))
    if vision:
        fn = sensed_kernel(policy, mode, sizes)
    else:
        fn = run_kernel(policy, mode)

    def make_batch(idx):
        layouts = stream_layouts_for_seeds(design.seeds[idx], scene, n_beats, spec, stream, dtype,
                                           design.speeds[idx])
        rows = (layouts,)
        if vision:
            rows += (camera_keys(design.seeds[idx]),)
        rows += (design.speeds[idx].astype(dtype), slots[design.order_idx[idx]], design.lams[idx].astype(dtype))
        if vision:
            rows += (jax.tree.map(lambda a: a[idx], vp_rows),)
        return rows

    config = {"scene": scene.to_dict(), "policy": policy, "mode": mode, "n_beats": n_beats,
              "dtype": np.dtype(dtype).name, "policy_source": policy_source_hash(policy),
              "stream": dataclasses.asdict(spec), "vision": vision, "sizes": sizes._asdict() if vision else None}
    keys = design.key_arrays()
    if vision:
        keys.update({f"vp_{k}": np.asarray(v) for k, v in vp_rows._asdict().items()})
    return run_sweep(name, fn, make_batch, (params,), n, chunk_size=chunk_size, devices=devices, config=config,
                     key_arrays=keys, cache_dir=cache_dir, progress=progress,
                     unit="beat" if mode == "single" else "run", timings=timings)


@functools.cache
def filter_kernel(sizes: VisionSizes, method: str = "cluster") -> Callable:
    """Per-example function of a filter-only sweep (no robot): ``fn(layout (K, N, 2),
    camera_key, speed, vp) -> dict`` of one stream's
    :func:`deltasort_jax.engine.vision.filter_metrics` (the stream is the layout's K N
    items, imaged as one continuous stream) and its ``track_errors_mm`` (T,).
    ``method``: the filter's path (:data:`deltasort_jax.engine.vision.FILTER_METHODS`;
    the same values either way)."""
    if method not in FILTER_METHODS:
        raise ValueError(f"method must be one of {FILTER_METHODS}, got {method!r}")

    def fn(layout, camera_key, speed, vp):
        x0 = layout[..., 0].reshape(-1)
        y0 = layout[..., 1].reshape(-1)
        valid = jnp.ones(x0.shape, bool)
        det = camera_frames(camera_key, x0, y0, valid, speed, vp, sizes)
        tr = location_filter(det, vp, sizes, method=method)
        out = dict(filter_metrics(x0, y0, valid, det, tr))
        out["track_errors_mm"] = track_errors(x0, y0, tr).astype(jnp.float32)
        return out

    fn.__name__ = "filter_kernel" if method == "cluster" else f"filter_kernel_{method}"
    return fn


def filter_design(name: str, scene, n_beats: int, design: Design, *, spec: StreamSpec = PAPER_STREAM,
                  vp_rows: VisionParams, sizes: VisionSizes, chunk_size: int, dtype=np.float32, cache_dir=None,
                  progress: bool = False, devices: int | None = None) -> dict[str, np.ndarray]:
    """The camera and the filter alone on the streams of ``design`` (seeds, speeds),
    each row with its own :class:`VisionParams` (``vp_rows``); resumable and sharded.

    Returns:
        The fields of :func:`filter_kernel`, each with a leading axis ``len(design)``.
    """
    check_belt_speed(design.speeds, scene)
    if np.any(design.speeds <= 0):
        raise ValueError("belt speeds must be > 0 for the camera (it is triggered by belt travel)")
    fn = filter_kernel(sizes)

    def make_batch(idx):
        layouts = stream_layouts_for_seeds(design.seeds[idx], scene, n_beats, spec, True, dtype, design.speeds[idx])
        return (layouts, camera_keys(design.seeds[idx]), design.speeds[idx].astype(dtype),
                jax.tree.map(lambda a: a[idx], vp_rows))

    config = {"scene": scene.to_dict(), "n_beats": n_beats, "dtype": np.dtype(dtype).name,
              "stream": dataclasses.asdict(spec), "sizes": sizes._asdict()}
    keys = design.key_arrays()
    keys.update({f"vp_{k}": np.asarray(v) for k, v in vp_rows._asdict().items()})
    return run_sweep(name, fn, make_batch, (), len(design), chunk_size=chunk_size, devices=devices, config=config,
                     key_arrays=keys, cache_dir=cache_dir, progress=progress, unit="stream")
